//! `results/<name>/`: what an experiment's jobs gave, as the study reports it.
//!
//! - `zero-shot.md`, `zero-shot.csv`: per train entry, agent, evaluation policy, suite task
//!   and suite entry: the mean over seeds of each seed's mean over its episodes, the standard
//!   deviation over seeds, and the standard deviation over all episodes of all seeds. Boxes
//!   report targets reached per episode; mazes the success count and rate and the steps to
//!   first reach over the successful episodes only; speed tasks the return and the mean
//!   absolute speed error per target speed.
//! - `training.md`, `training.csv`: per Train and FineTune entry, agent and freeze mask: the
//!   seeds whose moving mean of the training return crossed the task's threshold, the env
//!   steps until it did (mean and sd over those seeds) and the moving mean at the end.
//! - `learning-curves-train-<entry>.png`, `learning-curves-finetune-<entry>.png` (`hrl
//!   plot`'s learning curves: seeds of one agent, or one agent and mask, as a mean with a
//!   min-max band) and `zero-shot-<entry>-<suite>.png` for speed suites (return and speed
//!   error against the target speed, mean over seeds with a min-max band, the training range
//!   shaded).
//! - `jobs.csv` (key, job id, state, reason) and `README.md` (what ran, the files, the
//!   metric definitions, anything left out).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use hrl_agent::AgentKind;
use hrl_proto::v1 as pb;

use super::file::{task_label, Experiment, FreezeMask, Policy};
use super::plan::{JobKind, PlannedJob, Scale};
use crate::catalog::{TaskInfo, TaskKind};
use crate::cli::client::CliError;
use crate::cli::metrics::{self, Spread};
use crate::cli::plot;
use crate::cli::progress::state_name;

/// What became of one planned job.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Outcome {
    /// The job as the orchestrator last reported it; `None` if it was never submitted.
    pub job: Option<pb::Job>,
    /// Why it did not run, when it did not (a refused request, a failed dependency).
    pub note: Option<String>,
    pub evaluation: Vec<pb::EvaluationRow>,
    /// A navigation evaluation's episodes seen from above.
    pub top_down: Vec<pb::TopDownView>,
    pub metrics: Vec<pb::MetricRow>,
    /// Not finished yet (running, or waiting to be submitted): a report written part way.
    pub pending: bool,
}

/// How many of `outcomes` ended SUCCEEDED.
pub fn succeeded(outcomes: &[Outcome]) -> usize {
    outcomes
        .iter()
        .filter(|o| {
            o.job
                .as_ref()
                .is_some_and(|j| j.state == pb::JobState::Succeeded as i32)
        })
        .count()
}

/// A suite entry's parameters, sorted by name.
type Params = Vec<(String, f64)>;

fn params_of(task: Option<&pb::TaskSpec>) -> Params {
    let mut params: Params = task
        .map(|t| t.params.iter().map(|(k, v)| (k.clone(), *v)).collect())
        .unwrap_or_default();
    params.sort_by(|a, b| a.0.cmp(&b.0));
    params
}

/// One metric of one zero-shot row.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MetricSpread {
    /// Over the seeds' own means (seeds with at least one counted episode).
    pub over_seeds: Spread,
    /// Over every counted episode of every seed.
    pub over_episodes: Spread,
}

/// One line of the zero-shot table.
#[derive(Clone, Debug, PartialEq)]
pub struct ZeroShotRow {
    pub train: String,
    pub agent: AgentKind,
    pub policy: Policy,
    pub suite: &'static TaskInfo,
    /// The suite as tables show it: `point_smaze@corridor` with a custom layout.
    pub suite_label: String,
    pub params: Params,
    /// Evaluate jobs (seeds) with rows for this entry, and their episodes in all.
    pub seeds: usize,
    pub episodes: usize,
    pub metrics: BTreeMap<String, MetricSpread>,
}

impl ZeroShotRow {
    pub fn metric(&self, name: &str) -> Option<&MetricSpread> {
        self.metrics.get(name)
    }

    /// Successful episodes of all seeds, of how many (`success` is 0 or 1 per episode).
    pub fn successes(&self) -> Option<(usize, usize)> {
        let s = self.metric(metrics::SUCCESS)?.over_episodes;
        Some(((s.mean * s.n as f64).round() as usize, s.n))
    }
}

/// The zero-shot rows of `plan`'s Evaluate jobs (in plan order of train entry, agent,
/// policy and suite, then by parameter values).
pub fn zero_shot(plan: &[PlannedJob], outcomes: &[Outcome]) -> Vec<ZeroShotRow> {
    type Group = (String, AgentKind, Policy, &'static TaskInfo, String, Params);
    /// Per metric, the counted values of one job's episodes of one entry.
    type Values = BTreeMap<String, Vec<f64>>;
    // Per group: per seed job its values, and the episodes of all of them.
    let mut groups: Vec<(Group, Vec<Values>, usize)> = Vec::new();
    for (job, outcome) in plan.iter().zip(outcomes) {
        let (JobKind::Evaluate, Some(suite), Some(policy)) = (job.kind, job.suite, job.policy)
        else {
            continue;
        };
        // Per suite entry of this job: its values and its episodes.
        let mut by_entry: Vec<(Params, Values, std::collections::BTreeSet<i32>)> = Vec::new();
        for row in &outcome.evaluation {
            let params = params_of(row.task.as_ref());
            let index = match by_entry.iter().position(|(p, _, _)| *p == params) {
                Some(i) => i,
                None => {
                    by_entry.push((params, BTreeMap::new(), Default::default()));
                    by_entry.len() - 1
                }
            };
            let (_, values, episodes) = &mut by_entry[index];
            episodes.insert(row.episode);
            let list = values.entry(row.metric.clone()).or_default();
            if metrics::counts(&row.metric, row.value) {
                list.push(row.value);
            }
        }
        for (params, values, episodes) in by_entry {
            let label = job.suite_label().unwrap_or_default();
            let key: Group = (job.entry.clone(), job.agent, policy, suite, label, params);
            match groups.iter_mut().find(|(g, _, _)| *g == key) {
                Some((_, seeds, count)) => {
                    seeds.push(values);
                    *count += episodes.len();
                }
                None => groups.push((key, vec![values], episodes.len())),
            }
        }
    }
    let mut rows: Vec<ZeroShotRow> = groups
        .into_iter()
        .map(
            |((train, agent, policy, suite, suite_label, params), seeds, episodes)| {
                let names: std::collections::BTreeSet<&String> =
                    seeds.iter().flat_map(|s| s.keys()).collect();
                let metrics = names
                    .into_iter()
                    .filter_map(|name| {
                        let per_seed = seeds
                            .iter()
                            .filter_map(|s| metrics::spread(s.get(name)?.iter().copied()))
                            .map(|s| s.mean);
                        let pooled = seeds.iter().flat_map(|s| s.get(name).into_iter().flatten());
                        Some((
                            name.clone(),
                            MetricSpread {
                                over_seeds: metrics::spread(per_seed)?,
                                over_episodes: metrics::spread(pooled.copied())?,
                            },
                        ))
                    })
                    .collect();
                ZeroShotRow {
                    train,
                    agent,
                    policy,
                    suite,
                    suite_label,
                    params,
                    seeds: seeds.len(),
                    episodes,
                    metrics,
                }
            },
        )
        .collect();
    // Plan order of (train, agent, policy, suite), then parameter values within one.
    let mut order: Vec<(String, &str, Policy, String)> = Vec::new();
    for r in &rows {
        let key = (
            r.train.clone(),
            r.agent.name(),
            r.policy,
            r.suite_label.clone(),
        );
        if !order.contains(&key) {
            order.push(key);
        }
    }
    let rank = |r: &ZeroShotRow| {
        let key = (
            r.train.clone(),
            r.agent.name(),
            r.policy,
            r.suite_label.clone(),
        );
        order.iter().position(|k| *k == key).unwrap_or(0)
    };
    rows.sort_by(|a, b| {
        rank(a).cmp(&rank(b)).then_with(|| {
            let values = |r: &ZeroShotRow| r.params.iter().map(|(_, v)| *v).collect::<Vec<_>>();
            values(a)
                .iter()
                .zip(values(b).iter())
                .map(|(x, y)| x.total_cmp(y))
                .find(|o| o.is_ne())
                .unwrap_or(std::cmp::Ordering::Equal)
        })
    });
    rows
}

fn number(value: f64) -> String {
    if value.abs() >= 10000.0 {
        format!("{value:.0}")
    } else {
        format!("{value:.2}")
    }
}

/// `mean ± sd over seeds (ep ± sd over episodes)`, parts left out where undefined.
fn spread_cell(m: &MetricSpread) -> String {
    let mut text = number(m.over_seeds.mean);
    if let Some(sd) = m.over_seeds.sd {
        text.push_str(&format!(" ± {}", number(sd)));
    }
    if let Some(sd) = m.over_episodes.sd {
        text.push_str(&format!(" (ep ± {})", number(sd)));
    }
    text
}

fn cell(row: &ZeroShotRow, metric: &str) -> String {
    let Some(m) = row.metric(metric) else {
        return "-".into();
    };
    match metric {
        metrics::SUCCESS => {
            let (k, n) = row.successes().unwrap_or((0, 0));
            let mut text = format!("{k}/{n} ({}", number(m.over_seeds.mean));
            if let Some(sd) = m.over_seeds.sd {
                text.push_str(&format!(" ± {}", number(sd)));
            }
            text + ")"
        }
        metrics::STEPS_TO_FIRST_REACH => {
            let e = m.over_episodes;
            let mut text = number(e.mean);
            if let Some(sd) = e.sd {
                text.push_str(&format!(" ± {}", number(sd)));
            }
            format!("{text} (n={})", e.n)
        }
        _ => spread_cell(m),
    }
}

/// The columns of a suite's table after train, agent, policy and seeds.
fn columns(kind: TaskKind) -> &'static [(&'static str, &'static str)] {
    match kind {
        TaskKind::Speed => &[
            ("return", metrics::RETURN),
            ("abs speed error", metrics::MEAN_ABS_SPEED_ERROR),
        ],
        TaskKind::Box => &[
            ("targets reached", metrics::TARGETS_REACHED),
            ("return", metrics::RETURN),
        ],
        TaskKind::Maze => &[
            ("success", metrics::SUCCESS),
            ("steps to first reach", metrics::STEPS_TO_FIRST_REACH),
            ("return", metrics::RETURN),
        ],
    }
}

fn note(kind: TaskKind) -> &'static str {
    match kind {
        TaskKind::Speed => "Return and mean absolute speed error per target speed.",
        TaskKind::Box => "Targets reached per episode (the target re-spawns when touched).",
        TaskKind::Maze => {
            "Success: successful episodes of all seeds / all episodes (the rate's mean ± sd \
             over seeds). Steps to first reach (env steps): mean ± sd over the successful \
             episodes only, n of them; `-` where none succeeded."
        }
    }
}

const SPREAD_NOTE: &str = "Cells: mean over seeds of each seed's mean over its episodes \
    ± standard deviation over seeds; (ep ± sd) is the standard deviation over all episodes \
    of all seeds. A part is left out where it is undefined (one seed, one episode).";

/// `zero-shot.md`: one table per suite task, in the order they appear.
pub fn zero_shot_markdown(rows: &[ZeroShotRow]) -> String {
    let mut out = format!("# Zero-shot evaluation\n\n{SPREAD_NOTE}\n");
    let mut suites: Vec<(&'static TaskInfo, &str)> = Vec::new();
    for row in rows {
        if !suites.iter().any(|(_, label)| *label == row.suite_label) {
            suites.push((row.suite, &row.suite_label));
        }
    }
    for (suite, label) in suites {
        let columns = columns(suite.kind);
        let params: Vec<String> = rows
            .iter()
            .filter(|r| r.suite_label == label)
            .flat_map(|r| r.params.iter().map(|(k, _)| k.clone()))
            .fold(Vec::new(), |mut all, k| {
                if !all.contains(&k) {
                    all.push(k);
                }
                all
            });
        out.push_str(&format!("\n## {label}\n\n{}\n\n", note(suite.kind)));
        let mut header = vec!["train", "agent", "policy", "seeds", "episodes"];
        header.extend(params.iter().map(String::as_str));
        header.extend(columns.iter().map(|(title, _)| *title));
        out.push_str(&markdown_row(&header));
        out.push_str(&markdown_row(&vec!["---"; header.len()]));
        for row in rows.iter().filter(|r| r.suite_label == label) {
            let mut cells = vec![
                row.train.clone(),
                row.agent.name().to_string(),
                row.policy.name().to_string(),
                row.seeds.to_string(),
                row.episodes.to_string(),
            ];
            cells.extend(params.iter().map(|p| {
                row.params
                    .iter()
                    .find(|(k, _)| k == p)
                    .map_or_else(|| "-".into(), |(_, v)| v.to_string())
            }));
            cells.extend(columns.iter().map(|(_, metric)| cell(row, metric)));
            out.push_str(&markdown_row(&cells));
        }
    }
    out
}

fn markdown_row<S: AsRef<str>>(cells: &[S]) -> String {
    let cells: Vec<&str> = cells.iter().map(AsRef::as_ref).collect();
    format!("| {} |\n", cells.join(" | "))
}

fn optional(value: Option<f64>) -> String {
    value.map(|v| v.to_string()).unwrap_or_default()
}

/// `zero-shot.csv`: one line per row and metric, full precision.
pub fn zero_shot_csv(rows: &[ZeroShotRow]) -> String {
    let mut out = "train,agent,policy,task,params,metric,seeds,episodes,counted,mean_over_seeds,\
                   sd_over_seeds,mean_over_episodes,sd_over_episodes\n"
        .to_string();
    for row in rows {
        let params: Vec<String> = row.params.iter().map(|(k, v)| format!("{k}={v}")).collect();
        for (name, m) in &row.metrics {
            let fields = [
                row.train.clone(),
                row.agent.name().into(),
                row.policy.name().into(),
                row.suite_label.clone(),
                params.join(";"),
                name.clone(),
                row.seeds.to_string(),
                row.episodes.to_string(),
                m.over_episodes.n.to_string(),
                m.over_seeds.mean.to_string(),
                optional(m.over_seeds.sd),
                m.over_episodes.mean.to_string(),
                optional(m.over_episodes.sd),
            ];
            out.push_str(&fields.join(","));
            out.push('\n');
        }
    }
    out
}

/// One line of the training table: the seeds of one entry, agent and freeze mask (a
/// fine-tuning's, also of one train entry it starts from).
#[derive(Clone, Debug, PartialEq)]
pub struct TrainingRow {
    pub entry: String,
    /// FineTune: the train entry whose checkpoints it starts from.
    pub from: Option<String>,
    pub kind: JobKind,
    pub agent: AgentKind,
    pub task: &'static TaskInfo,
    /// The task as tables show it: `point_smaze@corridor` with a custom layout.
    pub task_label: String,
    pub freeze: Option<FreezeMask>,
    /// Jobs with at least one finished training episode.
    pub seeds: usize,
    pub threshold: Option<f64>,
    /// Env steps to the threshold of each seed that crossed it.
    pub solved: Vec<f64>,
    /// The moving mean of the return at each seed's end.
    pub final_return: Option<Spread>,
    /// Env steps each seed ran.
    pub env_steps: Option<Spread>,
}

/// The training rows of `plan`'s Train and FineTune jobs, with a moving mean of `window`
/// episodes.
pub fn training(plan: &[PlannedJob], outcomes: &[Outcome], window: usize) -> Vec<TrainingRow> {
    let mut rows: Vec<(TrainingRow, Vec<f64>, Vec<f64>)> = Vec::new();
    for (job, outcome) in plan.iter().zip(outcomes) {
        if job.kind == JobKind::Evaluate {
            continue;
        }
        let threshold = job.task.solve_return;
        let summary =
            metrics::solve_summary(&outcome.metrics, job.action_repeat, window, threshold);
        let key = (&job.entry, &job.from, job.kind, job.agent, &job.freeze);
        let index = match rows
            .iter()
            .position(|(r, _, _)| (&r.entry, &r.from, r.kind, r.agent, &r.freeze) == key)
        {
            Some(i) => i,
            None => {
                rows.push((
                    TrainingRow {
                        entry: job.entry.clone(),
                        from: job.from.clone(),
                        kind: job.kind,
                        agent: job.agent,
                        task: job.task,
                        task_label: job.task_label.clone(),
                        freeze: job.freeze.clone(),
                        seeds: 0,
                        threshold,
                        solved: Vec::new(),
                        final_return: None,
                        env_steps: None,
                    },
                    Vec::new(),
                    Vec::new(),
                ));
                rows.len() - 1
            }
        };
        let (row, returns, steps) = &mut rows[index];
        if summary.episodes == 0 {
            continue;
        }
        row.seeds += 1;
        row.solved.extend(summary.solved_env_steps);
        returns.extend(summary.moving_mean);
        steps.extend(summary.env_steps);
    }
    rows.into_iter()
        .map(|(mut row, returns, steps)| {
            row.final_return = metrics::spread(returns);
            row.env_steps = metrics::spread(steps);
            row
        })
        .collect()
}

fn spread_text(s: Option<Spread>, format: fn(f64) -> String) -> String {
    match s {
        None => "-".into(),
        Some(Spread { mean, sd: None, .. }) => format(mean),
        Some(Spread {
            mean, sd: Some(sd), ..
        }) => format!("{} ± {}", format(mean), format(sd)),
    }
}

fn whole(value: f64) -> String {
    format!("{value:.0}")
}

/// `training.md`.
pub fn training_markdown(rows: &[TrainingRow], window: usize) -> String {
    let mut out = format!(
        "# Training and fine-tuning\n\nEnv steps = agent steps of all actors x the job's \
         action repeat (its agent's `action_repeat`; by default DreamerV3 2, Director 1). The threshold is the task's solve return; a \
         seed crosses it when the mean return of its last {window} training episodes first \
         exceeds it (a full window is needed). Solved: seeds that crossed / seeds with \
         episodes; env steps to threshold: mean ± sd over the seeds that crossed. Return: \
         the moving mean at the end, mean ± sd over seeds.\n\n"
    );
    let header = [
        "entry",
        "from",
        "kind",
        "agent",
        "task",
        "freeze",
        "threshold",
        "solved",
        "env steps to threshold",
        &format!("return (last {window})"),
        "env steps run",
    ];
    out.push_str(&markdown_row(&header));
    out.push_str(&markdown_row(&vec!["---"; header.len()]));
    for row in rows {
        let (solved, steps) = match row.threshold {
            None => ("-".to_string(), "-".to_string()),
            Some(_) => (
                format!("{}/{}", row.solved.len(), row.seeds),
                spread_text(metrics::spread(row.solved.iter().copied()), whole),
            ),
        };
        out.push_str(&markdown_row(&[
            row.entry.clone(),
            row.from.clone().unwrap_or_else(|| "-".into()),
            row.kind.name().into(),
            row.agent.name().into(),
            row.task_label.clone(),
            row.freeze
                .as_ref()
                .map_or_else(|| "-".into(), |m| m.to_string()),
            row.threshold.map_or_else(|| "-".into(), number),
            solved,
            steps,
            spread_text(row.final_return, number),
            spread_text(row.env_steps, whole),
        ]));
    }
    out
}

/// `training.csv`: one line per row, full precision; `env_steps_to_threshold` lists each
/// solved seed's value, `;`-separated.
pub fn training_csv(rows: &[TrainingRow], window: usize) -> String {
    let mut out = "entry,from,kind,agent,task,freeze,threshold,window,seeds,solved,\
                   env_steps_to_threshold,mean_env_steps_to_threshold,return_moving_mean,\
                   sd_return_moving_mean,env_steps_run\n"
        .to_string();
    for row in rows {
        let solved_mean = metrics::spread(row.solved.iter().copied()).map(|s| s.mean);
        let fields = [
            row.entry.clone(),
            row.from.clone().unwrap_or_default(),
            row.kind.name().into(),
            row.agent.name().into(),
            row.task_label.clone(),
            row.freeze
                .as_ref()
                .map(|m| m.to_string())
                .unwrap_or_default(),
            optional(row.threshold),
            window.to_string(),
            row.seeds.to_string(),
            row.solved.len().to_string(),
            row.solved
                .iter()
                .map(|s| s.to_string())
                .collect::<Vec<_>>()
                .join(";"),
            optional(solved_mean),
            optional(row.final_return.map(|s| s.mean)),
            optional(row.final_return.and_then(|s| s.sd)),
            optional(row.env_steps.map(|s| s.mean)),
        ];
        out.push_str(&fields.join(","));
        out.push('\n');
    }
    out
}

/// `jobs.csv`: key, kind, job id, state, reason (or why it did not run).
pub fn jobs_csv(plan: &[PlannedJob], outcomes: &[Outcome]) -> String {
    let mut out = "key,kind,job,state,reason\n".to_string();
    for (job, outcome) in plan.iter().zip(outcomes) {
        let (id, state, reason) = match &outcome.job {
            Some(j) => (
                j.id.clone(),
                state_name(j.state).to_string(),
                j.reason.clone(),
            ),
            None if outcome.pending => (String::new(), "WAITING".into(), String::new()),
            None => (String::new(), "NOT_RUN".into(), String::new()),
        };
        let reason = outcome
            .note
            .clone()
            .unwrap_or(reason)
            .replace(['\n', ','], " ");
        out.push_str(&format!(
            "{},{},{id},{state},{reason}\n",
            job.key,
            job.kind.name()
        ));
    }
    out
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CliError + '_ {
    move |source| CliError::Io {
        what: "writing",
        path: path.into(),
        source,
    }
}

/// Writes every file of the report into `dir`; returns the paths written and the notes of
/// what was left out (a chart without data, a missing font).
pub fn write(
    dir: &Path,
    experiment: &Experiment,
    scale: Scale,
    plan: &[PlannedJob],
    outcomes: &[Outcome],
) -> Result<(Vec<PathBuf>, Vec<String>), CliError> {
    let window = experiment.solve_window;
    let mut written = Vec::new();
    let mut notes = Vec::new();
    let put = |name: &str, text: String, written: &mut Vec<PathBuf>| {
        let path = dir.join(name);
        std::fs::write(&path, text).map_err(io(&path))?;
        written.push(path);
        Ok::<(), CliError>(())
    };
    put("jobs.csv", jobs_csv(plan, outcomes), &mut written)?;
    let zero = zero_shot(plan, outcomes);
    if !zero.is_empty() {
        put("zero-shot.md", zero_shot_markdown(&zero), &mut written)?;
        put("zero-shot.csv", zero_shot_csv(&zero), &mut written)?;
    }
    let trained = training(plan, outcomes, window);
    if !trained.is_empty() {
        put(
            "training.md",
            training_markdown(&trained, window),
            &mut written,
        )?;
        put("training.csv", training_csv(&trained, window), &mut written)?;
    }
    for (name, result) in charts(dir, plan, outcomes, &zero) {
        match result {
            Ok(path) => written.push(path),
            Err(e) => notes.push(format!("{name} left out: {e}")),
        }
    }
    put(
        "README.md",
        readme(experiment, scale, plan, outcomes, &written, &notes),
        &mut written,
    )?;
    Ok((written, notes))
}

/// Draws the learning curves of every train and fine-tune entry and the zero-shot speed
/// curves; each chart's name with the path written or why it was not.
fn charts(
    dir: &Path,
    plan: &[PlannedJob],
    outcomes: &[Outcome],
    zero: &[ZeroShotRow],
) -> Vec<(String, Result<PathBuf, plot::PlotError>)> {
    let mut charts = Vec::new();
    let mut entries: Vec<(JobKind, String)> = Vec::new();
    for job in plan.iter().filter(|j| j.kind != JobKind::Evaluate) {
        if !entries.contains(&(job.kind, job.entry.clone())) {
            entries.push((job.kind, job.entry.clone()));
        }
    }
    for (kind, entry) in entries {
        let curves: Vec<plot::CurveJob> = plan
            .iter()
            .zip(outcomes)
            .filter(|(j, o)| j.kind == kind && j.entry == entry && !o.metrics.is_empty())
            .map(|(j, o)| plot::CurveJob {
                id: o
                    .job
                    .as_ref()
                    .map_or_else(|| j.key.clone(), |job| job.id.clone()),
                agent: Some(curve_group(j)),
                action_repeat: j.action_repeat,
                rows: o.metrics.clone(),
            })
            .collect();
        if curves.is_empty() {
            continue;
        }
        let name = format!("learning-curves-{}-{entry}.png", kind.name());
        let path = dir.join(&name);
        let result = plot::learning_curves(&path, &curves, plot::EPISODE_RETURN).map(|()| path);
        charts.push((name, result));
    }
    let mut speed_groups: Vec<(String, &'static TaskInfo)> = Vec::new();
    for row in zero.iter().filter(|r| r.suite.kind == TaskKind::Speed) {
        if !speed_groups.contains(&(row.train.clone(), row.suite)) {
            speed_groups.push((row.train.clone(), row.suite));
        }
    }
    for (train, suite) in speed_groups {
        let name = format!("zero-shot-{train}-{}.png", suite.name);
        let path = dir.join(&name);
        let rows: Vec<&ZeroShotRow> = zero
            .iter()
            .filter(|r| r.train == train && r.suite.name == suite.name)
            .collect();
        let result = speed_chart(&path, &train, suite, &rows, plan, outcomes).map(|()| path);
        charts.push((name, result));
    }
    charts.extend(trajectory_charts(dir, plan, outcomes));
    charts
}

/// The curve a Train or FineTune job is a seed of: its agent, and a fine-tuning's freeze
/// mask and the train entry it starts from.
fn curve_group(job: &PlannedJob) -> String {
    let mut group = job.agent.name().to_string();
    if let Some(mask) = &job.freeze {
        group.push_str(&format!(" freeze {mask}"));
    }
    if let Some(from) = &job.from {
        group.push_str(&format!(" from {from}"));
    }
    group
}

/// `trajectories-<suite>.png` for each navigation suite: one panel per Evaluate job (train
/// entry, agent, seed) with every episode's path from above and its targets.
fn trajectory_charts(
    dir: &Path,
    plan: &[PlannedJob],
    outcomes: &[Outcome],
) -> Vec<(String, Result<PathBuf, plot::PlotError>)> {
    let mut suites: Vec<String> = Vec::new();
    for job in plan.iter().filter(|j| j.kind == JobKind::Evaluate) {
        let Some(suite) = job.suite.filter(|s| s.kind != TaskKind::Speed) else {
            continue;
        };
        let label = task_label(suite, job.layout.as_ref());
        if !suites.contains(&label) {
            suites.push(label);
        }
    }
    let mut charts = Vec::new();
    for label in suites {
        let panels: Vec<plot::MazePanel> = plan
            .iter()
            .zip(outcomes)
            .filter(|(j, _)| {
                j.kind == JobKind::Evaluate && j.suite_label().as_ref() == Some(&label)
            })
            .flat_map(|(j, o)| {
                let title = format!("{} {} seed {}", j.entry, j.agent.name(), j.seed);
                let mut panels = crate::cli::commands::maze_panels(&title, &o.top_down);
                // The chart names the suite; a panel names its checkpoint (and parameters).
                let with_task = format!("{title} {}", j.suite.map_or("", |s| s.name));
                for panel in &mut panels {
                    if let Some(rest) = panel.title.strip_prefix(&with_task) {
                        panel.title = format!("{title}{rest}");
                    }
                }
                panels
            })
            .collect();
        if panels.is_empty() {
            continue;
        }
        let name = format!("trajectories-{label}.png");
        let path = dir.join(&name);
        let result = plot::trajectories(&path, &format!("{label}: episodes from above"), &panels)
            .map(|()| path);
        charts.push((name, result));
    }
    charts
}

/// Return and speed error against `v_target`, per agent and policy: the mean over seeds with
/// the min-max band over seeds' means, the suite's training range shaded.
fn speed_chart(
    path: &Path,
    train: &str,
    suite: &'static TaskInfo,
    rows: &[&ZeroShotRow],
    plan: &[PlannedJob],
    outcomes: &[Outcome],
) -> Result<(), plot::PlotError> {
    let param = suite.train_range.map_or("v_target", |r| r.param);
    let mut panels = Vec::new();
    for (metric, title) in [
        (metrics::RETURN, "mean episode return"),
        (metrics::MEAN_ABS_SPEED_ERROR, "mean absolute speed error"),
    ] {
        let mut series: Vec<plot::Series> = Vec::new();
        let mut lines: Vec<(AgentKind, Policy)> = Vec::new();
        for row in rows {
            if !lines.contains(&(row.agent, row.policy)) {
                lines.push((row.agent, row.policy));
            }
        }
        for (agent, policy) in lines {
            let seeds = seed_means(plan, outcomes, train, agent, policy, suite, param, metric);
            let mut points = Vec::new();
            let mut band = Vec::new();
            for (x, values) in seeds {
                let Some(s) = metrics::spread(values.iter().copied()) else {
                    continue;
                };
                let (lo, hi) = values
                    .iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                        (a.min(*v), b.max(*v))
                    });
                points.push((x, s.mean));
                if values.len() >= 2 {
                    band.push((x, lo, hi));
                }
            }
            let count = rows
                .iter()
                .filter(|r| r.agent == agent && r.policy == policy)
                .map(|r| r.seeds)
                .max()
                .unwrap_or(0);
            series.push(plot::Series {
                label: format!(
                    "{} ({}): mean of {count} seeds{}",
                    agent.name(),
                    policy.name(),
                    if band.is_empty() {
                        ""
                    } else {
                        ", band min-max over seeds"
                    }
                ),
                points,
                band,
            });
        }
        panels.push(plot::Panel {
            title: format!("{title} (zero-shot, trained on '{train}')"),
            x_label: param.into(),
            y_label: metric.into(),
            series,
            shade: suite.train_range.map(|r| plot::Shade::training_range(&r)),
        });
    }
    plot::draw_panels(path, &format!("zero-shot on {}", suite.name), &panels)
}

/// Per value of `param` (sorted), each seed's mean of `metric` over its episodes.
#[allow(clippy::too_many_arguments)]
fn seed_means(
    plan: &[PlannedJob],
    outcomes: &[Outcome],
    train: &str,
    agent: AgentKind,
    policy: Policy,
    suite: &TaskInfo,
    param: &str,
    metric: &str,
) -> Vec<(f64, Vec<f64>)> {
    let mut by_x: Vec<(f64, Vec<f64>)> = Vec::new();
    for (job, outcome) in plan.iter().zip(outcomes) {
        if job.kind != JobKind::Evaluate
            || job.entry != train
            || job.agent != agent
            || job.policy != Some(policy)
            || job.suite.map(|s| s.name) != Some(suite.name)
        {
            continue;
        }
        let mut sums: Vec<(f64, f64, usize)> = Vec::new();
        for row in outcome.evaluation.iter().filter(|r| r.metric == metric) {
            let Some(x) = row.task.as_ref().and_then(|t| t.params.get(param)).copied() else {
                continue;
            };
            match sums.iter_mut().find(|(v, _, _)| *v == x) {
                Some((_, sum, n)) => {
                    *sum += row.value;
                    *n += 1;
                }
                None => sums.push((x, row.value, 1)),
            }
        }
        for (x, sum, n) in sums {
            let mean = sum / n as f64;
            match by_x.iter_mut().find(|(v, _)| *v == x) {
                Some((_, values)) => values.push(mean),
                None => by_x.push((x, vec![mean])),
            }
        }
    }
    by_x.sort_by(|a, b| a.0.total_cmp(&b.0));
    by_x
}

fn readme(
    experiment: &Experiment,
    scale: Scale,
    plan: &[PlannedJob],
    outcomes: &[Outcome],
    written: &[PathBuf],
    notes: &[String],
) -> String {
    let succeeded = succeeded(outcomes);
    let mut out = format!(
        "# {}\n\n{} — `{}`, scale {}: {} of {} jobs succeeded.\n\n",
        experiment.title,
        experiment.paper,
        experiment.file.display(),
        scale.name(),
        succeeded,
        plan.len()
    );
    let pending = outcomes.iter().filter(|o| o.pending).count();
    if pending > 0 {
        out.push_str(&format!(
            "Written part way: {pending} of {} jobs are still running or waiting, and their \
             rows are not in the tables yet. `hrl experiment run` rewrites this report as \
             each job ends; on the same file it resumes a stopped run.\n\n",
            plan.len()
        ));
    }
    out.push_str("Files:\n\n");
    for path in written {
        if let Some(name) = path.file_name() {
            out.push_str(&format!("- `{}`\n", name.to_string_lossy()));
        }
    }
    out.push_str(
        "- `state.json`: planned job key -> job id; `hrl experiment run` on the same file \
         resumes from it\n",
    );
    if !experiment.layouts.is_empty() {
        out.push_str("\nCustom layouts (a task shown as `task@name` ran on layout `name`):\n");
        for layout in experiment.layouts.values() {
            out.push_str(&format!(
                "\n`{}` (`{}`):\n\n```\n{}\n```\n",
                layout.name,
                layout.path,
                layout.text.trim_end()
            ));
        }
    }
    if !notes.is_empty() {
        out.push_str("\nLeft out:\n\n");
        for note in notes {
            out.push_str(&format!("- {note}\n"));
        }
    }
    let not_done: Vec<String> = plan
        .iter()
        .zip(outcomes)
        .filter_map(|(job, o)| match &o.job {
            Some(j) if j.state == pb::JobState::Succeeded as i32 => None,
            Some(j) if o.pending => Some(format!(
                "- {} ({}): {}, not finished yet",
                job.key,
                j.id,
                state_name(j.state)
            )),
            None if o.pending => Some(format!("- {}: waiting, not submitted yet", job.key)),
            Some(j) => Some(format!(
                "- {} ({}): {} {}",
                job.key,
                j.id,
                state_name(j.state),
                o.note.clone().unwrap_or_else(|| j.reason.clone())
            )),
            None => Some(format!(
                "- {}: not run{}",
                job.key,
                o.note.as_ref().map_or(String::new(), |n| format!(" ({n})"))
            )),
        })
        .collect();
    if !not_done.is_empty() {
        out.push_str(
            "\nJobs that have not succeeded (their rows are missing from the tables):\n\n",
        );
        out.push_str(&not_done.join("\n"));
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::experiment::file::{parse, tests::GOOD};
    use crate::cli::experiment::plan::plan;
    use crate::cli::metrics::tests::record;

    /// Evaluation rows of a navigation suite: per episode `(success, steps, targets)`.
    fn nav_rows(task: &str, episodes: &[(f64, f64, f64)]) -> Vec<pb::EvaluationRow> {
        let spec = pb::TaskSpec {
            name: task.into(),
            mode: "eval".into(),
            params: Default::default(),
        };
        let mut rows = Vec::new();
        for (episode, (success, steps, targets)) in episodes.iter().enumerate() {
            for (metric, value) in [
                (metrics::SUCCESS, *success),
                (metrics::STEPS_TO_FIRST_REACH, *steps),
                (metrics::TARGETS_REACHED, *targets),
                (
                    metrics::RETURN,
                    -8.0 * 3000.0 + 7.5 * (3000.0 - steps.max(0.0)),
                ),
            ] {
                rows.push(pb::EvaluationRow {
                    task: Some(spec.clone()),
                    episode: episode as i32,
                    metric: metric.into(),
                    value,
                    ..Default::default()
                });
            }
        }
        rows
    }

    fn succeeded(id: &str) -> Option<pb::Job> {
        Some(pb::Job {
            id: id.into(),
            state: pb::JobState::Succeeded as i32,
            ..Default::default()
        })
    }

    /// The smoke plan of GOOD with director's two evaluations and fine-tunings given rows.
    fn outcomes(plan: &[PlannedJob]) -> Vec<Outcome> {
        plan.iter()
            .enumerate()
            .map(|(i, job)| {
                let mut o = Outcome {
                    job: succeeded(&format!("job-{}", i + 1)),
                    ..Outcome::default()
                };
                match (job.kind, job.suite.map(|s| s.name), job.agent) {
                    (JobKind::Evaluate, Some("ant_smaze"), AgentKind::Director) => {
                        o.evaluation = nav_rows("ant_smaze", &[(1.0, 800.0, 1.0), (0.0, -1.0, 0.0)])
                    }
                    (JobKind::Evaluate, Some("ant_smaze"), AgentKind::Dreamerv3) => {
                        o.evaluation =
                            nav_rows("ant_smaze", &[(1.0, 400.0, 1.0), (1.0, 600.0, 1.0)])
                    }
                    (JobKind::Finetune, _, _) => {
                        o.metrics = (1..=12)
                            .map(|k| record(k, 1500.0 * k as f64, 1, -20000.0 + 1200.0 * k as f64))
                            .collect();
                    }
                    _ => {}
                }
                o
            })
            .collect()
    }

    #[test]
    fn maze_success_is_counted_and_steps_to_first_reach_is_over_successes_only() {
        let experiment = parse(Path::new("x.toml"), GOOD).unwrap();
        let mut plan = plan(&experiment, Scale::Smoke);
        let mut outcomes = outcomes(&plan);
        // Put both agents' smaze evaluations under one agent: two seeds of one row.
        for job in plan.iter_mut() {
            job.agent = AgentKind::Director;
            job.seed = 0;
        }
        outcomes.truncate(plan.len());
        let rows = zero_shot(&plan, &outcomes);
        let smaze: Vec<&ZeroShotRow> = rows
            .iter()
            .filter(|r| r.suite.name == "ant_smaze")
            .collect();
        let [row] = smaze.as_slice() else {
            panic!("one smaze row: {rows:?}")
        };
        assert_eq!((row.seeds, row.episodes), (2, 4));
        assert_eq!(row.successes(), Some((3, 4)));
        let success = row.metric(metrics::SUCCESS).unwrap();
        assert_eq!(success.over_seeds.mean, 0.75, "seed rates 0.5 and 1");
        let steps = row.metric(metrics::STEPS_TO_FIRST_REACH).unwrap();
        assert_eq!(
            (
                steps.over_episodes.mean,
                steps.over_episodes.sd,
                steps.over_episodes.n
            ),
            (600.0, Some(200.0), 3),
            "800, 400, 600: the episode that never reached is left out"
        );
        assert_eq!(cell(row, metrics::SUCCESS), "3/4 (0.75 ± 0.35)");
        assert_eq!(
            cell(row, metrics::STEPS_TO_FIRST_REACH),
            "600.00 ± 200.00 (n=3)"
        );
        let markdown = zero_shot_markdown(&rows);
        assert!(markdown.contains("## ant_smaze"), "{markdown}");
        assert!(
            markdown.contains(
                "| box5 | director | sample | 2 | 4 | 3/4 (0.75 ± 0.35) | 600.00 ± 200.00 (n=3) |"
            ),
            "{markdown}"
        );
        let csv = zero_shot_csv(&rows);
        assert!(
            csv.lines()
                .any(|l| l
                    .starts_with("box5,director,sample,ant_smaze,,steps_to_first_reach,2,4,3,")),
            "{csv}"
        );
    }

    #[test]
    fn the_training_table_gives_env_steps_to_the_threshold_per_mask() {
        let experiment = parse(Path::new("x.toml"), GOOD).unwrap();
        let plan = plan(&experiment, Scale::Smoke);
        let outcomes = outcomes(&plan);
        let rows = training(&plan, &outcomes, 3);
        let finetunes: Vec<&TrainingRow> = rows
            .iter()
            .filter(|r| r.kind == JobKind::Finetune)
            .collect();
        assert_eq!(finetunes.len(), 2, "{rows:?}");
        // Returns -18800, -17600, ... rise by 1200 per record; the mean of the last 3
        // exceeds -10000 first at record 10 (-10400, -9200, -8000: -9200; record 9's is
        // -10400), env steps 1500 x 10 agent steps x Director's action repeat 1.
        let smaze = finetunes[0];
        assert_eq!(smaze.threshold, Some(-10000.0));
        assert_eq!((smaze.seeds, smaze.solved.clone()), (1, vec![15000.0]));
        assert_eq!(smaze.freeze.as_ref().unwrap().to_string(), "wm+manager");
        let trains: Vec<&TrainingRow> = rows.iter().filter(|r| r.kind == JobKind::Train).collect();
        assert_eq!(trains.len(), 2);
        assert_eq!(trains[0].seeds, 0, "no episodes recorded");
        let markdown = training_markdown(&rows, 3);
        assert!(
            markdown.contains(
                "| smaze | box5 | finetune | director | ant_smaze | wm+manager | -10000 | 1/1 | 15000 |"
            ),
            "{markdown}"
        );
        assert!(
            markdown.contains("| box5 | - | train | director | ant_box5 | - | - | - | - | - | - |"),
            "{markdown}"
        );
    }

    #[test]
    fn fine_tunings_of_two_train_entries_are_kept_apart_in_the_table_and_the_curves() {
        let text = GOOD
            .replace(
                "[[evaluate]]",
                "[[train]]\nname = \"wide\"\nagents = [\"director\"]\nseeds = 1\n\
                 task = \"ant_box5\"\nsteps = 40\npreset = \"tiny\"\n\n[[evaluate]]",
            )
            .replace(
                "train = [\"box5\"]\nagents",
                "train = [\"box5\", \"wide\"]\nagents",
            );
        let experiment = parse(Path::new("x.toml"), &text).unwrap();
        let plan = plan(&experiment, Scale::Smoke);
        let outcomes = outcomes(&plan);
        let rows = training(&plan, &outcomes, 3);
        let finetunes: Vec<(Option<&str>, String)> = rows
            .iter()
            .filter(|r| r.kind == JobKind::Finetune)
            .map(|r| (r.from.as_deref(), r.freeze.as_ref().unwrap().to_string()))
            .collect();
        assert_eq!(
            finetunes,
            [
                (Some("box5"), "wm+manager".to_string()),
                (Some("box5"), "none".to_string()),
                (Some("wide"), "wm+manager".to_string()),
                (Some("wide"), "none".to_string()),
            ]
        );
        assert!(rows
            .iter()
            .filter(|r| r.kind == JobKind::Train)
            .all(|r| r.from.is_none()));
        let markdown = training_markdown(&rows, 3);
        assert!(
            markdown.contains("| smaze | wide | finetune | director | ant_smaze | none |"),
            "{markdown}"
        );
        let groups: Vec<String> = plan
            .iter()
            .filter(|j| j.kind == JobKind::Finetune && j.seed == 0)
            .map(curve_group)
            .collect();
        assert_eq!(
            groups,
            [
                "director freeze wm+manager from box5",
                "director freeze none from box5",
                "director freeze wm+manager from wide",
                "director freeze none from wide",
            ]
        );
    }

    #[test]
    fn the_report_writes_tables_charts_and_a_readme() {
        let dir = tempfile::tempdir().unwrap();
        let experiment = parse(Path::new("experiments/good.toml"), GOOD).unwrap();
        let plan = plan(&experiment, Scale::Smoke);
        let mut outcomes = outcomes(&plan);
        outcomes[1] = Outcome {
            note: Some("refused: INVALID_ARGUMENT: train.task".into()),
            ..Outcome::default()
        };
        let (written, notes) =
            write(dir.path(), &experiment, Scale::Smoke, &plan, &outcomes).unwrap();
        let names: Vec<String> = written
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(
            names,
            [
                "jobs.csv",
                "zero-shot.md",
                "zero-shot.csv",
                "training.md",
                "training.csv",
                "learning-curves-finetune-smaze.png",
                "README.md"
            ],
            "{notes:?}"
        );
        let jobs = std::fs::read_to_string(dir.path().join("jobs.csv")).unwrap();
        assert_eq!(
            jobs.lines().nth(2),
            Some("train/box5/dreamerv3/seed0,train,,NOT_RUN,refused: INVALID_ARGUMENT: train.task")
        );
        let readme = std::fs::read_to_string(dir.path().join("README.md")).unwrap();
        assert!(
            readme.contains("scale smoke: 7 of 8 jobs succeeded"),
            "{readme}"
        );
        assert!(!readme.contains("Written part way"), "{readme}");
    }

    #[test]
    fn a_report_written_part_way_lists_the_running_and_waiting_jobs() {
        let dir = tempfile::tempdir().unwrap();
        let experiment = parse(Path::new("experiments/good.toml"), GOOD).unwrap();
        let plan = plan(&experiment, Scale::Smoke);
        let mut outcomes = outcomes(&plan);
        let finetunes: Vec<usize> = (0..plan.len())
            .filter(|&i| plan[i].kind == JobKind::Finetune)
            .collect();
        assert_eq!(finetunes.len(), 2);
        // The first fine-tuning runs; the second waits.
        outcomes[finetunes[0]] = Outcome {
            job: Some(pb::Job {
                id: "job-9".into(),
                state: pb::JobState::Running as i32,
                ..Default::default()
            }),
            pending: true,
            ..Outcome::default()
        };
        outcomes[finetunes[1]] = Outcome {
            note: Some("not submitted yet".into()),
            pending: true,
            ..Outcome::default()
        };
        write(dir.path(), &experiment, Scale::Smoke, &plan, &outcomes).unwrap();
        let readme = std::fs::read_to_string(dir.path().join("README.md")).unwrap();
        assert!(
            readme.contains("scale smoke: 6 of 8 jobs succeeded")
                && readme.contains("Written part way: 2 of 8 jobs are still running or waiting"),
            "{readme}"
        );
        let (running, waiting) = (&plan[finetunes[0]].key, &plan[finetunes[1]].key);
        assert!(
            readme.contains(&format!("- {running} (job-9): RUNNING, not finished yet"))
                && readme.contains(&format!("- {waiting}: waiting, not submitted yet")),
            "{readme}"
        );
        let jobs = std::fs::read_to_string(dir.path().join("jobs.csv")).unwrap();
        assert!(
            jobs.contains(&format!("{running},finetune,job-9,RUNNING,\n"))
                && jobs.contains(&format!("{waiting},finetune,,WAITING,not submitted yet\n")),
            "{jobs}"
        );
        // Only finished jobs give rows: no fine-tuning curve, no seed solved yet (the
        // finished report above has the fine-tuning curve and a 1/1).
        assert!(!dir
            .path()
            .join("learning-curves-finetune-smaze.png")
            .exists());
        let training = std::fs::read_to_string(dir.path().join("training.md")).unwrap();
        assert!(!training.contains("1/1"), "{training}");
    }
}
