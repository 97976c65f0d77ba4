//! Following a job (`hrl status JOB`, `--wait`): WatchJob's job states, events and metric
//! rows become a live progress bar on a terminal (step / total steps from the job's spec,
//! updates/s, the latest `model_loss`, the state) or plain progress lines every few seconds
//! otherwise. Events print as lines in both modes. Several jobs at once (`hrl experiment
//! run`) are a [`Board`]: one such line per job under a summary line.

use std::collections::VecDeque;
use std::io::Write;
use std::time::{Duration, Instant};

use hrl_proto::v1 as pb;
use pb::job_update::Update;

use super::client::{CliError, Jobs};

/// Plain (non-terminal) progress lines are at least this far apart.
const PLAIN_EVERY: Duration = Duration::from_secs(5);
/// The bar is redrawn at most this often.
const BAR_EVERY: Duration = Duration::from_millis(100);
const BAR_WIDTH: usize = 30;
/// Metric rows the updates/s rate is measured over.
const RATE_WINDOW: usize = 20;

/// `train`, `evaluate` or `finetune` (as the store names the kinds).
pub fn spec_kind(job: &pb::Job) -> &'static str {
    match job.spec.as_ref().and_then(|s| s.kind.as_ref()) {
        Some(pb::job_spec::Kind::Train(_)) => "train",
        Some(pb::job_spec::Kind::Evaluate(_)) => "evaluate",
        Some(pb::job_spec::Kind::Finetune(_)) => "finetune",
        None => "none",
    }
}

/// The N of a checkpoint path `.../step-N.ckpt`.
pub fn checkpoint_step(path: &str) -> Option<i64> {
    let name = std::path::Path::new(path).file_name()?.to_str()?;
    name.strip_prefix("step-")?
        .strip_suffix(".ckpt")?
        .parse()
        .ok()
}

/// The learner step a Train or FineTune job ends at: Train's `steps`; FineTune's `steps`
/// after its checkpoint's step (unknown when the checkpoint is not named `step-N.ckpt`).
/// An Evaluate job has no learner: `None`.
pub fn total_steps(job: &pb::Job) -> Option<i64> {
    match job.spec.as_ref()?.kind.as_ref()? {
        pb::job_spec::Kind::Train(train) => Some(train.steps),
        pb::job_spec::Kind::Finetune(finetune) => {
            Some(checkpoint_step(&finetune.checkpoint)? + finetune.steps)
        }
        pb::job_spec::Kind::Evaluate(_) => None,
    }
}

/// `120/500`, `120` when the total is unknown, `-` for an Evaluate job.
pub fn step_text(job: &pb::Job) -> String {
    if spec_kind(job) == "evaluate" {
        return "-".into();
    }
    match total_steps(job) {
        Some(total) => format!("{}/{total}", job.step),
        None => job.step.to_string(),
    }
}

pub fn state_name(state: i32) -> &'static str {
    pb::JobState::try_from(state)
        .unwrap_or_default()
        .as_str_name()
}

pub fn is_final(state: i32) -> bool {
    [
        pb::JobState::Succeeded,
        pb::JobState::Failed,
        pb::JobState::Cancelled,
    ]
    .iter()
    .any(|s| *s as i32 == state)
}

/// What is known about a followed job.
pub struct Progress {
    pub job: pb::Job,
    pub latest: Option<pb::MetricRow>,
    /// `(step, time_ms)` of the last metric rows.
    recent: VecDeque<(i64, i64)>,
}

impl Progress {
    pub fn new(job: pb::Job) -> Progress {
        Progress {
            job,
            latest: None,
            recent: VecDeque::new(),
        }
    }

    /// Takes in one update; an event comes back as the line to print.
    pub fn apply(&mut self, update: Update) -> Option<String> {
        match update {
            Update::Job(job) => {
                self.job = job;
                None
            }
            Update::Metric(row) => {
                self.recent.push_back((row.step, row.time_ms));
                if self.recent.len() > RATE_WINDOW {
                    self.recent.pop_front();
                }
                self.latest = Some(row);
                None
            }
            Update::Event(event) => {
                Some(format!("{} {}: {}", self.job.id, event.kind, event.message))
            }
        }
    }

    /// Learner updates per second over the last metric rows.
    pub fn updates_per_second(&self) -> Option<f64> {
        let (first, last) = (self.recent.front()?, self.recent.back()?);
        let seconds = (last.1 - first.1) as f64 / 1000.0;
        (seconds > 0.0).then(|| (last.0 - first.0) as f64 / seconds)
    }

    fn step(&self) -> i64 {
        self.latest
            .as_ref()
            .map_or(self.job.step, |row| row.step.max(self.job.step))
    }

    /// The progress text; with `bar`, a `[####....]` bar in front of the numbers.
    pub fn line(&self, bar: bool) -> String {
        let state = state_name(self.job.state);
        if spec_kind(&self.job) == "evaluate" {
            let note = if is_final(self.job.state) {
                ""
            } else {
                "  (rows arrive when the whole suite has run)"
            };
            return format!("{} evaluate {state}{note}", self.job.id);
        }
        let step = self.step();
        let mut parts = vec![self.job.id.clone()];
        let total = total_steps(&self.job).filter(|t| *t > 0);
        if bar {
            let fraction = total.map_or(0.0, |t| (step as f64 / t as f64).clamp(0.0, 1.0));
            let filled = (fraction * BAR_WIDTH as f64).round() as usize;
            parts.push(format!(
                "[{}{}]",
                "#".repeat(filled),
                ".".repeat(BAR_WIDTH - filled)
            ));
        } else {
            parts.push(state.to_string());
        }
        parts.push(match total {
            Some(total) => format!(
                "step {step}/{total} ({:.0}%)",
                100.0 * step as f64 / total as f64
            ),
            None => format!("step {step}"),
        });
        if let Some(rate) = self.updates_per_second() {
            parts.push(format!("{rate:.2} updates/s"));
        }
        if let Some(loss) = self
            .latest
            .as_ref()
            .and_then(|r| r.values.get("model_loss"))
        {
            parts.push(format!("model_loss {loss:.4}"));
        }
        if bar {
            parts.push(state.to_string());
        }
        let mut line = parts.join("  ");
        if is_final(self.job.state) && !self.job.reason.is_empty() {
            line.push_str(&format!(": {}", self.job.reason));
        }
        line
    }
}

/// Follows `job` until it ends, drawing on stderr (a bar when `terminal`), and returns its
/// final state.
pub async fn follow(client: &mut Jobs, job: &str, terminal: bool) -> Result<pb::Job, CliError> {
    let mut stream = client
        .watch_job(pb::WatchJobRequest {
            job_id: job.to_string(),
        })
        .await?
        .into_inner();
    let mut progress: Option<Progress> = None;
    let mut last_drawn: Option<Instant> = None;
    let mut stderr = std::io::stderr().lock();
    while let Some(message) = stream.message().await? {
        let Some(update) = message.update else {
            continue;
        };
        let state_changed = matches!(update, Update::Job(_));
        let progress = match (&mut progress, update) {
            (None, Update::Job(job)) => progress.insert(Progress::new(job)),
            (None, _) => continue,
            (Some(p), update) => {
                if let Some(event) = p.apply(update) {
                    if terminal {
                        let _ = write!(stderr, "\r\x1b[K");
                    }
                    let _ = writeln!(stderr, "{event}");
                    last_drawn = None;
                }
                p
            }
        };
        let every = if terminal { BAR_EVERY } else { PLAIN_EVERY };
        if state_changed || last_drawn.is_none_or(|t| t.elapsed() >= every) {
            let _ = if terminal {
                write!(stderr, "\r\x1b[K{}", progress.line(true))
            } else {
                writeln!(stderr, "{}", progress.line(false))
            };
            let _ = stderr.flush();
            last_drawn = Some(Instant::now());
        }
    }
    let progress = progress
        .ok_or_else(|| CliError::Invalid(format!("the orchestrator sent nothing about {job}")))?;
    if terminal {
        let _ = writeln!(stderr, "\r\x1b[K{}", progress.line(true));
    }
    if !is_final(progress.job.state) {
        return Err(CliError::Invalid(format!(
            "the orchestrator ended the stream of {job} while it was {}",
            state_name(progress.job.state)
        )));
    }
    Ok(progress.job)
}

/// Several followed jobs at once: a summary line and one [`Progress::line`] per job, redrawn
/// in place on a terminal (at most every [`BAR_EVERY`]), printed as a block at most every
/// [`PLAIN_EVERY`] otherwise. Lines said through [`Board::say`] stay above the block.
#[derive(Default)]
pub struct Board {
    terminal: bool,
    /// Lines of the block on screen now (terminal only).
    drawn: usize,
    last: Option<Instant>,
}

impl Board {
    pub fn new(terminal: bool) -> Board {
        Board {
            terminal,
            ..Board::default()
        }
    }

    /// The escape codes that remove the block from a terminal, so that what follows prints
    /// in its place.
    fn erase(&mut self) -> String {
        let codes = if self.terminal && self.drawn > 0 {
            format!("\x1b[{}A\r\x1b[J", self.drawn)
        } else {
            String::new()
        };
        self.drawn = 0;
        codes
    }

    /// Prints `line` (an event, a note) above the block.
    pub fn say(&mut self, line: &str) {
        eprintln!("{}{line}", self.erase());
        self.last = None;
    }

    /// Draws `summary` and a line per job of `jobs`; `force` draws now (a state changed).
    pub fn draw(&mut self, summary: &str, jobs: &[&Progress], force: bool) {
        let every = if self.terminal {
            BAR_EVERY
        } else {
            PLAIN_EVERY
        };
        if !force && self.last.is_some_and(|t| t.elapsed() < every) {
            return;
        }
        let lines = Board::lines(summary, jobs, self.terminal);
        eprint!("{}{}", self.erase(), lines.join("\n") + "\n");
        let _ = std::io::stderr().flush();
        if self.terminal {
            self.drawn = lines.len();
        }
        self.last = Some(Instant::now());
    }

    /// The block: the summary, then each job's line (a bar on a terminal), indented.
    pub fn lines(summary: &str, jobs: &[&Progress], bar: bool) -> Vec<String> {
        std::iter::once(summary.to_string())
            .chain(jobs.iter().map(|p| format!("  {}", p.line(bar))))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn train_job(step: i64, state: pb::JobState) -> pb::Job {
        pb::Job {
            id: "job-3".into(),
            spec: Some(pb::JobSpec {
                kind: Some(pb::job_spec::Kind::Train(pb::TrainJob {
                    steps: 500,
                    ..Default::default()
                })),
            }),
            state: state as i32,
            step,
            ..Default::default()
        }
    }

    fn metric(step: i64, time_ms: i64, loss: f64) -> Update {
        Update::Metric(pb::MetricRow {
            step,
            time_ms,
            values: [("model_loss".to_string(), loss)].into(),
            ..Default::default()
        })
    }

    #[test]
    fn the_progress_line_shows_step_of_total_rate_and_the_latest_loss() {
        let mut progress = Progress::new(train_job(0, pb::JobState::Running));
        assert_eq!(progress.line(false), "job-3  RUNNING  step 0/500 (0%)");
        progress.apply(metric(100, 10_000, 2.5));
        progress.apply(metric(125, 20_000, 1.23456));
        assert_eq!(progress.updates_per_second(), Some(2.5));
        assert_eq!(
            progress.line(false),
            "job-3  RUNNING  step 125/500 (25%)  2.50 updates/s  model_loss 1.2346"
        );
        assert_eq!(
            progress.line(true),
            format!(
                "job-3  [{}{}]  step 125/500 (25%)  2.50 updates/s  model_loss 1.2346  RUNNING",
                "#".repeat(8),
                ".".repeat(22)
            )
        );
        let mut failed = train_job(125, pb::JobState::Failed);
        failed.reason = "learner exited 1".into();
        progress.apply(Update::Job(failed));
        assert!(progress
            .line(false)
            .starts_with("job-3  FAILED  step 125/500"));
        assert!(progress.line(false).ends_with(": learner exited 1"));
    }

    #[test]
    fn an_event_is_a_line_and_a_finetune_counts_from_its_checkpoint_step() {
        let mut progress = Progress::new(pb::Job {
            id: "job-5".into(),
            spec: Some(pb::JobSpec {
                kind: Some(pb::job_spec::Kind::Finetune(pb::FineTuneJob {
                    checkpoint: "/d/jobs/job-1/learner/checkpoints/step-200.ckpt".into(),
                    steps: 50,
                    ..Default::default()
                })),
            }),
            state: pb::JobState::Running as i32,
            step: 210,
            ..Default::default()
        });
        let line = progress.apply(Update::Event(pb::JobEvent {
            kind: "process_started".into(),
            message: "actor-1 pid 42".into(),
            ..Default::default()
        }));
        assert_eq!(
            line.as_deref(),
            Some("job-5 process_started: actor-1 pid 42")
        );
        assert_eq!(progress.line(false), "job-5  RUNNING  step 210/250 (84%)");
        assert_eq!(checkpoint_step("x/step-17.ckpt"), Some(17));
        assert_eq!(checkpoint_step("x/latest.ckpt"), None);
    }

    #[test]
    fn a_board_is_a_summary_line_over_one_line_per_job() {
        let running = Progress::new(train_job(100, pb::JobState::Running));
        let mut evaluating = Progress::new(pb::Job {
            id: "job-9".into(),
            spec: Some(pb::JobSpec {
                kind: Some(pb::job_spec::Kind::Evaluate(pb::EvaluateJob::default())),
            }),
            state: pb::JobState::Running as i32,
            ..Default::default()
        });
        evaluating.apply(metric(0, 0, 1.0));
        let lines = Board::lines("demo: 1/3 succeeded", &[&running, &evaluating], false);
        assert_eq!(
            lines,
            [
                "demo: 1/3 succeeded",
                "  job-3  RUNNING  step 100/500 (20%)",
                "  job-9 evaluate RUNNING  (rows arrive when the whole suite has run)",
            ]
        );
    }
}
