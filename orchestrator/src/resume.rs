//! What a starting orchestrator does with the jobs that a previous run on its data directory
//! left PENDING or RUNNING (it was killed, or its machine went down).
//!
//! Each one whose stored spec still passes admission is handed to [`Launcher::resume`]: the
//! local launcher starts its processes again once the old ones have exited (replay recovers
//! its log, the learner resumes from its newest checkpoint, the actors continue after
//! replay's last sequence of each), the Kubernetes launcher adopts the objects still there.
//! One whose spec no longer passes (the checkpoint it fine-tunes was deleted since, a task
//! left the catalog) is marked FAILED saying why. Before, every such job was marked FAILED
//! ("processes were not adopted"), so a killed orchestrator lost every job it ran.

use tracing::{info, warn};

use crate::launcher::Launcher;
use crate::store::{Store, StoreError};
use crate::validate::{validate_with, Admission};
use hrl_proto::v1 as pb;

/// The event a resumed job gets.
pub const RESUMED: &str = "orchestrator restarted; the job's processes are started again";

/// What [`resume_unfinished`] did: the jobs resumed, and those failed with their reason.
#[derive(Debug, Default, PartialEq)]
pub struct Resumed {
    pub resumed: Vec<String>,
    pub failed: Vec<(String, String)>,
}

/// Resumes or fails every unfinished job of `store` (see the module doc).
pub fn resume_unfinished(
    store: &Store,
    launcher: &dyn Launcher,
    admission: &Admission,
) -> Result<Resumed, StoreError> {
    let mut outcome = Resumed::default();
    for job in store.unfinished_jobs()? {
        let failure = match validate_with(job.spec.as_ref(), admission) {
            Ok(plan) => {
                store.add_event(&job.id, "resumed", RESUMED)?;
                match launcher.resume(&job.id, plan) {
                    Ok(()) => {
                        info!(job = %job.id, "resumed");
                        outcome.resumed.push(job.id);
                        continue;
                    }
                    Err(e) => format!("orchestrator restarted; resuming the job failed: {e}"),
                }
            }
            Err(e) => format!(
                "orchestrator restarted; the job's spec no longer passes admission, so it was \
                 not resumed: {e}"
            ),
        };
        warn!(job = %job.id, reason = %failure, "not resumed");
        store.set_state(&job.id, pb::JobState::Failed, &failure)?;
        store.clear_processes(&job.id)?;
        outcome.failed.push((job.id, failure));
    }
    Ok(outcome)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::launcher::recording::RecordingLauncher;
    use crate::validate::JobPlan;

    fn train(task: &str) -> pb::JobSpec {
        pb::JobSpec {
            kind: Some(pb::job_spec::Kind::Train(pb::TrainJob {
                agent: "dreamerv3".into(),
                task: task.into(),
                preset: "tiny".into(),
                steps: 10,
                actors: 2,
                seed: 4,
                ..Default::default()
            })),
        }
    }

    #[test]
    fn unfinished_jobs_are_resumed_with_their_plan_and_unadmissible_ones_fail_saying_why() {
        let store = Store::in_memory().unwrap();
        let data = tempfile::tempdir().unwrap();
        let insert = |spec: &pb::JobSpec| store.insert_job(spec, |id| id.to_string()).unwrap();
        let running = insert(&train("walker_speed"));
        let done = insert(&train("walker_speed"));
        let pending = insert(&train("point_box5"));
        // Stored by an older version whose catalog had this task.
        let stale = insert(&train("walker_sprint"));
        for job in [&running, &stale] {
            store.set_state(job, pb::JobState::Running, "").unwrap();
        }
        store.set_state(&done, pb::JobState::Succeeded, "").unwrap();
        let row = pb::JobProcess {
            name: "learner".into(),
            pid: 4242,
            restarts: 0,
            running: true,
        };
        store.set_process(&stale, &row).unwrap();
        let launcher = RecordingLauncher::default();
        let admission = Admission::server(data.path(), 0).unwrap();

        let outcome = resume_unfinished(&store, &launcher, &admission).unwrap();

        assert_eq!(outcome.resumed, [running.clone(), pending.clone()]);
        let resumed = launcher.resumed.lock().unwrap();
        let tasks: Vec<(&str, &str, u32)> = resumed
            .iter()
            .map(|(id, plan)| match plan {
                JobPlan::Train(t) => (id.as_str(), t.task.name, t.actors),
                JobPlan::Evaluate(_) => panic!("{id}: an Evaluate plan"),
            })
            .collect();
        assert_eq!(
            tasks,
            [
                (running.as_str(), "walker_speed", 2),
                (pending.as_str(), "point_box5", 2)
            ]
        );
        assert!(launcher.launched.lock().unwrap().is_empty());
        for job in [&running, &pending] {
            let record = store.get_job(job).unwrap().unwrap();
            assert_ne!(record.state, pb::JobState::Failed as i32);
            let events = store.events_after(job, 0).unwrap();
            assert_eq!(events.last().unwrap().message, RESUMED, "{events:?}");
        }
        assert_eq!(outcome.failed.len(), 1, "{outcome:?}");
        let (id, reason) = &outcome.failed[0];
        assert_eq!(id, &stale);
        assert!(
            reason.contains("no longer passes admission") && reason.contains("walker_sprint"),
            "{reason}"
        );
        let record = store.get_job(&stale).unwrap().unwrap();
        assert_eq!(record.state, pb::JobState::Failed as i32);
        assert_eq!(&record.reason, reason);
        assert!(record.processes.iter().all(|p| !p.running && p.pid == 0));
        assert_eq!(
            store.get_job(&done).unwrap().unwrap().state,
            pb::JobState::Succeeded as i32
        );
    }
}
