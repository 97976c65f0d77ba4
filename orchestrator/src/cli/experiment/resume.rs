//! Resuming an experiment: `results/<name>/state.json` maps each planned job's key to the id
//! of the job submitted for it. On a rerun every recorded job is looked up, and
//! [`triage`] decides, in plan order, what each planned job needs: a SUCCEEDED job is reused
//! (with its checkpoint), a PENDING or RUNNING one is followed, and a FAILED, CANCELLED,
//! unknown or different one (another orchestrator's job of that id, or a file whose budget
//! changed) is submitted again, with every job that starts from its checkpoint.
//!
//! `--reuse-from DIR` offers another experiment's run (its `state.json`) besides: [`adopt`]
//! gives a planned job that has no usable job of its own a SUCCEEDED job of that run whose
//! request is identical (a goal-horizon sweep's default-K entry is Table 2's pretraining).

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

    /// The state file of another experiment's run at `path` (`--reuse-from`): any
    /// experiment, the same `scale` (a smoke job is not a real one); it must exist.
    pub fn load_other(path: &Path, scale: &str) -> Result<State, CliError> {
        if !path.is_file() {
            return Err(CliError::Invalid(format!(
                "--reuse-from: {} does not exist (give the report directory of an \
                 experiment run, the one that holds its state.json)",
                path.display()
            )));
        }
        let text = std::fs::read_to_string(path).map_err(|source| CliError::Io {
            what: "reading",
            path: path.into(),
            source,
        })?;
        let state: State = serde_json::from_str(&text).map_err(|e| {
            CliError::Invalid(format!(
                "--reuse-from: {} is not an experiment state file ({e})",
                path.display()
            ))
        })?;
        if state.scale != scale {
            return Err(CliError::Invalid(format!(
                "--reuse-from: {} is a run at scale {}, not {scale}",
                path.display(),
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

/// A SUCCEEDED job of another experiment's run, offered by `--reuse-from`.
#[derive(Clone, Debug)]
pub struct Offered {
    pub job: pb::Job,
    /// Where it comes from, for the board: `<experiment>'s <key>`.
    pub from: String,
}

/// One job [`adopt`] took: the planned key, the job id, where it came from.
#[derive(Clone, Debug, PartialEq)]
pub struct Adopted {
    pub key: String,
    pub id: String,
    pub from: String,
}

/// Gives each job of `plan` (in order) that has no usable recorded job (none, one the
/// orchestrator does not know, or one that ended FAILED or CANCELLED) an `offered` job
/// whose request is identical to the planned one: the same kind, agent, task, preset,
/// overrides, budget, seed and layout, and for a job that starts from a checkpoint the same
/// checkpoint (so it starts from the job this plan uses, adopted or its own). Each one
/// taken is recorded in `recorded` and `found`; an offered job serves at most one key.
pub fn adopt(
    plan: &[PlannedJob],
    recorded: &mut BTreeMap<String, String>,
    found: &mut BTreeMap<String, pb::Job>,
    offered: &[Offered],
) -> Vec<Adopted> {
    let mut adopted = Vec::new();
    for job in plan {
        // A job that starts from another needs that job's final checkpoint to know its
        // request; without one it cannot be matched yet.
        let checkpoint = match &job.after {
            None => None,
            Some(from) => match recorded
                .get(from)
                .and_then(|id| found.get(id))
                .and_then(final_checkpoint)
            {
                Some(checkpoint) => Some(checkpoint),
                None => continue,
            },
        };
        let expected = job.spec(checkpoint.as_deref());
        let usable = recorded
            .get(&job.key)
            .and_then(|id| found.get(id))
            .is_some_and(|j| {
                j.spec.as_ref() == Some(&expected)
                    && !matches!(
                        pb::JobState::try_from(j.state),
                        Ok(pb::JobState::Failed | pb::JobState::Cancelled)
                    )
            });
        if usable {
            continue;
        }
        let taken = |id: &str| recorded.values().any(|r| r == id);
        let Some(offer) = offered.iter().find(|o| {
            o.job.state == pb::JobState::Succeeded as i32
                && o.job.spec.as_ref() == Some(&expected)
                && !taken(&o.job.id)
        }) else {
            continue;
        };
        recorded.insert(job.key.clone(), offer.job.id.clone());
        found.insert(offer.job.id.clone(), offer.job.clone());
        adopted.push(Adopted {
            key: job.key.clone(),
            id: offer.job.id.clone(),
            from: offer.from.clone(),
        });
    }
    adopted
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

    /// Another experiment's run offers its jobs: a planned job with the very same request
    /// is adopted (and what starts from it, when its request is the same too); one whose
    /// request differs in anything is not; a job of this run's own that is usable stays.
    #[test]
    fn adopt_takes_only_succeeded_jobs_with_the_very_same_request() {
        let experiment = parse(std::path::Path::new("x.toml"), GOOD).unwrap();
        let plan = plan(&experiment, Scale::Smoke);
        // plan: 0 train director s0, 1 train dreamerv3 s0, 2..3 evals of 0, 4..5 evals of 1,
        // 6..7 fine-tunes of 0.
        let director = job(&plan[0], "job-1", None, pb::JobState::Succeeded);
        let mut dreamer = job(&plan[1], "job-2", None, pb::JobState::Succeeded);
        if let Some(pb::job_spec::Kind::Train(t)) =
            dreamer.spec.as_mut().and_then(|s| s.kind.as_mut())
        {
            t.overrides.push("model_opt.lr=1e-3".into());
        }
        let eval = job(&plan[2], "job-3", Some(&director), pb::JobState::Succeeded);
        let failed_tune = job(&plan[6], "job-4", Some(&director), pb::JobState::Failed);
        let offered: Vec<Offered> = [director, dreamer, eval, failed_tune]
            .into_iter()
            .map(|job| Offered {
                from: format!("other's {}", job.id),
                job,
            })
            .collect();
        let mut recorded = BTreeMap::new();
        let mut found = BTreeMap::new();
        let adopted = adopt(&plan, &mut recorded, &mut found, &offered);
        let taken: Vec<(&str, &str)> = adopted
            .iter()
            .map(|a| (a.key.as_str(), a.id.as_str()))
            .collect();
        assert_eq!(
            taken,
            [
                (plan[0].key.as_str(), "job-1"),
                (plan[2].key.as_str(), "job-3")
            ]
        );
        assert_eq!(adopted[0].from, "other's job-1");
        assert_eq!(recorded.len(), 2);
        let decisions = triage(&plan, &recorded, &found);
        assert_eq!(decisions[0], Decision::Reuse("job-1".into()));
        assert_eq!(decisions[2], Decision::Reuse("job-3".into()));
        assert_eq!(
            decisions[1],
            Decision::Submit { why: None },
            "other overrides"
        );
        assert_eq!(
            decisions[6],
            Decision::Submit { why: None },
            "offered one FAILED"
        );

        // A job of this run's own that is usable is kept; a failed one is replaced.
        let own = job(&plan[0], "job-9", None, pb::JobState::Running);
        let mut recorded = BTreeMap::from([(plan[0].key.clone(), "job-9".to_string())]);
        let mut found = BTreeMap::from([("job-9".to_string(), own.clone())]);
        let adopted = adopt(&plan, &mut recorded, &mut found, &offered);
        assert!(adopted.iter().all(|a| a.key != plan[0].key), "{adopted:?}");
        assert_eq!(recorded[&plan[0].key], "job-9");
        // The evaluation offered starts from job-1's checkpoint, not job-9's: not the same.
        assert!(adopted.iter().all(|a| a.key != plan[2].key), "{adopted:?}");
        let mut failed = own;
        failed.state = pb::JobState::Failed as i32;
        let mut recorded = BTreeMap::from([(plan[0].key.clone(), "job-9".to_string())]);
        let mut found = BTreeMap::from([("job-9".to_string(), failed)]);
        let adopted = adopt(&plan, &mut recorded, &mut found, &offered);
        assert_eq!(adopted.len(), 2, "{adopted:?}");
        assert_eq!(recorded[&plan[0].key], "job-1");
    }

    #[test]
    fn another_runs_state_file_must_exist_and_be_at_the_same_scale() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("state.json");
        let e = State::load_other(&path, "real").unwrap_err().to_string();
        assert!(e.contains("does not exist"), "{e}");
        let mut state = State::load(&path, "table2", "smoke").unwrap();
        state
            .jobs
            .insert("train/box5/director/seed0".into(), "job-1".into());
        state.save(&path).unwrap();
        assert_eq!(State::load_other(&path, "smoke").unwrap(), state);
        let e = State::load_other(&path, "real").unwrap_err().to_string();
        assert!(e.contains("is a run at scale smoke, not real"), "{e}");
        std::fs::write(&path, "{").unwrap();
        assert!(State::load_other(&path, "smoke").is_err());
    }
}
