//! Launchers start and supervise the processes of a job. Every launcher writes what it sees
//! (state changes, process starts and exits, metric rows) to the [`Store`](crate::store::Store);
//! the API reads only the store.
//!
//! `local` runs the processes on this host; `kubernetes` creates them as objects (Jobs, a
//! Deployment, a StatefulSet, Services) in a namespace through the API server.

pub mod kubernetes;
pub mod local;
mod metrics_tail;
#[cfg(test)]
pub(crate) mod recording;

use hrl_proto::v1 as pb;
use thiserror::Error;
use tracing::{info, warn};

use crate::store::{Store, StoreError};
use crate::validate::JobPlan;
use metrics_tail::MetricsTail;

pub use kubernetes::KubernetesLauncher;
pub use local::LocalLauncher;

#[derive(Debug, Error)]
pub enum LaunchError {
    #[error("cannot prepare {path}: {source}")]
    Io {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
    #[error("job store: {0}")]
    Store(#[from] crate::store::StoreError),
    /// The launcher does not run this job (it finished, or never started here).
    #[error("job '{0}' is not running")]
    NotRunning(String),
    /// The job has no actors to scale (an Evaluate job).
    #[error("job '{0}' has no actors (an Evaluate job runs one evaluator)")]
    NotScalable(String),
    /// A job object template that cannot be filled in or read (a bug of the templates, or a
    /// config value that breaks them).
    #[error("job template {template}: {reason}")]
    Template {
        template: &'static str,
        reason: String,
    },
    /// The Kubernetes API cannot be reached or refused a request.
    #[error("Kubernetes: {0}")]
    Kubernetes(String),
}

pub trait Launcher: Send + Sync {
    /// Starts the processes of `job` (a PENDING job of the store) and returns at once; the
    /// job becomes RUNNING when they start and ends SUCCEEDED, FAILED or CANCELLED.
    fn launch(&self, job: &str, plan: JobPlan) -> Result<(), LaunchError>;

    /// Starts again a job that a previous orchestrator run on this data directory left
    /// PENDING or RUNNING (`hrl-orchestrator` calls it on start, for every such job whose spec
    /// still validates): the local launcher waits for that run's processes of the job to
    /// exit (they got SIGTERM when it died) and starts them afresh, so replay recovers its
    /// log, the learner resumes from its newest checkpoint and each actor continues after
    /// replay's last sequence of it; the Kubernetes launcher adopts the job's objects that
    /// still exist (their pods ran on) and creates the missing ones. Returns at once.
    fn resume(&self, job: &str, plan: JobPlan) -> Result<(), LaunchError>;

    /// Asks every process of `job` to stop gracefully; the job becomes CANCELLED once they
    /// have stopped. False if this launcher is not running the job.
    fn cancel(&self, job: &str) -> bool;

    /// Sets the number of actor processes of a running Train or FineTune job: new actors get
    /// fresh ids; surplus ones (highest ids first) stop gracefully. Returns at once.
    fn scale(&self, job: &str, actors: u32) -> Result<(), LaunchError>;

    /// The orchestrator is stopping on purpose: stops supervising every job this launcher
    /// runs and waits for that, leaving each job PENDING or RUNNING in the store with an
    /// `interrupted` event carrying `reason`, so that the next orchestrator on this data
    /// directory resumes it ([`Launcher::resume`]). Local: the job's processes are stopped
    /// gracefully (the learner writes a checkpoint, replay syncs its log). Kubernetes: the
    /// job's objects are left as they are (its pods run on and are adopted on restart).
    fn shutdown(&self, reason: &str);
}

/// How a supervised job ended (both launchers' supervisors).
#[derive(Debug, Clone, PartialEq)]
enum Outcome {
    Succeeded,
    Failed(String),
    Cancelled,
    /// Not over: the orchestrator stopped on purpose (the reason). The job keeps its state,
    /// and the next orchestrator on the data directory resumes it.
    Interrupted(String),
}

impl Outcome {
    /// Records the job's final state and reason; for `Interrupted`, an `interrupted` event
    /// and no state change.
    fn finish(self, store: &Store, job: &str) {
        let (state, reason) = match self {
            Outcome::Succeeded => (pb::JobState::Succeeded, String::new()),
            Outcome::Failed(reason) => (pb::JobState::Failed, reason),
            Outcome::Cancelled => (pb::JobState::Cancelled, "cancelled by request".to_string()),
            Outcome::Interrupted(reason) => {
                info!(%reason, "job interrupted; the next orchestrator run resumes it");
                record(store, job, |store, job| {
                    store.add_event(job, "interrupted", &reason).map(drop)
                });
                return;
            }
        };
        info!(?state, %reason, "job finished");
        record(store, job, |store, job| {
            store.set_state(job, state, &reason).map(drop)
        });
    }
}

/// A supervisor's store write; a failure is logged (the job goes on; the next write may
/// succeed).
fn record(store: &Store, job: &str, write: impl FnOnce(&Store, &str) -> Result<(), StoreError>) {
    if let Err(e) = write(store, job) {
        warn!("job store write failed: {e}");
    }
}

/// Stores the learner metric rows completed since the last call; returns the newest step
/// among them.
fn record_metrics(store: &Store, job: &str, tail: Option<&mut MetricsTail>) -> Option<i64> {
    let mut newest = None;
    for row in tail.map(|t| t.poll()).unwrap_or_default() {
        newest = newest.max(Some(row.step));
        if let Err(e) = store.put_metric(job, "learner", row.step, row.time_ms, &row.values) {
            warn!("cannot record a metric row: {e}");
        }
    }
    newest
}
