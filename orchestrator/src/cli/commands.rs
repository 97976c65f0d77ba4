//! One function per `hrl` subcommand. Each returns the process exit code (0, or 1 when a
//! followed job did not succeed) or an error, which [`run`] prints as `hrl: <error>` with
//! exit code 2.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use hrl_proto::v1 as pb;
use pb::job_spec::Kind;

use super::args::{
    Cli, Command, EvalArgs, ExperimentCommand, FinetuneArgs, ResultsFormat, TrainArgs,
};
use super::client::{connect, CliError, Jobs};
use super::experiment::{self, Scale};
use super::metrics;
use super::plot::{self, Series};
use super::progress::{follow, is_final, spec_kind, state_name};
use super::table::{self, JobResults, TrainingResults};

/// Runs `cli` to completion on a single-threaded runtime.
pub fn run(cli: Cli) -> ExitCode {
    let runtime = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(runtime) => runtime,
        Err(e) => {
            eprintln!("hrl: cannot start the runtime: {e}");
            return ExitCode::from(2);
        }
    };
    match runtime.block_on(dispatch(&cli)) {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            eprintln!("hrl: {e}");
            ExitCode::from(2)
        }
    }
}

/// The `export` lines of `hrl credentials` for `key`.
fn credentials_exports(key: &hrl_proto::credential::JobKey) -> String {
    use hrl_proto::credential::{Role, KEY_ENV, TOKEN_ENV};
    format!(
        "# replay and the learner (and actors with a configured actor_id, which derive their \
         own token from it):\nexport {KEY_ENV}={}\n# actors with actor_id = 0 (replay assigns \
         the id):\nexport {TOKEN_ENV}={}\n",
        key.to_hex(),
        key.token(Role::Actor)
    )
}

/// `hrl credentials --tls-dir`: writes a fresh CA and a server certificate for `names`
/// (default localhost and 127.0.0.1) into `dir`; returns the config lines that use them.
fn write_certificates(dir: &std::path::Path, names: &[String]) -> Result<String, CliError> {
    let names: Vec<String> = if names.is_empty() {
        vec!["localhost".into(), "127.0.0.1".into()]
    } else {
        names.to_vec()
    };
    let certificates =
        hrl_proto::tls::JobCertificates::generate(&names).map_err(CliError::Invalid)?;
    let (server, client) = certificates.write(dir).map_err(|source| CliError::Io {
        what: "cannot write the TLS certificates to",
        path: dir.to_path_buf(),
        source,
    })?;
    Ok(format!(
        "# TLS for {names}: replay's [server.tls] and the learner's [params.tls]\n\
         #   tls = {{ cert = \"{cert}\", key = \"{key}\" }}\n\
         # the clients' [replay.tls] (learner, actors) and the actors' [params.tls]\n\
         #   tls = {{ ca = \"{ca}\" }}\n",
        names = names.join(", "),
        cert = server.cert.display(),
        key = server.key.display(),
        ca = client.ca.display(),
    ))
}

async fn dispatch(cli: &Cli) -> Result<u8, CliError> {
    if let Command::Up(args) = &cli.command {
        return super::up::up(args, cli.resolved_token()).await;
    }
    if let Command::Experiment {
        command: ExperimentCommand::Plan { file, scale },
    } = &cli.command
    {
        print!("{}", experiment_plan(file, *scale)?);
        return Ok(0);
    }
    if let Command::Credentials(args) = &cli.command {
        print!(
            "{}",
            credentials_exports(&hrl_proto::credential::JobKey::generate())
        );
        if let Some(dir) = &args.tls_dir {
            print!("{}", write_certificates(dir, &args.tls_names)?);
        }
        return Ok(0);
    }
    let mut client = connect(&cli.resolved_address(), cli.resolved_token().as_deref()).await?;
    let terminal = std::io::stderr().is_terminal();
    match &cli.command {
        Command::Up(_)
        | Command::Credentials(_)
        | Command::Experiment {
            command: ExperimentCommand::Plan { .. },
        } => unreachable!("handled above"),
        Command::Experiment {
            command:
                ExperimentCommand::Run {
                    file,
                    scale,
                    results,
                    max_running,
                    reuse_from,
                },
        } => {
            let options = experiment::run::RunOptions {
                scale: *scale,
                results: results.clone(),
                max_running: *max_running,
                terminal,
                reuse_from: reuse_from.clone(),
            };
            experiment_run(&mut client, file, &options).await
        }
        Command::Train(args) => {
            submit(&mut client, train_spec(args), args.wait.wait, terminal).await
        }
        Command::Eval(args) => submit(&mut client, eval_spec(args), args.wait.wait, terminal).await,
        Command::Finetune(args) => {
            submit(&mut client, finetune_spec(args), args.wait.wait, terminal).await
        }
        Command::Status { job: None } => {
            let jobs = list_jobs(&mut client).await?;
            print!("{}", table::jobs_table(&jobs, crate::store::now_ms()));
            Ok(0)
        }
        Command::Status { job: Some(job) } => {
            let job = follow(&mut client, job, terminal).await?;
            Ok(exit_code(&job))
        }
        Command::Results {
            jobs,
            format,
            window,
        } => {
            print!("{}", results(&mut client, jobs, *format, *window).await?);
            Ok(0)
        }
        Command::Plot { jobs, out, metric } => {
            let report = plot(&mut client, jobs, out, metric.as_deref()).await?;
            for note in &report.notes {
                eprintln!("hrl plot: note: {note}");
            }
            for path in &report.written {
                println!("{}", path.display());
            }
            Ok(0)
        }
        Command::Cancel { job } => {
            let job = client
                .cancel_job(pb::CancelJobRequest {
                    job_id: job.clone(),
                })
                .await?
                .into_inner();
            println!("{} {}", job.id, state_name(job.state));
            Ok(0)
        }
        Command::Scale { job, actors } => {
            let job = client
                .scale_job(pb::ScaleJobRequest {
                    job_id: job.clone(),
                    actors: *actors,
                })
                .await?
                .into_inner();
            eprintln!(
                "{}: scaling to {actors} actors ({} running now)",
                job.id,
                running_actors(&job)
            );
            Ok(0)
        }
    }
}

/// `hrl experiment plan`: the jobs of `file` at `scale` as a table under the file's title,
/// with a summary line (and a note when `run` would refuse the file).
pub fn experiment_plan(file: &Path, scale: Scale) -> Result<String, CliError> {
    let experiment = experiment::open(file).map_err(|e| CliError::Invalid(e.to_string()))?;
    let jobs = experiment::plan::plan(&experiment, scale);
    let mut out = format!(
        "{}\n{}; scale {}\n",
        experiment.title,
        experiment.paper,
        scale.name()
    );
    out.push_str(&experiment::plan::plan_table(&jobs));
    out.push_str(&experiment::plan::plan_summary(&jobs));
    out.push('\n');
    Ok(out)
}

/// `hrl experiment run`: runs `file` to the end; exit code 0 when every job SUCCEEDED.
pub async fn experiment_run(
    client: &mut Jobs,
    file: &Path,
    options: &experiment::run::RunOptions,
) -> Result<u8, CliError> {
    let experiment = experiment::open(file).map_err(|e| CliError::Invalid(e.to_string()))?;
    let report = experiment::run::run(client, &experiment, options).await?;
    for note in &report.notes {
        eprintln!("hrl experiment: note: {note}");
    }
    for path in &report.written {
        println!("{}", path.display());
    }
    eprintln!(
        "{}: {} of {} jobs succeeded; report in {}",
        experiment.name,
        report.succeeded,
        report.planned,
        report.dir.display()
    );
    Ok(u8::from(report.succeeded != report.planned))
}

/// 0 if `job` SUCCEEDED, 1 otherwise.
pub fn exit_code(job: &pb::Job) -> u8 {
    u8::from(job.state != pb::JobState::Succeeded as i32)
}

fn running_actors(job: &pb::Job) -> usize {
    job.processes
        .iter()
        .filter(|p| p.running && p.name.starts_with("actor-"))
        .count()
}

pub fn train_spec(args: &TrainArgs) -> pb::JobSpec {
    pb::JobSpec {
        kind: Some(Kind::Train(pb::TrainJob {
            agent: args.agent.clone(),
            task: args.task.clone(),
            preset: args.preset.clone(),
            overrides: args.overrides.clone(),
            steps: args.steps,
            actors: args.actors,
            seed: args.seed,
            layout: args.layout.clone(),
        })),
    }
}

pub fn eval_spec(args: &EvalArgs) -> pb::JobSpec {
    pb::JobSpec {
        kind: Some(Kind::Evaluate(pb::EvaluateJob {
            checkpoint: args.checkpoint.clone(),
            suite: args.suite.clone(),
            episodes: args.episodes,
            seed: args.seed,
            policy: args.policy.clone(),
            layout: args.layout.clone(),
        })),
    }
}

pub fn finetune_spec(args: &FinetuneArgs) -> pb::JobSpec {
    pb::JobSpec {
        kind: Some(Kind::Finetune(pb::FineTuneJob {
            checkpoint: args.checkpoint.clone(),
            task: args.task.clone(),
            freeze: args.freeze.clone(),
            steps: args.steps,
            actors: args.actors,
            seed: args.seed,
            solve_return: args.solve_return,
            layout: args.layout.clone(),
            overrides: args.overrides.clone(),
        })),
    }
}

/// Submits `spec`, prints the job id alone on stdout (details on stderr) and, with `wait`,
/// follows the job.
pub async fn submit(
    client: &mut Jobs,
    spec: pb::JobSpec,
    wait: bool,
    terminal: bool,
) -> Result<u8, CliError> {
    let job = client
        .submit_job(pb::SubmitJobRequest { spec: Some(spec) })
        .await?
        .into_inner();
    println!("{}", job.id);
    eprintln!(
        "submitted {} ({}): {}; work dir {}",
        job.id,
        spec_kind(&job),
        state_name(job.state),
        job.work_dir
    );
    if is_final(job.state) {
        eprintln!("{} {}: {}", job.id, state_name(job.state), job.reason);
        return Ok(exit_code(&job));
    }
    if !wait {
        eprintln!("follow it with: hrl status {}", job.id);
        return Ok(0);
    }
    let job = follow(client, &job.id, terminal).await?;
    Ok(exit_code(&job))
}

/// Every job, page after page.
async fn list_jobs(client: &mut Jobs) -> Result<Vec<pb::Job>, CliError> {
    let mut jobs = Vec::new();
    let mut page_token = String::new();
    loop {
        let page = client
            .list_jobs(pb::ListJobsRequest {
                page_size: crate::service::MAX_PAGE_SIZE as i32,
                page_token,
                ..Default::default()
            })
            .await?
            .into_inner();
        jobs.extend(page.jobs);
        if page.next_page_token.is_empty() {
            return Ok(jobs);
        }
        page_token = page.next_page_token;
    }
}

async fn get_job(client: &mut Jobs, id: &str) -> Result<pb::Job, CliError> {
    Ok(client
        .get_job(pb::GetJobRequest {
            job_id: id.to_string(),
        })
        .await?
        .into_inner())
}

fn checkpoint_of(job: &pb::Job) -> Option<&str> {
    match job.spec.as_ref()?.kind.as_ref()? {
        Kind::Train(_) => None,
        Kind::Evaluate(e) => Some(&e.checkpoint),
        Kind::Finetune(f) => Some(&f.checkpoint),
    }
}

/// The agent a job trains or evaluates, and the env steps per agent step it acts with.
pub struct AgentOf {
    /// `dreamerv3` or `director`.
    pub name: String,
    pub action_repeat: u32,
}

/// The agent of a job: a Train job's own (its repeat from its preset and overrides); for a
/// checkpoint, that of the job whose work dir holds it (followed back to a Train job), else
/// the config stored in the checkpoint file when this machine can read it.
pub fn agent_config_of(job: &pb::Job, jobs: &[pb::Job]) -> Option<AgentOf> {
    let mut current = job;
    for _ in 0..=jobs.len() {
        if let Some(Kind::Train(train)) = current.spec.as_ref()?.kind.as_ref() {
            let kind = crate::catalog::agent_kind(&train.agent)?;
            return Some(AgentOf {
                name: train.agent.clone(),
                action_repeat: crate::catalog::action_repeat(kind, &train.preset, &train.overrides),
            });
        }
        let checkpoint = checkpoint_of(current)?;
        match jobs
            .iter()
            .find(|j| !j.work_dir.is_empty() && Path::new(checkpoint).starts_with(&j.work_dir))
        {
            Some(owner) if owner.id != current.id => current = owner,
            _ => break,
        }
    }
    let checkpoint = checkpoint_of(current)?;
    hrl_agent::read_checkpoint_config(Path::new(checkpoint))
        .ok()
        .map(|config| AgentOf {
            name: config.agent.name().to_string(),
            action_repeat: config.env_action_repeat(),
        })
}

/// The name of [`agent_config_of`].
pub fn agent_of(job: &pb::Job, jobs: &[pb::Job]) -> Option<String> {
    agent_config_of(job, jobs).map(|a| a.name)
}

/// What `hrl results` shows: the evaluation table of each Evaluate job and the training
/// summary of each Train or FineTune job, in the order asked for within each kind.
#[derive(Debug, Default)]
pub struct Results {
    pub evaluations: Vec<JobResults>,
    pub training: Vec<TrainingResults>,
}

/// The results of the jobs `ids`. A job with nothing to show is an error naming it: an
/// Evaluate job whose rows have not arrived, a training job without a finished episode.
pub async fn job_results(
    client: &mut Jobs,
    ids: &[String],
    window: usize,
) -> Result<Results, CliError> {
    let all = list_jobs(client).await?;
    let mut results = Results::default();
    for id in ids {
        let job = get_job(client, id).await?;
        if spec_kind(&job) != "evaluate" {
            let rows = metric_rows(client, &job).await?;
            results
                .training
                .push(training_results(&job, &all, &rows, window)?);
            continue;
        }
        let rows = client
            .get_evaluation(pb::GetEvaluationRequest { job_id: id.clone() })
            .await?
            .into_inner()
            .rows;
        if rows.is_empty() {
            return Err(CliError::Invalid(if is_final(job.state) {
                format!(
                    "{id} has no evaluation rows: it ended {} {}",
                    state_name(job.state),
                    job.reason
                )
            } else {
                format!(
                    "{id} is {}: its rows arrive when the whole suite has run (`hrl status {id}`)",
                    state_name(job.state)
                )
            }));
        }
        results
            .evaluations
            .push(table::summarize(id, agent_of(&job, &all), &rows));
    }
    Ok(results)
}

/// The threshold a training job's moving mean is measured against: a FineTune's own
/// `solve_return`, else its task's.
pub fn threshold_of(job: &pb::Job) -> Option<f64> {
    let task = crate::catalog::task(task_of(job));
    match job.spec.as_ref().and_then(|s| s.kind.as_ref()) {
        Some(Kind::Finetune(f)) => f.solve_return.or(task?.solve_return),
        _ => task?.solve_return,
    }
}

/// The training summary of a Train or FineTune `job` from its metric `rows`; `all` finds a
/// FineTune's agent (and with it the action repeat).
pub fn training_results(
    job: &pb::Job,
    all: &[pb::Job],
    rows: &[pb::MetricRow],
    window: usize,
) -> Result<TrainingResults, CliError> {
    let id = &job.id;
    let of = agent_config_of(job, all).ok_or_else(|| {
        CliError::Invalid(format!(
            "{id}: cannot tell its agent (nor so its action repeat): its checkpoint's owner \
             is not in the job list and the checkpoint is not readable here"
        ))
    })?;
    let agent = Some(of.name);
    let threshold = threshold_of(job);
    let summary = metrics::solve_summary(rows, of.action_repeat, window, threshold);
    if summary.episodes == 0 {
        let when = if is_final(job.state) {
            format!(
                "ended {} without a finished training episode in its metrics",
                state_name(job.state)
            )
        } else {
            format!(
                "is {} and has no finished training episode in its metrics yet",
                state_name(job.state)
            )
        };
        return Err(CliError::Invalid(format!(
            "{id} is a {} job that {when}: nothing to show (`hrl status {id}` follows it, \
             `hrl plot {id}` draws its losses)",
            spec_kind(job)
        )));
    }
    let freeze = match job.spec.as_ref().and_then(|s| s.kind.as_ref()) {
        Some(Kind::Finetune(f)) => f.freeze.clone(),
        _ => Vec::new(),
    };
    Ok(TrainingResults {
        job: id.clone(),
        agent,
        kind: spec_kind(job),
        task: task_of(job).to_string(),
        freeze,
        threshold,
        window,
        summary,
    })
}

/// `hrl results`: the Evaluate jobs' tables side by side, then the training jobs' table;
/// as text, CSV (the two as blocks separated by a blank line) or JSON (one array of job
/// objects).
pub async fn results(
    client: &mut Jobs,
    ids: &[String],
    format: ResultsFormat,
    window: usize,
) -> Result<String, CliError> {
    let results = job_results(client, ids, window).await?;
    let (evaluations, training) = (&results.evaluations, &results.training);
    let blocks: Vec<String> = match format {
        ResultsFormat::Json => {
            let mut objects = table::results_json(evaluations);
            objects.extend(table::training_json(training));
            return Ok(table::json_text(objects));
        }
        ResultsFormat::Table => [
            (!evaluations.is_empty()).then(|| table::results_table(evaluations)),
            (!training.is_empty()).then(|| table::training_table(training)),
        ]
        .into_iter()
        .flatten()
        .collect(),
        ResultsFormat::Csv => [
            (!evaluations.is_empty()).then(|| table::results_csv(evaluations)),
            (!training.is_empty()).then(|| table::training_csv(training)),
        ]
        .into_iter()
        .flatten()
        .collect(),
    };
    Ok(blocks.join("\n"))
}

/// The metric rows a job has recorded so far: WatchJob's rows up to the job's count (a
/// running job's stream goes on; it is dropped once the snapshot is complete).
pub async fn metric_rows(client: &mut Jobs, job: &pb::Job) -> Result<Vec<pb::MetricRow>, CliError> {
    let mut stream = client
        .watch_job(pb::WatchJobRequest {
            job_id: job.id.clone(),
        })
        .await?
        .into_inner();
    let mut rows = Vec::new();
    while (rows.len() as i64) < job.metric_rows {
        match stream.message().await? {
            Some(pb::JobUpdate {
                update: Some(pb::job_update::Update::Metric(row)),
            }) => rows.push(row),
            Some(_) => {}
            None => break,
        }
    }
    Ok(rows)
}

/// What `hrl plot` wrote, and what it could not draw.
#[derive(Debug, Default)]
pub struct PlotReport {
    pub written: Vec<PathBuf>,
    pub notes: Vec<String>,
}

/// The note `hrl plot` prints for a navigation evaluation without top-down views.
pub const NO_TRAJECTORIES: &str = "no top-down views recorded (the evaluation ran before \
    hrl-eval recorded paths); trajectories.png left out";

/// The task a job trains on (Train, FineTune) or the suite it evaluates (Evaluate).
pub fn task_of(job: &pb::Job) -> &str {
    match job.spec.as_ref().and_then(|s| s.kind.as_ref()) {
        Some(Kind::Train(t)) => &t.task,
        Some(Kind::Finetune(f)) => &f.task,
        Some(Kind::Evaluate(e)) => &e.suite,
        None => "",
    }
}

/// Refuses to draw jobs of different tasks on one axis: `jobs` are `(id, task)` of one chart.
fn one_task(chart: &str, jobs: &[(String, String)]) -> Result<(), CliError> {
    let mut tasks: Vec<&str> = jobs.iter().map(|(_, t)| t.as_str()).collect();
    tasks.sort();
    tasks.dedup();
    if tasks.len() <= 1 {
        return Ok(());
    }
    let listed: Vec<String> = jobs.iter().map(|(id, t)| format!("{id} ({t})")).collect();
    Err(CliError::Invalid(format!(
        "{chart} would put jobs of different tasks on one axis: {}; plot each task's jobs \
         in their own `hrl plot`",
        listed.join(", ")
    )))
}

/// `hrl plot`: `learning-curves.png` from the Train/FineTune jobs (`metric`, default
/// [`plot::EPISODE_RETURN`], against env steps; seeds of one agent as a band),
/// `return-vs-speed.png` from the Evaluate jobs of tasks with a parameter,
/// `trajectories.png` from the Evaluate jobs of navigation tasks (one panel per job and suite
/// entry), into `out`. Jobs of different tasks in one chart, or a `metric` that no job
/// logged, are errors that name them, and nothing is written.
pub async fn plot(
    client: &mut Jobs,
    ids: &[String],
    out: &Path,
    metric: Option<&str>,
) -> Result<PlotReport, CliError> {
    let all = list_jobs(client).await?;
    let mut report = PlotReport::default();
    let mut curves: Vec<plot::CurveJob> = Vec::new();
    let (mut trained_tasks, mut evaluated_tasks) = (Vec::new(), Vec::new());
    let mut speeds: Vec<Series> = Vec::new();
    let mut x_names = std::collections::BTreeSet::new();
    let mut navigation = false;
    let mut mazes: Vec<plot::MazePanel> = Vec::new();
    for id in ids {
        let job = get_job(client, id).await?;
        let label = match agent_of(&job, &all) {
            Some(agent) => format!("{id} {agent}"),
            None => id.clone(),
        };
        if spec_kind(&job) != "evaluate" {
            let rows = metric_rows(client, &job).await?;
            if rows.is_empty() {
                report
                    .notes
                    .push(format!("{id}: no metric rows yet; left out"));
            }
            trained_tasks.push((id.clone(), task_of(&job).to_string()));
            // An agent this client cannot tell (its checkpoint's owner unknown) is drawn at
            // one env step per agent step, and said so.
            let (agent, action_repeat) = match agent_config_of(&job, &all) {
                Some(of) => (Some(of.name), of.action_repeat),
                None => {
                    report.notes.push(format!(
                        "{id}: agent unknown here; its env steps are drawn as agent steps"
                    ));
                    (None, 1)
                }
            };
            curves.push(plot::CurveJob {
                id: id.clone(),
                agent,
                action_repeat,
                rows,
            });
            continue;
        }
        evaluated_tasks.push((id.clone(), task_of(&job).to_string()));
        let table = client
            .get_evaluation(pb::GetEvaluationRequest { job_id: id.clone() })
            .await?
            .into_inner();
        let rows = table.rows;
        mazes.extend(maze_panels(id, &table.top_down));
        if rows.is_empty() {
            report.notes.push(format!(
                "{id}: no evaluation rows ({}); left out",
                state_name(job.state)
            ));
            continue;
        }
        let summary = table::summarize(id, None, &rows);
        navigation |= table.top_down.is_empty()
            && summary.entries.iter().any(|e| {
                e.means.contains_key("targets_reached") || e.means.contains_key("success")
            });
        let mut points = Vec::new();
        for entry in &summary.entries {
            let x = entry
                .entry
                .param("v_target")
                .map(|v| ("v_target", v))
                .or_else(|| entry.entry.params.first().map(|(k, v)| (k.as_str(), *v)));
            if let (Some((name, x)), Some(y)) = (x, entry.means.get("return")) {
                x_names.insert(name.to_string());
                points.push((x, *y));
            }
        }
        if points.is_empty() {
            if table.top_down.is_empty() {
                report.notes.push(format!(
                    "{id}: its suite entries have no task parameter (or no return) to plot \
                     against; left out of return-vs-speed.png (see `hrl results {id}`)"
                ));
            }
            continue;
        }
        points.sort_by(|a, b| a.0.total_cmp(&b.0));
        speeds.push(Series {
            label,
            points,
            ..Default::default()
        });
    }
    one_task("learning-curves.png", &trained_tasks)?;
    one_task("return-vs-speed.png", &evaluated_tasks)?;
    let logged = |name: &str| {
        curves
            .iter()
            .any(|c| c.rows.iter().any(|r| r.values.contains_key(name)))
    };
    let with_rows = curves.iter().any(|c| !c.rows.is_empty());
    if let Some(name) = metric {
        if with_rows && !logged(name) {
            let mut names: Vec<&String> = curves
                .iter()
                .flat_map(|c| c.rows.iter().flat_map(|r| r.values.keys()))
                .collect();
            names.sort();
            names.dedup();
            let ids: Vec<&str> = curves.iter().map(|c| c.id.as_str()).collect();
            return Err(CliError::Invalid(format!(
                "no job logged the metric '{name}' ({}); they log: {}",
                ids.join(", "),
                names
                    .iter()
                    .map(|n| n.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            )));
        }
    }
    let metric = metric.unwrap_or(plot::EPISODE_RETURN);
    if with_rows && !logged(metric) {
        report.notes.push(format!(
            "no job logged {metric} (no actor episode finished yet, or a learner older than \
             its episode metrics); learning-curves.png has the learner's panels only"
        ));
    }
    if navigation {
        report.notes.push(NO_TRAJECTORIES.into());
    }
    std::fs::create_dir_all(out).map_err(|source| CliError::Io {
        what: "creating",
        path: out.into(),
        source,
    })?;
    if with_rows {
        let path = out.join("learning-curves.png");
        plot::learning_curves(&path, &curves, metric)?;
        report.written.push(path);
    }
    if !speeds.is_empty() {
        let path = out.join("return-vs-speed.png");
        let x_label = x_names.into_iter().collect::<Vec<_>>().join(" / ");
        let shade = evaluated_tasks
            .first()
            .and_then(|(_, task)| crate::catalog::task(task)?.train_range)
            .map(|range| plot::Shade::training_range(&range));
        plot::return_vs_speed(&path, &x_label, &speeds, shade)?;
        report.written.push(path);
    }
    if !mazes.is_empty() {
        let path = out.join("trajectories.png");
        plot::trajectories(&path, "zero-shot trajectories (from above)", &mazes)?;
        report.written.push(path);
    }
    if report.written.is_empty() {
        return Err(CliError::Invalid(format!(
            "nothing to plot for {}: {}",
            ids.join(" "),
            report.notes.join("; ")
        )));
    }
    Ok(report)
}

/// One maze panel per suite entry (task and parameters) of job `id`'s top-down views, in
/// the order the entries first appear: every episode's path, the entry's targets.
pub(crate) fn maze_panels(id: &str, views: &[pb::TopDownView]) -> Vec<plot::MazePanel> {
    let mut panels: Vec<(String, plot::MazePanel)> = Vec::new();
    let pairs = |values: &[f32]| -> Vec<(f64, f64)> {
        values
            .chunks_exact(2)
            .map(|p| (f64::from(p[0]), f64::from(p[1])))
            .collect()
    };
    for view in views {
        let task = view.task.clone().unwrap_or_default();
        let mut params: Vec<(&String, &f64)> = task.params.iter().collect();
        params.sort_by(|a, b| a.0.cmp(b.0));
        let key = format!("{} {params:?}", task.name);
        let index = match panels.iter().position(|(k, _)| *k == key) {
            Some(index) => index,
            None => {
                let shown: Vec<String> = params.iter().map(|(k, v)| format!("{k}={v}")).collect();
                let title = format!("{id} {} {}", task.name, shown.join(" "));
                panels.push((
                    key,
                    plot::MazePanel {
                        title: title.trim_end().to_string(),
                        walls: view
                            .walls
                            .chunks_exact(4)
                            .map(|w| [w[0], w[1], w[2], w[3]])
                            .collect(),
                        ..Default::default()
                    },
                ));
                panels.len() - 1
            }
        };
        let panel = &mut panels[index].1;
        panel.paths.push(pairs(&view.path));
        for target in pairs(&view.targets) {
            if !panel.targets.contains(&target) {
                panel.targets.push(target);
            }
        }
    }
    panels.into_iter().map(|(_, panel)| panel).collect()
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use clap::Parser;

    use super::*;
    use crate::cli::table::tests::walker_rows;
    use crate::launcher::recording::InProcessService;
    use crate::validate::JobPlan;

    const TOKEN: &str = "cli-test-token";
    const WINDOW: usize = metrics::DEFAULT_SOLVE_WINDOW;

    #[test]
    fn hrl_credentials_prints_a_key_and_the_actor_token_that_key_verifies() {
        use hrl_proto::credential::{JobKey, Role};
        let key = JobKey::generate();
        let text = credentials_exports(&key);
        let value = |name: &str| {
            text.lines()
                .find_map(|l| l.strip_prefix(&format!("export {name}=")))
                .unwrap_or_else(|| panic!("no {name} in {text}"))
                .to_string()
        };
        let printed = JobKey::from_hex(&value("HRL_JOB_KEY")).unwrap();
        assert_eq!(printed, key);
        assert_eq!(
            printed
                .verify(&value("HRL_JOB_TOKEN"))
                .map(|i| (i.role, i.actor_id)),
            Ok((Role::Actor, None))
        );
        assert!(matches!(
            Cli::try_parse_from(["hrl", "credentials"]).unwrap().command,
            Command::Credentials(crate::cli::args::CredentialsArgs { tls_dir: None, .. })
        ));
        // --tls-name without --tls-dir writes nothing: refused.
        assert!(Cli::try_parse_from(["hrl", "credentials", "--tls-name", "replay"]).is_err());
    }

    #[test]
    fn hrl_credentials_with_a_tls_dir_writes_a_ca_and_a_server_certificate_the_configs_can_load() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let tls = dir.path().join("tls");
        let cli = Cli::try_parse_from([
            "hrl",
            "credentials",
            "--tls-dir",
            tls.to_str().unwrap(),
            "--tls-name",
            "replay.local",
            "--tls-name",
            "10.0.0.7",
        ])
        .unwrap();
        let Command::Credentials(args) = &cli.command else {
            panic!("{:?}", cli.command)
        };
        assert_eq!(args.tls_names, ["replay.local", "10.0.0.7"]);
        let text = write_certificates(args.tls_dir.as_ref().unwrap(), &args.tls_names).unwrap();
        let (cert, key, ca) = (
            tls.join("cert.pem"),
            tls.join("key.pem"),
            tls.join("ca.pem"),
        );
        for path in [&cert, &key, &ca] {
            assert!(text.contains(&path.display().to_string()), "{text}");
        }
        assert!(text.contains("replay.local, 10.0.0.7"), "{text}");
        let mode = std::fs::metadata(&key).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600);
        // The files are what the servers' and clients' TLS settings read.
        hrl_proto::tls::ServerTls { cert, key }.config().unwrap();
        hrl_proto::tls::ClientTls { ca, domain: None }
            .config("replay.local")
            .unwrap();
        // A directory that cannot be made: a clear error naming it.
        let file = dir.path().join("a-file");
        std::fs::write(&file, "x").unwrap();
        let err = write_certificates(&file.join("tls"), &[]).unwrap_err();
        assert!(
            err.to_string()
                .contains("cannot write the TLS certificates to")
                && err.to_string().contains("a-file"),
            "{err}"
        );
    }

    struct Fixture {
        service: InProcessService,
        client: Jobs,
    }

    impl std::ops::Deref for Fixture {
        type Target = InProcessService;
        fn deref(&self) -> &InProcessService {
            &self.service
        }
    }

    /// A real JobService on 127.0.0.1:0, and an `hrl` client connected to it the way every
    /// command connects.
    async fn fixture() -> Fixture {
        let service = InProcessService::start(TOKEN).await;
        let client = connect(&service.address.to_string(), Some(TOKEN))
            .await
            .unwrap();
        Fixture { service, client }
    }

    fn parse(args: &[&str]) -> Command {
        Cli::try_parse_from(std::iter::once("hrl").chain(args.iter().copied()))
            .unwrap()
            .command
    }

    fn spec(kind: Kind) -> pb::JobSpec {
        pb::JobSpec { kind: Some(kind) }
    }

    #[tokio::test]
    async fn train_submits_the_train_job_the_flags_describe() {
        let mut f = fixture().await;
        let Command::Train(args) = parse(&[
            "train",
            "--agent",
            "director",
            "--task",
            "walker_speed",
            "--preset",
            "tiny",
            "--steps",
            "40",
            "--actors",
            "2",
            "--seed",
            "7",
            "--set",
            "rssm.deter=32",
        ]) else {
            panic!("not train")
        };
        let code = submit(&mut f.client, train_spec(&args), false, false)
            .await
            .unwrap();
        assert_eq!(code, 0);
        let expected = pb::TrainJob {
            agent: "director".into(),
            task: "walker_speed".into(),
            preset: "tiny".into(),
            overrides: vec!["rssm.deter=32".into()],
            steps: 40,
            actors: 2,
            seed: 7,
            ..Default::default()
        };
        let stored = f.store.get_job("job-1").unwrap().unwrap();
        assert_eq!(stored.spec, Some(spec(Kind::Train(expected))));
        let launched = f.launcher.launched.lock().unwrap().clone();
        let [(job, JobPlan::Train(plan))] = launched.as_slice() else {
            panic!("{launched:?}")
        };
        assert_eq!(job, "job-1");
        assert_eq!(
            (plan.agent, plan.task.name),
            (hrl_agent::AgentKind::Director, "walker_speed")
        );
        assert_eq!((plan.max_updates, plan.actors, plan.seed), (40, 2, 7));
        assert_eq!(
            plan.overrides.last().map(String::as_str),
            Some("rssm.deter=32")
        );

        // A refused request is the server's status, unchanged.
        let Command::Train(bad) = parse(&[
            "train",
            "--agent",
            "director",
            "--task",
            "walker_sped",
            "--steps",
            "1",
        ]) else {
            panic!("not train")
        };
        let e = submit(&mut f.client, train_spec(&bad), false, false)
            .await
            .unwrap_err();
        assert!(
            e.to_string()
                .starts_with("INVALID_ARGUMENT: train.task: unknown task 'walker_sped'"),
            "{e}"
        );
        assert_eq!(f.store.count("jobs").unwrap(), 1);
    }

    #[tokio::test]
    async fn results_render_the_stores_rows_labelled_by_job_and_agent() {
        let mut f = fixture().await;
        // job-1 trains; job-2 evaluates a checkpoint in job-1's work dir (agent: director).
        let train = spec(Kind::Train(pb::TrainJob {
            agent: "director".into(),
            ..Default::default()
        }));
        f.store
            .insert_job(&train, |id| format!("/data/jobs/{id}"))
            .unwrap();
        let evaluate = spec(Kind::Evaluate(pb::EvaluateJob {
            checkpoint: "/data/jobs/job-1/learner/checkpoints/step-200.ckpt".into(),
            suite: "walker_speed".into(),
            episodes: 2,
            seed: 0,
            ..Default::default()
        }));
        let id = f
            .store
            .insert_job(&evaluate, |id| format!("/data/jobs/{id}"))
            .unwrap();
        let rows = walker_rows(&id, &[&[300.0, 100.0], &[50.0, 70.0]]);
        f.store.add_evaluations(&id, &rows, &[]).unwrap();

        let ids = vec![id.clone()];
        let text = results(&mut f.client, &ids, ResultsFormat::Table, WINDOW)
            .await
            .unwrap();
        let lines: Vec<Vec<&str>> = text
            .lines()
            .map(|l| l.split_whitespace().collect())
            .collect();
        assert_eq!(lines[0], ["job-2", "director"], "{text}");
        assert_eq!(
            lines[1],
            ["task", "v_target", "episodes", "return", "length"]
        );
        assert_eq!(lines[2], ["walker_speed", "0", "2", "200.00", "500.00"]);
        assert_eq!(lines[3], ["walker_speed", "1", "2", "60.00", "500.00"]);
        let csv = results(&mut f.client, &ids, ResultsFormat::Csv, WINDOW)
            .await
            .unwrap();
        assert_eq!(
            csv.lines().nth(1),
            Some("job-2,director,walker_speed,0,2,200,500")
        );

        let e = results(
            &mut f.client,
            &["job-1".to_string()],
            ResultsFormat::Table,
            WINDOW,
        )
        .await
        .unwrap_err();
        assert!(e.to_string().contains("job-1 is a train job"), "{e}");
        let e = results(
            &mut f.client,
            &["job-9".to_string()],
            ResultsFormat::Table,
            WINDOW,
        )
        .await
        .unwrap_err();
        assert_eq!(e.to_string(), "NOT_FOUND: job_id: no job 'job-9'");
    }

    /// A Train job and a FineTune of its step-100 checkpoint in `f`'s store: their ids.
    fn insert_train_and_finetune(
        f: &Fixture,
        train: pb::TrainJob,
        mut finetune: pb::FineTuneJob,
    ) -> (String, String) {
        let work_dir = |id: &str| format!("/data/jobs/{id}");
        let trained = f
            .store
            .insert_job(&spec(Kind::Train(train)), work_dir)
            .unwrap();
        finetune.checkpoint = format!("/data/jobs/{trained}/learner/checkpoints/step-100.ckpt");
        let tuned = f
            .store
            .insert_job(&spec(Kind::Finetune(finetune)), work_dir)
            .unwrap();
        (trained, tuned)
    }

    /// One episode per record, returns -20000 + 1200 k at 100 k agent steps (k = 1..=16):
    /// the mean of the last 10 is -20000 + 1200 (k - 4.5), -11000 at k = 12 and -9800 at
    /// k = 13, so -10000 is crossed at 1300 agent steps.
    fn put_rising_returns(f: &Fixture, id: &str) {
        for k in 1..=16 {
            let row = metrics::tests::record(k, 100.0 * k as f64, 1, -20000.0 + 1200.0 * k as f64);
            let values: std::collections::BTreeMap<String, f64> = row.values.into_iter().collect();
            f.store.put_metric(id, "learner", k, k, &values).unwrap();
        }
    }

    #[tokio::test]
    async fn env_steps_count_the_action_repeat_a_job_overrides() {
        let mut f = fixture().await;
        // A Director Train job at action repeat 2, and a FineTune of its checkpoint.
        let (trained, tuned) = insert_train_and_finetune(
            &f,
            pb::TrainJob {
                agent: "director".into(),
                task: "point_box5".into(),
                preset: "tiny".into(),
                overrides: vec!["action_repeat=2".into()],
                steps: 100,
                ..Default::default()
            },
            pb::FineTuneJob {
                task: "point_box5".into(),
                steps: 50,
                solve_return: Some(-10000.0),
                ..Default::default()
            },
        );
        put_rising_returns(&f, &trained);
        put_rising_returns(&f, &tuned);
        let all = list_jobs(&mut f.client).await.unwrap();
        let job = |id: &str| all.iter().find(|j| j.id == id).unwrap().clone();
        for id in [&trained, &tuned] {
            let of = agent_config_of(&job(id), &all).unwrap();
            assert_eq!(
                (of.name.as_str(), of.action_repeat),
                ("director", 2),
                "{id}"
            );
        }
        let json = results(&mut f.client, &[tuned], ResultsFormat::Json, WINDOW)
            .await
            .unwrap();
        let value: serde_json::Value = serde_json::from_str(&json).unwrap();
        assert_eq!(value[0]["env_steps_to_threshold"], 2600.0);
        // Without the override, Director's default: one env step per agent step.
        let mut plain = job(&trained);
        if let Some(Kind::Train(t)) = plain.spec.as_mut().and_then(|s| s.kind.as_mut()) {
            t.overrides.clear();
        }
        assert_eq!(agent_config_of(&plain, &all).unwrap().action_repeat, 1);
    }

    #[tokio::test]
    async fn results_of_a_finetune_job_give_env_steps_to_the_threshold_and_a_bare_train_job_is_refused(
    ) {
        let mut f = fixture().await;
        let (trained, tuned) = insert_train_and_finetune(
            &f,
            pb::TrainJob {
                agent: "director".into(),
                task: "ant_box5".into(),
                steps: 100,
                ..Default::default()
            },
            pb::FineTuneJob {
                task: "ant_smaze".into(),
                freeze: vec!["wm".into()],
                steps: 50,
                ..Default::default()
            },
        );
        // The threshold falls at 1300 env steps (Director's action repeat is 1).
        put_rising_returns(&f, &tuned);
        let text = results(
            &mut f.client,
            std::slice::from_ref(&tuned),
            ResultsFormat::Table,
            WINDOW,
        )
        .await
        .unwrap();
        let words: Vec<&str> = text.lines().nth(1).unwrap().split_whitespace().collect();
        assert_eq!(
            words,
            [
                "job-2",
                "director",
                "finetune",
                "ant_smaze",
                "wm",
                "16",
                "1600",
                "-6200.00",
                "-10000.00",
                "1300"
            ]
        );
        let json = results(&mut f.client, &[tuned], ResultsFormat::Json, WINDOW)
            .await
            .unwrap();
        let value: serde_json::Value = serde_json::from_str(&json).unwrap();
        assert_eq!(value[0]["env_steps_to_threshold"], 1300.0);
        let e = results(&mut f.client, &[trained], ResultsFormat::Table, WINDOW)
            .await
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with(
                "job-1 is a train job that is PENDING and has no finished training episode"
            ),
            "{e}"
        );
    }

    #[tokio::test]
    async fn plot_writes_both_charts_from_a_running_train_job_and_an_evaluation() {
        let mut f = fixture().await;
        let train = spec(Kind::Train(pb::TrainJob {
            agent: "dreamerv3".into(),
            steps: 100,
            ..Default::default()
        }));
        let trained = f
            .store
            .insert_job(&train, |id| format!("/data/jobs/{id}"))
            .unwrap();
        for step in 1..=5 {
            let values = [
                ("model_loss".to_string(), 10.0 / step as f64),
                ("imag_return".to_string(), step as f64),
            ]
            .into();
            f.store
                .put_metric(&trained, "learner", step * 10, step * 1000, &values)
                .unwrap();
        }
        let evaluate = spec(Kind::Evaluate(pb::EvaluateJob {
            checkpoint: "/data/jobs/job-1/learner/checkpoints/step-100.ckpt".into(),
            suite: "walker_speed".into(),
            episodes: 1,
            seed: 0,
            ..Default::default()
        }));
        let evaluated = f
            .store
            .insert_job(&evaluate, |id| format!("/data/jobs/{id}"))
            .unwrap();
        f.store
            .add_evaluations(
                &evaluated,
                &walker_rows(&evaluated, &[&[9.0], &[5.0], &[1.0]]),
                &[],
            )
            .unwrap();

        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("plots");
        // job-1 is still PENDING: its stream never ends, the snapshot must stop by itself.
        let report = tokio::time::timeout(
            Duration::from_secs(30),
            plot(&mut f.client, &[trained, evaluated], &out, None),
        )
        .await
        .expect("plot of a running job returned")
        .unwrap();
        assert_eq!(
            report.written,
            [
                out.join("learning-curves.png"),
                out.join("return-vs-speed.png")
            ]
        );
        for path in &report.written {
            let bytes = std::fs::read(path).unwrap();
            assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{}", path.display());
        }
        // Its learner logged no real episodes: the chart has the learner's panels, and says so.
        assert_eq!(report.notes.len(), 1, "{:?}", report.notes);
        assert!(
            report.notes[0].starts_with("no job logged episode_return"),
            "{:?}",
            report.notes
        );
    }

    /// A Train job of `agent` on `task` whose learner logged `records` rows of real episode
    /// returns (rising with `slope` per 1000 env steps) and model losses.
    fn train_job_with_episodes(
        f: &Fixture,
        agent: &str,
        task: &str,
        slope: f64,
        records: i64,
    ) -> String {
        let train = spec(Kind::Train(pb::TrainJob {
            agent: agent.into(),
            task: task.into(),
            steps: 100,
            ..Default::default()
        }));
        let id = f
            .store
            .insert_job(&train, |id| format!("/data/jobs/{id}"))
            .unwrap();
        for step in 1..=records {
            let env_steps = 250.0 * step as f64;
            let values = [
                ("model_loss".to_string(), 10.0 / step as f64),
                ("imag_return".to_string(), step as f64),
                ("env_steps".to_string(), env_steps),
                (
                    "episode_return".to_string(),
                    -100.0 + slope * env_steps / 1000.0,
                ),
            ]
            .into();
            f.store
                .put_metric(&id, "learner", step * 10, step * 1000, &values)
                .unwrap();
        }
        id
    }

    #[tokio::test]
    async fn plot_draws_seeds_of_one_agent_as_a_band_against_env_steps() {
        let mut f = fixture().await;
        let seeds: Vec<String> = [5.0, 8.0, 11.0]
            .iter()
            .map(|slope| train_job_with_episodes(&f, "dreamerv3", "walker_speed", *slope, 6))
            .collect();
        let other = train_job_with_episodes(&f, "director", "walker_speed", 2.0, 4);
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("plots");
        let mut ids = seeds.clone();
        ids.push(other);
        let report = plot(&mut f.client, &ids, &out, None).await.unwrap();
        assert_eq!(report.written, [out.join("learning-curves.png")]);
        assert!(report.notes.is_empty(), "{:?}", report.notes);
        let png = std::fs::read(&report.written[0]).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        // Another metric the learner logged is drawn the same way.
        plot(&mut f.client, &seeds, &out, Some("imag_return"))
            .await
            .unwrap();
        assert_ne!(std::fs::read(&report.written[0]).unwrap(), png);
    }

    #[tokio::test]
    async fn plot_refuses_a_metric_no_job_logged_and_jobs_of_different_tasks() {
        let mut f = fixture().await;
        let walker = train_job_with_episodes(&f, "dreamerv3", "walker_speed", 5.0, 3);
        let ant = train_job_with_episodes(&f, "dreamerv3", "ant_box5", 5.0, 3);
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("plots");
        let e = plot(
            &mut f.client,
            std::slice::from_ref(&walker),
            &out,
            Some("episode_retrun"),
        )
        .await
        .unwrap_err();
        let text = e.to_string();
        assert!(
            text.contains("no job logged the metric 'episode_retrun'"),
            "{text}"
        );
        assert!(
            text.contains(&walker) && text.contains("episode_return"),
            "{text}"
        );
        let e = plot(&mut f.client, &[walker.clone(), ant.clone()], &out, None)
            .await
            .unwrap_err();
        let text = e.to_string();
        assert!(
            text.contains(&format!("{walker} (walker_speed)"))
                && text.contains(&format!("{ant} (ant_box5)")),
            "{text}"
        );
        assert!(!out.exists(), "a refused plot wrote {}", out.display());
    }

    #[tokio::test]
    async fn plot_draws_the_trajectories_of_a_navigation_evaluation() {
        let mut f = fixture().await;
        let evaluate = spec(Kind::Evaluate(pb::EvaluateJob {
            checkpoint: "/data/jobs/job-1/learner/checkpoints/step-100.ckpt".into(),
            suite: "ant_umaze".into(),
            episodes: 2,
            seed: 0,
            ..Default::default()
        }));
        let id = f
            .store
            .insert_job(&evaluate, |id| format!("/data/jobs/{id}"))
            .unwrap();
        let task = pb::TaskSpec {
            name: "ant_umaze".into(),
            mode: "eval".into(),
            params: Default::default(),
        };
        let rows: Vec<pb::EvaluationRow> = (0..2)
            .map(|episode| pb::EvaluationRow {
                job_id: id.clone(),
                task: Some(task.clone()),
                episode,
                metric: "success".into(),
                value: f64::from(episode),
            })
            .collect();
        let views: Vec<pb::TopDownView> = (0..2)
            .map(|episode| pb::TopDownView {
                task: Some(task.clone()),
                episode,
                path: vec![0.0, 0.0, 1.0, episode as f32, 2.0, 2.0],
                targets: vec![4.0, 4.0],
                walls: vec![0.0, 5.0, 5.0, 0.25, 0.0, -5.0, 5.0, 0.25],
            })
            .collect();
        f.store.add_evaluations(&id, &rows, &views).unwrap();

        let panels = maze_panels(&id, &views);
        assert_eq!(panels.len(), 1, "one suite entry");
        assert_eq!(panels[0].paths.len(), 2, "one path per episode");
        assert_eq!(panels[0].paths[1][1], (1.0, 1.0));
        assert_eq!(panels[0].targets, [(4.0, 4.0)], "the shared target once");
        assert_eq!(panels[0].walls.len(), 2);

        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("plots");
        let report = plot(&mut f.client, &[id], &out, None).await.unwrap();
        assert_eq!(report.written, [out.join("trajectories.png")]);
        assert!(report.notes.is_empty(), "{:?}", report.notes);
        let bytes = std::fs::read(&report.written[0]).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    }

    #[test]
    fn a_job_is_followed_to_success_only_when_it_succeeded() {
        let job = |state: pb::JobState| pb::Job {
            state: state as i32,
            ..Default::default()
        };
        assert_eq!(exit_code(&job(pb::JobState::Succeeded)), 0);
        assert_eq!(exit_code(&job(pb::JobState::Failed)), 1);
        assert_eq!(exit_code(&job(pb::JobState::Cancelled)), 1);
    }
}
