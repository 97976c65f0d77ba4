//! `hrl experiment plan|run FILE`: an item of the study as a file of jobs (DESIGN.md
//! section 7). One concept a file:
//!
//! - [`file`]: the file format and its checks (every refusal names file, line and place);
//! - [`plan`]: the jobs a file means at a scale, with stable keys and dependencies;
//! - [`resume`]: `state.json` and what a rerun does with each recorded job;
//! - [`run`]: submitting, following and collecting through the JobService;
//! - [`report`]: `results/<name>/` (Markdown and CSV tables, PNG charts).

pub mod file;
pub mod plan;
pub mod report;
pub mod resume;
pub mod run;

use std::path::Path;

pub use file::{Experiment, FileError, Problem};
pub use plan::{PlannedJob, Scale};

/// Reads and checks the file at `path`, including that no two of its entries plan the same
/// job.
pub fn open(path: &Path) -> Result<Experiment, FileError> {
    let experiment = file::load(path)?;
    let repeated = plan::repeated_keys(&plan::plan(&experiment, Scale::Real));
    if repeated.is_empty() {
        return Ok(experiment);
    }
    Err(FileError {
        file: path.into(),
        problems: repeated
            .into_iter()
            .map(|key| Problem {
                place: key.split('/').next().unwrap_or_default().into(),
                message: format!(
                    "the job {key} is planned twice (a train entry named twice, or two \
                     entries asking for the same suite and policy)"
                ),
            })
            .collect(),
    })
}
