//! A test launcher: records every launch and resume and starts nothing (the JobService and `hrl` CLI
//! tests use it to see what a request became), and the in-process JobService those tests
//! talk to over a real socket.

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use super::{LaunchError, Launcher};
use crate::service::{serve, JobService};
use crate::store::Store;
use crate::validate::JobPlan;

#[derive(Default)]
pub struct RecordingLauncher {
    pub launched: Mutex<Vec<(String, JobPlan)>>,
    pub resumed: Mutex<Vec<(String, JobPlan)>>,
    /// Answer CancelJob as though a supervisor held every job (and it never stops).
    pub holds_jobs: std::sync::atomic::AtomicBool,
}

impl Launcher for RecordingLauncher {
    fn launch(&self, job: &str, plan: JobPlan) -> Result<(), LaunchError> {
        self.launched.lock().unwrap().push((job.to_string(), plan));
        Ok(())
    }
    fn resume(&self, job: &str, plan: JobPlan) -> Result<(), LaunchError> {
        self.resumed.lock().unwrap().push((job.to_string(), plan));
        Ok(())
    }
    fn cancel(&self, _job: &str) -> bool {
        self.holds_jobs.load(std::sync::atomic::Ordering::SeqCst)
    }
    fn scale(&self, job: &str, _actors: u32) -> Result<(), LaunchError> {
        Err(LaunchError::NotRunning(job.to_string()))
    }
    fn shutdown(&self, _reason: &str) {}
}

/// A real JobService (in-memory store, recording launcher) serving on 127.0.0.1:0 until
/// dropped.
pub struct InProcessService {
    pub store: Arc<Store>,
    pub launcher: Arc<RecordingLauncher>,
    pub address: SocketAddr,
    _stop: tokio::sync::oneshot::Sender<()>,
}

impl InProcessService {
    /// Starts the service on the current tokio runtime; every call needs `token`.
    pub async fn start(token: &'static str) -> InProcessService {
        InProcessService::start_in(token, "/data/jobs".into()).await
    }

    /// Starts the service with the jobs' work dirs under `jobs_dir`.
    pub async fn start_in(token: &'static str, jobs_dir: std::path::PathBuf) -> InProcessService {
        let store = Arc::new(Store::in_memory().unwrap());
        let launcher = Arc::new(RecordingLauncher::default());
        let service = JobService::new(
            store.clone(),
            launcher.clone(),
            jobs_dir,
            Duration::from_secs(1),
            // Checkpoints are not confined: the tests that use this write them anywhere;
            // the real server's confinement is tested in `validate` and end to end.
            crate::validate::Admission::default(),
        );
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let address = listener.local_addr().unwrap();
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        tokio::spawn(serve(listener, service, token, async {
            let _ = stopped.await;
        }));
        InProcessService {
            store,
            launcher,
            address,
            _stop: stop,
        }
    }
}
