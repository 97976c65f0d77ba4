//! Resuming an experiment: `results/<name>/state.json` maps each planned job's key to the id
//! of the job submitted for it. On a rerun every recorded job is looked up, and
//! [`triage`] decides, in plan order, what each planned job needs: a SUCCEEDED job is reused
//! (with its checkpoint), a PENDING or RUNNING one is followed, and a FAILED, CANCELLED,
//! unknown or different one (another orchestrator's job of that id, or a file whose budget
//! changed) is submitted again, with every job that starts from its checkpoint.

use std::collections::BTreeMap;
use std::path::Path;

use hrl_proto::v1 as pb;
use serde::{Deserialize, Serialize};

use super::plan::{final_checkpoint, PlannedJob};
use crate::cli::client::CliError;
use crate::cli::progress::state_name;

/// The state file of one experiment run directory.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct State {
    /// The experiment's name and scale; a state file of another is refused.
    pub experiment: String,
    pub scale: String,
    /// Planned job key -> job id.
    pub jobs: BTreeMap<String, String>,
}

impl State {
    /// The state at `path`, or an empty one for `experiment` at `scale` when there is none.
    pub fn load(path: &Path, experiment: &str, scale: &str) -> Result<State, CliError> {
        let text = match std::fs::read_to_string(path) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Ok(State {
                    experiment: experiment.into(),
                    scale: scale.into(),
                    jobs: BTreeMap::new(),
                })
            }
            Err(source) => {
                return Err(CliError::Io {
                    what: "reading",
                    path: path.into(),
                    source,
                })
            }
        };
        let state: State = serde_json::from_str(&text).map_err(|e| {
            CliError::Invalid(format!(
                "{}: not an experiment state file ({e}); move it away to start afresh",
                path.display()
            ))
        })?;
        if (state.experiment.as_str(), state.scale.as_str()) != (experiment, scale) {
            return Err(CliError::Invalid(format!(
                "{} belongs to experiment '{}' at scale {}, not '{experiment}' at {scale}",
                path.display(),
                state.experiment,
                state.scale
            )));
        }
        Ok(state)
    }

    /// Writes the state to `path` atomically (a temporary file renamed over it).
    pub fn save(&self, path: &Path) -> Result<(), CliError> {
        let io = |what, source| CliError::Io {
            what,
            path: path.into(),
            source,
        };
        let text = serde_json::to_string_pretty(self).expect("plain values serialize") + "\n";
        let temporary = path.with_extension("json.tmp");
        std::fs::write(&temporary, text).map_err(|e| io("writing", e))?;
        std::fs::rename(&temporary, path).map_err(|e| io("replacing", e))
    }
}

/// What a planned job needs on this run.
#[derive(Clone, Debug, PartialEq)]
pub enum Decision {
    /// Its recorded job SUCCEEDED: nothing to run; its results (and checkpoint) are used.
    Reuse(String),
    /// Its recorded job is PENDING or RUNNING: follow it.
    Follow(String),
    /// Submit it (once the job it starts from has succeeded); `why` says why a recorded job
    /// is not used.
    Submit { why: Option<String> },
}

/// The decision for each job of `plan` (in order), given the state's `recorded` ids and
/// the jobs the orchestrator knows among them (`found`, by id).
pub fn triage(
    plan: &[PlannedJob],
    recorded: &BTreeMap<String, String>,
    found: &BTreeMap<String, pb::Job>,
) -> Vec<Decision> {
    let mut decisions: Vec<Decision> = Vec::with_capacity(plan.len());
    for job in plan {
        let after = job.after.as_ref().map(|key| {
            let index = plan
                .iter()
                .position(|j| &j.key == key)
                .expect("a dependency is planned");
            (&plan[index], &decisions[index])
        });
        let decision = match (recorded.get(&job.key), after) {
            (None, _) => Decision::Submit { why: None },
            (Some(_), Some((from, Decision::Submit { .. }))) => Decision::Submit {
                why: Some(format!("{} runs again", from.key)),
            },
            (Some(id), after) => match found.get(id) {
                None => Decision::Submit {
                    why: Some(format!("the orchestrator has no job {id}")),
                },
                Some(recorded_job) => {
                    let checkpoint = after.and_then(|(from, _)| {
                        let id = recorded.get(&from.key)?;
                        final_checkpoint(found.get(id)?)
                    });
                    let expected = job.spec(checkpoint.as_deref());
                    if recorded_job.spec.as_ref() != Some(&expected) {
                        Decision::Submit {
                            why: Some(format!(
                                "{id} is not this job (its request differs: another \
                                 orchestrator's job, or the file changed)"
                            )),
                        }
                    } else {
                        match pb::JobState::try_from(recorded_job.state) {
                            Ok(pb::JobState::Succeeded) => Decision::Reuse(id.clone()),
                            Ok(pb::JobState::Pending | pb::JobState::Running) => {
                                Decision::Follow(id.clone())
                            }
                            _ => Decision::Submit {
                                why: Some(format!(
                                    "{id} ended {}: {}",
                                    state_name(recorded_job.state),
                                    recorded_job.reason
                                )),
                            },
                        }
                    }
                }
            },
        };
        decisions.push(decision);
    }
    decisions
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::experiment::file::{parse, tests::GOOD};
    use crate::cli::experiment::plan::{plan, Scale};

    /// The job the orchestrator holds for `planned` as `id`: the planned request (from the
    /// checkpoint of `from`), in `state`.
    fn job(planned: &PlannedJob, id: &str, from: Option<&pb::Job>, state: pb::JobState) -> pb::Job {
        let checkpoint = from.and_then(final_checkpoint);
        pb::Job {
            id: id.into(),
            spec: Some(planned.spec(checkpoint.as_deref())),
            state: state as i32,
            work_dir: format!("/data/jobs/{id}"),
            reason: if state == pb::JobState::Failed {
                "learner crashed".into()
            } else {
                String::new()
            },
            ..Default::default()
        }
    }

    #[test]
    fn a_rerun_submits_only_what_did_not_succeed_and_what_starts_from_it() {
        let experiment = parse(std::path::Path::new("x.toml"), GOOD).unwrap();
        let plan = plan(&experiment, Scale::Smoke);
        let keys: Vec<&str> = plan.iter().map(|j| j.key.as_str()).collect();
        assert_eq!(keys.len(), 8);
        // Recorded: director's train SUCCEEDED and one of its evaluations SUCCEEDED, the
        // other RUNNING; dreamerv3's train FAILED with one evaluation recorded (impossible
        // to reuse: its checkpoint's job runs again); one fine-tuning of a job id the
        // orchestrator does not know.
        let director = job(&plan[0], "job-1", None, pb::JobState::Succeeded);
        let dreamer = job(&plan[1], "job-2", None, pb::JobState::Failed);
        let eval_a = job(&plan[2], "job-3", Some(&director), pb::JobState::Succeeded);
        let eval_b = job(&plan[3], "job-4", Some(&director), pb::JobState::Running);
        let eval_c = job(&plan[4], "job-5", Some(&dreamer), pb::JobState::Succeeded);
        let recorded: BTreeMap<String, String> = [
            (0, "job-1"),
            (1, "job-2"),
            (2, "job-3"),
            (3, "job-4"),
            (4, "job-5"),
            (6, "job-9"),
        ]
        .into_iter()
        .map(|(i, id)| (plan[i].key.clone(), id.to_string()))
        .collect();
        let found: BTreeMap<String, pb::Job> = [director, dreamer, eval_a, eval_b, eval_c]
            .into_iter()
            .map(|j| (j.id.clone(), j))
            .collect();
        let decisions = triage(&plan, &recorded, &found);
        let submit = |why: Option<&str>| Decision::Submit {
            why: why.map(String::from),
        };
        assert_eq!(
            decisions,
            [
                Decision::Reuse("job-1".into()),
                submit(Some("job-2 ended FAILED: learner crashed")),
                Decision::Reuse("job-3".into()),
                Decision::Follow("job-4".into()),
                submit(Some("train/box5/dreamerv3/seed0 runs again")),
                submit(None),
                submit(Some("the orchestrator has no job job-9")),
                submit(None),
            ],
            "{keys:?}"
        );
    }

    #[test]
    fn a_recorded_job_with_another_request_is_not_reused() {
        let experiment = parse(std::path::Path::new("x.toml"), GOOD).unwrap();
        let plan = plan(&experiment, Scale::Smoke);
        // job-1 trained with other steps (the file changed, or another orchestrator's job-1).
        let mut other = job(&plan[0], "job-1", None, pb::JobState::Succeeded);
        if let Some(pb::job_spec::Kind::Train(t)) =
            other.spec.as_mut().and_then(|s| s.kind.as_mut())
        {
            t.steps = 999;
        }
        let recorded = BTreeMap::from([(plan[0].key.clone(), "job-1".to_string())]);
        let found = BTreeMap::from([("job-1".to_string(), other)]);
        let decisions = triage(&plan, &recorded, &found);
        assert!(
            matches!(&decisions[0], Decision::Submit { why: Some(w) } if w.starts_with("job-1 is not this job")),
            "{decisions:?}"
        );
    }

    #[test]
    fn the_state_file_round_trips_and_refuses_another_experiment() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("state.json");
        let fresh = State::load(&path, "demo", "smoke").unwrap();
        assert!(fresh.jobs.is_empty());
        let mut state = fresh.clone();
        state
            .jobs
            .insert("train/box5/director/seed0".into(), "job-7".into());
        state.save(&path).unwrap();
        assert_eq!(State::load(&path, "demo", "smoke").unwrap(), state);
        let e = State::load(&path, "demo", "real").unwrap_err().to_string();
        assert!(
            e.contains("belongs to experiment 'demo' at scale smoke"),
            "{e}"
        );
    }
}
