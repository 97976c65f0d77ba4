//! `hrl experiment run FILE`: submits an experiment's jobs through the JobService, Train jobs
//! first and each evaluation or fine-tuning once the Train job whose final checkpoint it
//! starts from has SUCCEEDED, at most `max_running` at a time; follows them on a
//! [`Board`]; records every submission in `state.json` at once (so a stop loses nothing: a
//! rerun follows what still runs and submits only what is missing or failed); writes the
//! report so far each time a job ends, and the whole report once nothing more can run.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use hrl_proto::v1 as pb;
use pb::job_update::Update;
use tokio_stream::{StreamExt, StreamMap};

use super::file::Experiment;
use super::plan::{final_checkpoint, plan, JobKind, PlannedJob, Scale};
use super::report::{self, Outcome};
use super::resume::{adopt, triage, Decision, Offered, State};
use crate::cli::client::{CliError, Jobs};
use crate::cli::commands::metric_rows;
use crate::cli::progress::{is_final, state_name, Board, Progress};

/// How `hrl experiment run` runs a file.
#[derive(Clone, Debug)]
pub struct RunOptions {
    pub scale: Scale,
    /// The results root: the report goes to `<results>/<name>/` (`<name>-smoke/` at smoke
    /// scale).
    pub results: PathBuf,
    /// Jobs submitted and not finished at any time.
    pub max_running: usize,
    /// Draw the board in place (stderr is a terminal).
    pub terminal: bool,
    /// Report directories of other experiments' runs (`--reuse-from`) whose SUCCEEDED jobs
    /// this run takes for the planned jobs with the very same request.
    pub reuse_from: Vec<PathBuf>,
}

/// `<results>/<name>` or `<results>/<name>-smoke`.
pub fn run_dir(experiment: &Experiment, options: &RunOptions) -> PathBuf {
    match options.scale {
        Scale::Real => options.results.join(&experiment.name),
        Scale::Smoke => options.results.join(format!("{}-smoke", experiment.name)),
    }
}

/// One planned job while the experiment runs.
enum Slot {
    /// Not submitted yet (its dependency has not succeeded, or no room).
    Waiting,
    Active(Box<Progress>),
    /// Finished (this run or before).
    Done(Box<pb::Job>),
    /// It cannot run: why (a refused request, a dependency that did not succeed).
    NotRun(String),
}

/// What a finished run did.
#[derive(Debug)]
pub struct RunReport {
    pub dir: PathBuf,
    pub written: Vec<PathBuf>,
    pub notes: Vec<String>,
    pub succeeded: usize,
    pub planned: usize,
}

/// Runs `experiment` to the end (every job finished or unable to run) and writes its report.
pub async fn run(
    client: &mut Jobs,
    experiment: &Experiment,
    options: &RunOptions,
) -> Result<RunReport, CliError> {
    let plan = plan(experiment, options.scale);
    let dir = run_dir(experiment, options);
    std::fs::create_dir_all(&dir).map_err(|source| CliError::Io {
        what: "creating",
        path: dir.clone(),
        source,
    })?;
    let state_path = dir.join("state.json");
    let mut state = State::load(&state_path, &experiment.name, options.scale.name())?;
    let mut found = BTreeMap::new();
    for id in state.jobs.values() {
        match client
            .get_job(pb::GetJobRequest { job_id: id.clone() })
            .await
        {
            Ok(job) => {
                found.insert(id.clone(), job.into_inner());
            }
            Err(status) if status.code() == tonic::Code::NotFound => {}
            Err(status) => return Err(status.into()),
        }
    }
    let mut board = Board::new(options.terminal);
    let offered = offered(client, &options.reuse_from, options.scale.name()).await?;
    let adopted = adopt(&plan, &mut state.jobs, &mut found, &offered);
    if !adopted.is_empty() {
        state.save(&state_path)?;
        for a in &adopted {
            board.say(&format!(
                "{}: reuses {} ({}): the same request",
                a.key, a.id, a.from
            ));
        }
    }
    let mut slots: Vec<Slot> = Vec::with_capacity(plan.len());
    let mut streams = StreamMap::new();
    for (index, decision) in triage(&plan, &state.jobs, &found).into_iter().enumerate() {
        slots.push(match decision {
            Decision::Reuse(id) => Slot::Done(Box::new(found[&id].clone())),
            Decision::Follow(id) => {
                streams.insert(index, watch(client, &id).await?);
                Slot::Active(Box::new(Progress::new(found[&id].clone())))
            }
            Decision::Submit { why } => {
                if let Some(why) = why {
                    board.say(&format!("{}: runs again: {why}", plan[index].key));
                }
                Slot::Waiting
            }
        });
    }
    // Finished jobs' outcomes, fetched once each.
    let mut fetched: Vec<Option<Outcome>> = vec![None; plan.len()];
    let reused = slots.iter().filter(|s| matches!(s, Slot::Done(_))).count();
    if reused > 0 {
        board.say(&format!(
            "{}: {reused} of {} jobs already succeeded (from {})",
            experiment.name,
            plan.len(),
            state_path.display()
        ));
    }
    loop {
        submit_ready(
            client,
            &plan,
            &mut slots,
            &mut streams,
            &mut state,
            &state_path,
            options.max_running,
            &mut board,
        )
        .await?;
        let active: Vec<usize> = (0..slots.len())
            .filter(|i| matches!(slots[*i], Slot::Active(_)))
            .collect();
        if active.is_empty() {
            break;
        }
        draw(&mut board, experiment, &slots, false);
        let Some((index, message)) = streams.next().await else {
            return Err(CliError::Invalid(
                "the orchestrator ended every job stream while jobs were unfinished".into(),
            ));
        };
        let update = message?.update;
        let Slot::Active(progress) = &mut slots[index] else {
            continue;
        };
        let (finished, event, changed) = match update {
            Some(Update::Job(job)) if is_final(job.state) => (Some(job), None, true),
            Some(update) => {
                let changed = matches!(update, Update::Job(_));
                (None, progress.apply(update), changed)
            }
            None => (None, None, false),
        };
        if let Some(event) = event {
            board.say(&event);
        }
        if let Some(job) = finished {
            streams.remove(&index);
            let reason = if job.reason.is_empty() {
                String::new()
            } else {
                format!(": {}", job.reason)
            };
            board.say(&format!(
                "{} {} {}{reason}",
                plan[index].key,
                job.id,
                state_name(job.state)
            ));
            slots[index] = Slot::Done(Box::new(job));
            // The report so far, so that a long run stopped part way leaves its finished
            // jobs' tables and curves (the rest listed as running or waiting).
            let so_far = outcomes(client, &plan, &slots, &mut fetched).await?;
            if so_far.iter().any(|o| o.pending) {
                report::write(&dir, experiment, options.scale, &plan, &so_far)?;
                board.say(&format!(
                    "{}: report so far in {} ({} of {} jobs finished)",
                    experiment.name,
                    dir.display(),
                    so_far.iter().filter(|o| !o.pending).count(),
                    plan.len()
                ));
            }
        }
        draw(&mut board, experiment, &slots, changed);
    }
    draw(&mut board, experiment, &slots, true);
    let outcomes = outcomes(client, &plan, &slots, &mut fetched).await?;
    debug_assert!(
        outcomes.iter().all(|o| !o.pending),
        "the loop ends when none is left"
    );
    let (written, notes) = report::write(&dir, experiment, options.scale, &plan, &outcomes)?;
    let succeeded = report::succeeded(&outcomes);
    Ok(RunReport {
        dir,
        written,
        notes,
        succeeded,
        planned: plan.len(),
    })
}

/// The SUCCEEDED jobs of the runs in `dirs` (each one's `state.json`), as the orchestrator
/// knows them now.
async fn offered(
    client: &mut Jobs,
    dirs: &[PathBuf],
    scale: &str,
) -> Result<Vec<Offered>, CliError> {
    let mut offered = Vec::new();
    for dir in dirs {
        let other = State::load_other(&dir.join("state.json"), scale)?;
        for (key, id) in &other.jobs {
            let job = match client
                .get_job(pb::GetJobRequest { job_id: id.clone() })
                .await
            {
                Ok(job) => job.into_inner(),
                Err(status) if status.code() == tonic::Code::NotFound => continue,
                Err(status) => return Err(status.into()),
            };
            if job.state == pb::JobState::Succeeded as i32 {
                offered.push(Offered {
                    job,
                    from: format!("{}'s {key}", other.experiment),
                });
            }
        }
    }
    Ok(offered)
}

async fn watch(client: &mut Jobs, id: &str) -> Result<tonic::Streaming<pb::JobUpdate>, CliError> {
    Ok(client
        .watch_job(pb::WatchJobRequest {
            job_id: id.to_string(),
        })
        .await?
        .into_inner())
}

/// A finished job with its rows: a SUCCEEDED Evaluate job's evaluation, a Train or FineTune
/// job's metric rows (whatever it recorded, also when it failed).
async fn outcome(
    client: &mut Jobs,
    planned: &PlannedJob,
    job: pb::Job,
) -> Result<Outcome, CliError> {
    let mut outcome = Outcome::default();
    match planned.kind {
        JobKind::Evaluate if job.state == pb::JobState::Succeeded as i32 => {
            let table = client
                .get_evaluation(pb::GetEvaluationRequest {
                    job_id: job.id.clone(),
                })
                .await?
                .into_inner();
            outcome.evaluation = table.rows;
            outcome.top_down = table.top_down;
        }
        JobKind::Evaluate => {}
        JobKind::Train | JobKind::Finetune => outcome.metrics = metric_rows(client, &job).await?,
    }
    outcome.job = Some(job);
    Ok(outcome)
}

/// Every planned job's outcome as things stand: a finished job's with its rows (fetched into
/// `fetched` the first time), a running one as last reported and a waiting one, both
/// `pending`, and one that cannot run with why.
async fn outcomes(
    client: &mut Jobs,
    plan: &[PlannedJob],
    slots: &[Slot],
    fetched: &mut [Option<Outcome>],
) -> Result<Vec<Outcome>, CliError> {
    let mut outcomes = Vec::with_capacity(plan.len());
    for (index, (job, slot)) in plan.iter().zip(slots).enumerate() {
        outcomes.push(match slot {
            Slot::Done(done) => match &fetched[index] {
                Some(known) => known.clone(),
                None => {
                    let known = outcome(client, job, (**done).clone()).await?;
                    fetched[index] = Some(known.clone());
                    known
                }
            },
            Slot::NotRun(why) => Outcome {
                note: Some(why.clone()),
                ..Outcome::default()
            },
            Slot::Active(progress) => Outcome {
                job: Some(progress.job.clone()),
                pending: true,
                ..Outcome::default()
            },
            Slot::Waiting => Outcome {
                note: Some("not submitted yet".into()),
                pending: true,
                ..Outcome::default()
            },
        });
    }
    Ok(outcomes)
}

fn draw(board: &mut Board, experiment: &Experiment, slots: &[Slot], force: bool) {
    let count = |f: fn(&Slot) -> bool| slots.iter().filter(|s| f(s)).count();
    let succeeded =
        count(|s| matches!(s, Slot::Done(j) if j.state == pb::JobState::Succeeded as i32));
    let failed = count(|s| {
        matches!(s, Slot::NotRun(_))
            || matches!(s, Slot::Done(j) if j.state != pb::JobState::Succeeded as i32)
    });
    let summary = format!(
        "{}: {succeeded}/{} succeeded, {} running, {} waiting, {failed} failed or not run",
        experiment.name,
        slots.len(),
        count(|s| matches!(s, Slot::Active(_))),
        count(|s| matches!(s, Slot::Waiting)),
    );
    let jobs: Vec<&Progress> = slots
        .iter()
        .filter_map(|s| match s {
            Slot::Active(p) => Some(p.as_ref()),
            _ => None,
        })
        .collect();
    board.draw(&summary, &jobs, force);
}

/// Submits, in plan order, every waiting job whose dependency has succeeded while fewer than
/// `max_running` jobs run; marks those whose dependency did not succeed as not run.
#[allow(clippy::too_many_arguments)]
async fn submit_ready(
    client: &mut Jobs,
    plan: &[PlannedJob],
    slots: &mut [Slot],
    streams: &mut StreamMap<usize, tonic::Streaming<pb::JobUpdate>>,
    state: &mut State,
    state_path: &Path,
    max_running: usize,
    board: &mut Board,
) -> Result<(), CliError> {
    for index in 0..plan.len() {
        if !matches!(slots[index], Slot::Waiting) {
            continue;
        }
        let job = &plan[index];
        let checkpoint = match &job.after {
            None => None,
            Some(key) => {
                let from = plan.iter().position(|j| &j.key == key).expect("planned");
                match &slots[from] {
                    Slot::Waiting | Slot::Active(_) => continue,
                    Slot::Done(done) if done.state == pb::JobState::Succeeded as i32 => {
                        final_checkpoint(done)
                    }
                    Slot::Done(done) => {
                        let why = format!("{key} ({}) ended {}", done.id, state_name(done.state));
                        board.say(&format!("{}: not run: {why}", job.key));
                        slots[index] = Slot::NotRun(why);
                        continue;
                    }
                    Slot::NotRun(_) => {
                        let why = format!("{key} did not run");
                        board.say(&format!("{}: not run: {why}", job.key));
                        slots[index] = Slot::NotRun(why);
                        continue;
                    }
                }
            }
        };
        let running = slots
            .iter()
            .filter(|s| matches!(s, Slot::Active(_)))
            .count();
        if running >= max_running.max(1) {
            continue;
        }
        let request = pb::SubmitJobRequest {
            spec: Some(job.spec(checkpoint.as_deref())),
        };
        let submitted = match client.submit_job(request).await {
            Ok(response) => response.into_inner(),
            Err(status)
                if matches!(
                    status.code(),
                    tonic::Code::InvalidArgument
                        | tonic::Code::NotFound
                        | tonic::Code::FailedPrecondition
                ) =>
            {
                let why = format!("refused: {}", CliError::from(status));
                board.say(&format!("{}: {why}", job.key));
                slots[index] = Slot::NotRun(why);
                continue;
            }
            Err(status) => return Err(status.into()),
        };
        state.jobs.insert(job.key.clone(), submitted.id.clone());
        state.save(state_path)?;
        board.say(&format!(
            "{}: submitted {} ({})",
            job.key,
            submitted.id,
            job.kind.name()
        ));
        if is_final(submitted.state) {
            slots[index] = Slot::Done(Box::new(submitted));
        } else {
            streams.insert(index, watch(client, &submitted.id).await?);
            slots[index] = Slot::Active(Box::new(Progress::new(submitted)));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;

    use super::*;
    use crate::cli::client::connect;
    use crate::cli::experiment::file::{parse, tests::GOOD};
    use crate::cli::metrics::tests::record;
    use crate::launcher::recording::InProcessService;
    use crate::validate::JobPlan;

    const TOKEN: &str = "experiment-test-token";

    /// Plays the data plane for the recording launcher: every launched job finishes at
    /// once, a Train job with its final checkpoint (a real tiny agent, so that evaluations
    /// and fine-tunings of it validate) and episode metrics, an Evaluate job with maze rows,
    /// a FineTune job with a rising return. While `fail_dreamer` is set, DreamerV3's Train
    /// jobs FAIL instead.
    fn play_jobs(service: &InProcessService, fail_dreamer: Arc<AtomicBool>) {
        let (store, launcher) = (service.store.clone(), service.launcher.clone());
        tokio::spawn(async move {
            let mut done = 0;
            loop {
                let launched = launcher.launched.lock().unwrap().clone();
                for (id, plan) in &launched[done..] {
                    let job = store.get_job(id).unwrap().unwrap();
                    match plan {
                        JobPlan::Train(train)
                            if train.agent == hrl_agent::AgentKind::Dreamerv3
                                && fail_dreamer.load(Ordering::SeqCst) =>
                        {
                            store
                                .set_state(id, pb::JobState::Failed, "learner crashed")
                                .unwrap();
                            continue;
                        }
                        JobPlan::Train(train) => {
                            if train.init_checkpoint.is_none() {
                                let path = final_checkpoint(&job).unwrap();
                                std::fs::create_dir_all(Path::new(&path).parent().unwrap())
                                    .unwrap();
                                let config =
                                    hrl_agent::AgentConfig::preset(&train.preset, &train.overrides)
                                        .unwrap();
                                hrl_agent::build(config)
                                    .unwrap()
                                    .save(Path::new(&path))
                                    .unwrap();
                            }
                            for k in 1..=12 {
                                let row =
                                    record(k, 1500.0 * k as f64, 1, -20000.0 + 1200.0 * k as f64);
                                let values: std::collections::BTreeMap<String, f64> =
                                    row.values.into_iter().collect();
                                store.put_metric(id, "learner", k, k, &values).unwrap();
                            }
                        }
                        JobPlan::Evaluate(eval) => {
                            let task = pb::TaskSpec {
                                name: eval.task.name.into(),
                                mode: "eval".into(),
                                params: Default::default(),
                            };
                            let rows: Vec<pb::EvaluationRow> = [(1.0, 700.0), (0.0, -1.0)]
                                .iter()
                                .enumerate()
                                .flat_map(|(episode, (success, steps))| {
                                    [("success", *success), ("steps_to_first_reach", *steps)].map(
                                        |(metric, value)| pb::EvaluationRow {
                                            job_id: id.clone(),
                                            task: Some(task.clone()),
                                            episode: episode as i32,
                                            metric: metric.into(),
                                            value,
                                        },
                                    )
                                })
                                .collect();
                            store.add_evaluations(id, &rows, &[]).unwrap();
                        }
                    }
                    store.set_state(id, pb::JobState::Succeeded, "").unwrap();
                }
                done = launched.len();
                tokio::time::sleep(std::time::Duration::from_millis(20)).await;
            }
        });
    }

    fn kinds(launched: &[(String, JobPlan)]) -> Vec<&'static str> {
        launched
            .iter()
            .map(|(_, plan)| match plan {
                JobPlan::Train(t) if t.init_checkpoint.is_some() => "finetune",
                JobPlan::Train(_) => "train",
                JobPlan::Evaluate(_) => "evaluate",
            })
            .collect()
    }

    #[tokio::test]
    async fn a_run_submits_in_dependency_order_and_a_rerun_submits_only_what_failed() {
        let tmp = tempfile::tempdir().unwrap();
        let service = InProcessService::start_in(TOKEN, tmp.path().join("jobs")).await;
        let fail_dreamer = Arc::new(AtomicBool::new(true));
        play_jobs(&service, fail_dreamer.clone());
        let mut client = connect(&service.address.to_string(), Some(TOKEN))
            .await
            .unwrap();
        let text = GOOD.replace(
            "[[evaluate]]",
            "[metrics]\nsolve_window = 3\n\n[[evaluate]]",
        );
        let experiment = parse(Path::new("experiments/good.toml"), &text).unwrap();
        let options = RunOptions {
            scale: Scale::Smoke,
            results: tmp.path().join("results"),
            max_running: 2,
            terminal: false,
            reuse_from: Vec::new(),
        };

        let first = run(&mut client, &experiment, &options).await.unwrap();
        assert_eq!(first.dir, tmp.path().join("results/good-smoke"));
        // Director's train, its 2 evaluations and 2 fine-tunings succeed; DreamerV3's train
        // fails and its 2 evaluations cannot run.
        assert_eq!((first.succeeded, first.planned), (5, 8));
        let launched = service.launcher.launched.lock().unwrap().clone();
        assert_eq!(
            kinds(&launched),
            ["train", "train", "evaluate", "evaluate", "finetune", "finetune"]
        );
        let state = State::load(&first.dir.join("state.json"), "good", "smoke").unwrap();
        assert_eq!(state.jobs.len(), 6);
        assert_eq!(state.jobs["train/box5/dreamerv3/seed0"], "job-2");
        let jobs = std::fs::read_to_string(first.dir.join("jobs.csv")).unwrap();
        assert!(
            jobs.contains("eval/box5/dreamerv3/seed0/ant_box9/sample,evaluate,,NOT_RUN,train/box5/dreamerv3/seed0 (job-2) ended FAILED"),
            "{jobs}"
        );
        let zero_shot = std::fs::read_to_string(first.dir.join("zero-shot.md")).unwrap();
        assert!(
            zero_shot
                .contains("| box5 | director | sample | 1 | 2 | 1/2 (0.50) | 700.00 (n=1) | - |"),
            "{zero_shot}"
        );
        let training = std::fs::read_to_string(first.dir.join("training.md")).unwrap();
        assert!(
            training.contains(
                "| smaze | box5 | finetune | director | ant_smaze | wm+manager | -10000 | 1/1 | 15000 |"
            ),
            "{training}"
        );

        // The rerun: DreamerV3 now trains; only its train and evaluations are submitted.
        fail_dreamer.store(false, Ordering::SeqCst);
        let second = run(&mut client, &experiment, &options).await.unwrap();
        assert_eq!((second.succeeded, second.planned), (8, 8));
        let launched = service.launcher.launched.lock().unwrap().clone();
        assert_eq!(kinds(&launched[6..]), ["train", "evaluate", "evaluate"]);
        let JobPlan::Train(retrained) = &launched[6].1 else {
            panic!("a train job")
        };
        assert_eq!(retrained.agent, hrl_agent::AgentKind::Dreamerv3);
        let state = State::load(&second.dir.join("state.json"), "good", "smoke").unwrap();
        assert_eq!(state.jobs.len(), 8);
        assert_eq!(state.jobs["train/box5/dreamerv3/seed0"], "job-7");
        assert_eq!(state.jobs["train/box5/director/seed0"], "job-1", "reused");

        // A third run has nothing to submit.
        let third = run(&mut client, &experiment, &options).await.unwrap();
        assert_eq!(third.succeeded, 8);
        assert_eq!(service.launcher.launched.lock().unwrap().len(), 9);
    }

    #[tokio::test]
    async fn every_evaluation_runs_with_the_policy_its_file_names() {
        let tmp = tempfile::tempdir().unwrap();
        let service = InProcessService::start_in(TOKEN, tmp.path().join("jobs")).await;
        let mut client = connect(&service.address.to_string(), Some(TOKEN))
            .await
            .unwrap();
        let text = GOOD.replace(
            r#"policy = "sample""#,
            r#"policy = "sampled_goal_greedy_action""#,
        );
        let experiment = parse(Path::new("experiments/good.toml"), &text).unwrap();
        let options = RunOptions {
            scale: Scale::Smoke,
            results: tmp.path().join("results"),
            max_running: 2,
            terminal: false,
            reuse_from: Vec::new(),
        };
        play_jobs(&service, Arc::new(AtomicBool::new(false)));
        run(&mut client, &experiment, &options).await.unwrap();
        let launched = service.launcher.launched.lock().unwrap().clone();
        let policies: Vec<&str> = launched
            .iter()
            .filter_map(|(_, plan)| match plan {
                JobPlan::Evaluate(e) => Some(e.policy),
                _ => None,
            })
            .collect();
        assert!(!policies.is_empty());
        assert!(
            policies.iter().all(|p| *p == "sampled_goal_greedy_action"),
            "{policies:?}"
        );
    }

    /// `--reuse-from`: a second experiment that plans the same jobs as a finished one (but
    /// for one fine-tuning mask) submits only that fine-tuning; the rest are the first run's
    /// jobs, recorded in its own state file. A directory with no run is refused up front.
    #[tokio::test]
    async fn a_run_reuses_another_runs_jobs_that_have_the_very_same_request() {
        let tmp = tempfile::tempdir().unwrap();
        let service = InProcessService::start_in(TOKEN, tmp.path().join("jobs")).await;
        play_jobs(&service, Arc::new(AtomicBool::new(false)));
        let mut client = connect(&service.address.to_string(), Some(TOKEN))
            .await
            .unwrap();
        let first = parse(Path::new("experiments/good.toml"), GOOD).unwrap();
        let mut options = RunOptions {
            scale: Scale::Smoke,
            results: tmp.path().join("results"),
            max_running: 2,
            terminal: false,
            reuse_from: Vec::new(),
        };
        let done = run(&mut client, &first, &options).await.unwrap();
        assert_eq!((done.succeeded, done.planned), (8, 8));
        assert_eq!(service.launcher.launched.lock().unwrap().len(), 8);

        let text = GOOD.replace(
            r#"freeze = ["wm+manager", "none"]"#,
            r#"freeze = ["wm+manager", "wm"]"#,
        );
        let second = parse(Path::new("experiments/other.toml"), &text).unwrap();
        options.reuse_from = vec![tmp.path().join("results/nothing-here")];
        let e = run(&mut client, &second, &options).await.unwrap_err();
        assert!(e.to_string().contains("does not exist"), "{e}");
        assert_eq!(service.launcher.launched.lock().unwrap().len(), 8);

        options.reuse_from = vec![done.dir.clone()];
        let other = run(&mut client, &second, &options).await.unwrap();
        assert_eq!((other.succeeded, other.planned), (8, 8));
        let launched = service.launcher.launched.lock().unwrap().clone();
        assert_eq!(
            kinds(&launched[8..]),
            ["finetune"],
            "only the new mask runs"
        );
        let JobPlan::Train(tuned) = &launched[8].1 else {
            panic!("a fine-tuning job")
        };
        assert_eq!(tuned.freeze, ["wm"]);
        let mine = State::load(&other.dir.join("state.json"), "other", "smoke").unwrap();
        let theirs = State::load(&done.dir.join("state.json"), "good", "smoke").unwrap();
        assert_eq!(mine.jobs.len(), 8);
        let shared = mine
            .jobs
            .iter()
            .filter(|(key, id)| theirs.jobs.get(*key) == Some(*id))
            .count();
        assert_eq!(shared, 7, "{mine:?} / {theirs:?}");
    }
}
