//! A test launcher: records every launch and starts nothing (the JobService and `hrl` CLI
//! tests use it to see what a request became).

use std::sync::Mutex;

use super::{LaunchError, Launcher};
use crate::validate::JobPlan;

#[derive(Default)]
pub struct RecordingLauncher {
    pub launched: Mutex<Vec<(String, JobPlan)>>,
}

impl Launcher for RecordingLauncher {
    fn launch(&self, job: &str, plan: JobPlan) -> Result<(), LaunchError> {
        self.launched.lock().unwrap().push((job.to_string(), plan));
        Ok(())
    }
    fn cancel(&self, _job: &str) -> bool {
        false
    }
    fn scale(&self, job: &str, _actors: u32) -> Result<(), LaunchError> {
        Err(LaunchError::NotRunning(job.to_string()))
    }
    fn shutdown(&self, _reason: &str) {}
}
