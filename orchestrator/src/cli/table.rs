//! Tables of `hrl results` and `hrl status`: evaluation rows `(job, task, task params,
//! episode, metric, value)` become one row per suite entry with the mean of each metric over
//! the entry's episodes (`steps_to_first_reach` over the episodes that reached the target
//! only, [`metrics::counts`]); several jobs print side by side, one column group per job.
//! Training runs (Train, FineTune) get their own table: real episodes, the moving mean of
//! their return and the env steps until it crossed the task's threshold.

use std::collections::{BTreeMap, BTreeSet};

use hrl_proto::v1 as pb;

use super::metrics::{self, SolveSummary};
use super::progress::{spec_kind, step_text};

/// One entry of an evaluation suite: a task and its parameters (sorted by name).
#[derive(Clone, Debug, PartialEq)]
pub struct Entry {
    pub task: String,
    pub params: Vec<(String, f64)>,
}

impl Entry {
    fn of(task: &pb::TaskSpec) -> Entry {
        let mut params: Vec<(String, f64)> =
            task.params.iter().map(|(k, v)| (k.clone(), *v)).collect();
        params.sort_by(|a, b| a.0.cmp(&b.0));
        Entry {
            task: task.name.clone(),
            params,
        }
    }

    pub fn param(&self, name: &str) -> Option<f64> {
        self.params.iter().find(|(k, _)| k == name).map(|(_, v)| *v)
    }

    fn order(&self, other: &Entry) -> std::cmp::Ordering {
        self.task.cmp(&other.task).then_with(|| {
            let values = |e: &Entry| e.params.iter().map(|(_, v)| *v).collect::<Vec<_>>();
            values(self)
                .partial_cmp(&values(other))
                .unwrap_or(std::cmp::Ordering::Equal)
        })
    }
}

/// The means of one entry's metrics over its episodes.
#[derive(Clone, Debug, PartialEq)]
pub struct EntrySummary {
    pub entry: Entry,
    /// Distinct episodes with at least one row.
    pub episodes: usize,
    /// Per metric, the mean over the values that count ([`metrics::counts`]); a metric no
    /// episode counted for (no episode reached the target) is absent.
    pub means: BTreeMap<String, f64>,
    /// Per metric, how many episodes' values the mean is over.
    pub counted: BTreeMap<String, usize>,
}

impl EntrySummary {
    /// A metric's cell: the mean, and for `success` the count of successful episodes out of
    /// those counted (`0.67 (2/3)`).
    fn cell(&self, metric: &str) -> String {
        match (self.means.get(metric), self.counted.get(metric)) {
            (Some(rate), Some(n)) if metric == metrics::SUCCESS => {
                format!("{} ({}/{n})", number(*rate), (rate * *n as f64).round())
            }
            (Some(mean), _) => number(*mean),
            (None, _) => "-".into(),
        }
    }
}

/// One Evaluate job's table.
#[derive(Clone, Debug, PartialEq)]
pub struct JobResults {
    pub job: String,
    /// The checkpoint's agent when known (`dreamerv3`, `director`).
    pub agent: Option<String>,
    /// Sorted by task, then parameter values.
    pub entries: Vec<EntrySummary>,
}

impl JobResults {
    pub fn label(&self) -> String {
        match &self.agent {
            Some(agent) => format!("{} {agent}", self.job),
            None => self.job.clone(),
        }
    }

    /// Metric names of this job, `return` first, then by name.
    pub fn metrics(&self) -> Vec<String> {
        ordered_metrics(self.entries.iter().flat_map(|e| e.counted.keys()))
    }

    pub fn entry(&self, entry: &Entry) -> Option<&EntrySummary> {
        self.entries.iter().find(|e| &e.entry == entry)
    }
}

fn ordered_metrics<'a>(names: impl Iterator<Item = &'a String>) -> Vec<String> {
    let names: BTreeSet<&String> = names.collect();
    let mut ordered: Vec<String> = names.into_iter().cloned().collect();
    ordered.sort_by_key(|name| (name != "return", name.clone()));
    ordered
}

/// An entry while rows are summed: its episodes and `(sum, count)` per metric.
type EntrySums = (Entry, BTreeSet<i32>, BTreeMap<String, (f64, usize)>);

/// Groups `rows` by suite entry and averages each metric over the entry's episodes.
pub fn summarize(job: &str, agent: Option<String>, rows: &[pb::EvaluationRow]) -> JobResults {
    let mut groups: Vec<EntrySums> = Vec::new();
    for row in rows {
        let entry = Entry::of(&row.task.clone().unwrap_or_default());
        let index = match groups.iter().position(|(e, _, _)| *e == entry) {
            Some(index) => index,
            None => {
                groups.push((entry, BTreeSet::new(), BTreeMap::new()));
                groups.len() - 1
            }
        };
        let (_, episodes, sums) = &mut groups[index];
        episodes.insert(row.episode);
        let (sum, count) = sums.entry(row.metric.clone()).or_insert((0.0, 0));
        if metrics::counts(&row.metric, row.value) {
            *sum += row.value;
            *count += 1;
        }
    }
    let mut entries: Vec<EntrySummary> = groups
        .into_iter()
        .map(|(entry, episodes, sums)| EntrySummary {
            entry,
            episodes: episodes.len(),
            means: sums
                .iter()
                .filter(|(_, (_, count))| *count > 0)
                .map(|(metric, (sum, count))| (metric.clone(), sum / *count as f64))
                .collect(),
            counted: sums
                .into_iter()
                .map(|(metric, (_, count))| (metric, count))
                .collect(),
        })
        .collect();
    entries.sort_by(|a, b| a.entry.order(&b.entry));
    JobResults {
        job: job.to_string(),
        agent,
        entries,
    }
}

/// Every entry of any job, in order, and every parameter name.
fn all_entries(jobs: &[JobResults]) -> (Vec<Entry>, Vec<String>) {
    let mut entries: Vec<Entry> = Vec::new();
    for summary in jobs.iter().flat_map(|j| &j.entries) {
        if !entries.contains(&summary.entry) {
            entries.push(summary.entry.clone());
        }
    }
    entries.sort_by(|a, b| a.order(b));
    let params: BTreeSet<String> = entries
        .iter()
        .flat_map(|e| e.params.iter().map(|(k, _)| k.clone()))
        .collect();
    (entries, params.into_iter().collect())
}

fn number(value: f64) -> String {
    format!("{value:.2}")
}

/// The side-by-side text table: task and parameter columns, then per job a column group
/// (labelled `job-N agent`) with `episodes` and the mean of each metric.
pub fn results_table(jobs: &[JobResults]) -> String {
    let (entries, params) = all_entries(jobs);
    let mut header: Vec<String> = std::iter::once("task".to_string())
        .chain(params.iter().cloned())
        .collect();
    let mut groups = vec![(String::new(), header.len())];
    let metrics: Vec<Vec<String>> = jobs.iter().map(JobResults::metrics).collect();
    for (job, metrics) in jobs.iter().zip(&metrics) {
        groups.push((job.label(), metrics.len() + 1));
        header.push("episodes".into());
        header.extend(metrics.iter().cloned());
    }
    let rows: Vec<Vec<String>> = entries
        .iter()
        .map(|entry| {
            let mut row = vec![entry.task.clone()];
            row.extend(params.iter().map(|name| {
                entry
                    .param(name)
                    .map_or_else(|| "-".into(), |v| v.to_string())
            }));
            for (job, metrics) in jobs.iter().zip(&metrics) {
                match job.entry(entry) {
                    Some(summary) => {
                        row.push(summary.episodes.to_string());
                        row.extend(metrics.iter().map(|m| summary.cell(m)));
                    }
                    None => row.extend(std::iter::repeat_n("-".to_string(), metrics.len() + 1)),
                }
            }
            row
        })
        .collect();
    let mut out = render(&groups, &header, &rows, 1);
    if metrics
        .iter()
        .flatten()
        .any(|m| m == metrics::STEPS_TO_FIRST_REACH)
    {
        out.push_str(STEPS_NOTE);
    }
    out
}

/// The note under a table with `steps_to_first_reach`.
const STEPS_NOTE: &str = "steps_to_first_reach: mean over the episodes that reached the \
    target (success counts them); `-` where none did\n";

/// One line per (job, entry): `job,agent,task,<params>,episodes,<metrics>`; an absent value
/// is an empty field.
pub fn results_csv(jobs: &[JobResults]) -> String {
    let (_, params) = all_entries(jobs);
    let metrics = ordered_metrics(
        jobs.iter()
            .flat_map(|j| &j.entries)
            .flat_map(|e| e.counted.keys()),
    );
    let mut header = vec!["job".to_string(), "agent".into(), "task".into()];
    header.extend(params.iter().cloned());
    header.push("episodes".into());
    header.extend(metrics.iter().cloned());
    let mut out = header.join(",") + "\n";
    for job in jobs {
        for summary in &job.entries {
            let mut fields = vec![
                job.job.clone(),
                job.agent.clone().unwrap_or_default(),
                summary.entry.task.clone(),
            ];
            fields.extend(params.iter().map(|name| {
                summary
                    .entry
                    .param(name)
                    .map(|v| v.to_string())
                    .unwrap_or_default()
            }));
            fields.push(summary.episodes.to_string());
            fields.extend(metrics.iter().map(|m| {
                summary
                    .means
                    .get(m)
                    .map(|v| v.to_string())
                    .unwrap_or_default()
            }));
            out.push_str(&fields.join(","));
            out.push('\n');
        }
    }
    out
}

/// `[{"job", "agent", "entries": [{"task", "params", "episodes", "means", "counted"}]}]`
/// (`counted`: per metric, the episodes its mean is over).
pub fn results_json(jobs: &[JobResults]) -> Vec<serde_json::Value> {
    jobs.iter()
        .map(|job| {
            let entries: Vec<serde_json::Value> = job
                .entries
                .iter()
                .map(|s| {
                    let params: serde_json::Map<String, serde_json::Value> = s
                        .entry
                        .params
                        .iter()
                        .map(|(k, v)| (k.clone(), (*v).into()))
                        .collect();
                    serde_json::json!({
                        "task": s.entry.task,
                        "params": params,
                        "episodes": s.episodes,
                        "means": s.means,
                        "counted": s.counted,
                    })
                })
                .collect();
            serde_json::json!({"job": job.job, "agent": job.agent, "entries": entries})
        })
        .collect()
}

/// A JSON array of job objects, pretty-printed.
pub fn json_text(objects: Vec<serde_json::Value>) -> String {
    serde_json::to_string_pretty(&serde_json::Value::Array(objects))
        .expect("plain values serialize")
        + "\n"
}

/// One training run (Train or FineTune job) of `hrl results`: its real episodes and its
/// solve point ([`metrics::solve_summary`]).
#[derive(Clone, Debug, PartialEq)]
pub struct TrainingResults {
    pub job: String,
    pub agent: Option<String>,
    /// `train` or `finetune`.
    pub kind: &'static str,
    pub task: String,
    pub freeze: Vec<String>,
    /// The episode return the moving mean must exceed (the task's, or the FineTune's own).
    pub threshold: Option<f64>,
    /// Episodes in the moving mean.
    pub window: usize,
    pub summary: SolveSummary,
}

impl TrainingResults {
    /// `wm+vae`, or `-` for none.
    pub fn freeze_text(&self) -> String {
        if self.freeze.is_empty() {
            "-".into()
        } else {
            self.freeze.join("+")
        }
    }
}

fn optional(value: Option<f64>, format: impl Fn(f64) -> String) -> String {
    value.map_or_else(|| "-".into(), format)
}

fn steps_text(value: f64) -> String {
    format!("{value:.0}")
}

/// The training table: per job its episodes, env steps, the moving mean of the last
/// `window` returns, the threshold and the env steps at which that mean first exceeded it.
pub fn training_table(jobs: &[TrainingResults]) -> String {
    let window = jobs
        .first()
        .map_or(metrics::DEFAULT_SOLVE_WINDOW, |j| j.window);
    let header: Vec<String> = [
        "job".to_string(),
        "agent".into(),
        "kind".into(),
        "task".into(),
        "freeze".into(),
        "episodes".into(),
        "env_steps".into(),
        format!("return_mean_last_{window}"),
        "threshold".into(),
        "env_steps_to_threshold".into(),
    ]
    .to_vec();
    let rows: Vec<Vec<String>> = jobs
        .iter()
        .map(|j| {
            vec![
                j.job.clone(),
                j.agent.clone().unwrap_or_else(|| "-".into()),
                j.kind.to_string(),
                j.task.clone(),
                j.freeze_text(),
                j.summary.episodes.to_string(),
                optional(j.summary.env_steps, steps_text),
                optional(j.summary.moving_mean, number),
                optional(j.threshold, number),
                match (j.threshold, j.summary.solved_env_steps) {
                    (None, _) => "-".into(),
                    (Some(_), Some(steps)) => steps_text(steps),
                    (Some(_), None) => "not reached".into(),
                },
            ]
        })
        .collect();
    let mut out = render(&[], &header, &rows, 5);
    out.push_str(&format!(
        "env steps = agent steps of all actors x the job's action repeat; the threshold is \
         crossed when the mean return of the last {window} training episodes first exceeds it\n"
    ));
    out
}

/// One line per training job, full precision, an empty field where a value is absent.
pub fn training_csv(jobs: &[TrainingResults]) -> String {
    let mut out = "job,agent,kind,task,freeze,episodes,env_steps,window,return_moving_mean,\
                   threshold,env_steps_to_threshold\n"
        .to_string();
    let field = |v: Option<f64>| v.map(|v| v.to_string()).unwrap_or_default();
    for j in jobs {
        let fields = [
            j.job.clone(),
            j.agent.clone().unwrap_or_default(),
            j.kind.to_string(),
            j.task.clone(),
            j.freeze.join("+"),
            j.summary.episodes.to_string(),
            field(j.summary.env_steps),
            j.window.to_string(),
            field(j.summary.moving_mean),
            field(j.threshold),
            field(j.summary.solved_env_steps),
        ];
        out.push_str(&fields.join(","));
        out.push('\n');
    }
    out
}

/// The JSON objects of training jobs (`hrl results --format json` puts them after the
/// Evaluate jobs' objects in one array).
pub fn training_json(jobs: &[TrainingResults]) -> Vec<serde_json::Value> {
    jobs.iter()
        .map(|j| {
            serde_json::json!({
                "job": j.job,
                "agent": j.agent,
                "kind": j.kind,
                "task": j.task,
                "freeze": j.freeze,
                "threshold": j.threshold,
                "window": j.window,
                "episodes": j.summary.episodes,
                "env_steps": j.summary.env_steps,
                "return_moving_mean": j.summary.moving_mean,
                "env_steps_to_threshold": j.summary.solved_env_steps,
            })
        })
        .collect()
}

/// `hrl status`: id, kind, state, step/steps, age, reason.
pub fn jobs_table(jobs: &[pb::Job], now_ms: i64) -> String {
    let header: Vec<String> = ["id", "kind", "state", "step", "created", "reason"]
        .map(String::from)
        .to_vec();
    let rows: Vec<Vec<String>> = jobs
        .iter()
        .map(|job| {
            vec![
                job.id.clone(),
                spec_kind(job).to_string(),
                pb::JobState::try_from(job.state)
                    .unwrap_or_default()
                    .as_str_name()
                    .to_string(),
                step_text(job),
                age(now_ms - job.created_ms),
                job.reason.clone(),
            ]
        })
        .collect();
    render(&[], &header, &rows, header.len())
}

/// `42s ago`, `5m ago`, `3h ago`, `2d ago`.
fn age(ms: i64) -> String {
    let s = (ms / 1000).max(0);
    match s {
        0..60 => format!("{s}s ago"),
        60..3600 => format!("{}m ago", s / 60),
        3600..86400 => format!("{}h ago", s / 3600),
        _ => format!("{}d ago", s / 86400),
    }
}

/// Columns two spaces apart; the first `left` columns left-aligned, the rest right-aligned;
/// `groups` (label, columns spanned) is an optional line above the header.
pub(crate) fn render(
    groups: &[(String, usize)],
    header: &[String],
    rows: &[Vec<String>],
    left: usize,
) -> String {
    let columns = header.len();
    let mut widths: Vec<usize> = (0..columns)
        .map(|c| {
            rows.iter()
                .map(|r| r[c].chars().count())
                .chain(std::iter::once(header[c].chars().count()))
                .max()
                .unwrap_or(0)
        })
        .collect();
    // A group label wider than its columns widens its last column.
    let mut start = 0;
    for (label, span) in groups {
        let spanned: usize = widths[start..start + span].iter().sum::<usize>() + 2 * (span - 1);
        let need = label.chars().count();
        if need > spanned {
            widths[start + span - 1] += need - spanned;
        }
        start += span;
    }
    let line = |cells: &[String]| {
        let text: Vec<String> = cells
            .iter()
            .enumerate()
            .map(|(c, cell)| {
                if c < left {
                    format!("{cell:<w$}", w = widths[c])
                } else {
                    format!("{cell:>w$}", w = widths[c])
                }
            })
            .collect();
        text.join("  ").trim_end().to_string() + "\n"
    };
    let mut out = String::new();
    if !groups.is_empty() {
        let mut start = 0;
        let mut labels = Vec::new();
        for (label, span) in groups {
            let spanned: usize = widths[start..start + span].iter().sum::<usize>() + 2 * (span - 1);
            labels.push(format!("{label:<spanned$}"));
            start += span;
        }
        out.push_str(labels.join("  ").trim_end());
        out.push('\n');
    }
    out.push_str(&line(header));
    for row in rows {
        out.push_str(&line(row));
    }
    out
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// Rows of one walker_speed evaluation: `returns[entry][episode]` at v_target = entry.
    pub(crate) fn walker_rows(job: &str, returns: &[&[f64]]) -> Vec<pb::EvaluationRow> {
        let mut rows = Vec::new();
        for (speed, episodes) in returns.iter().enumerate() {
            for (episode, value) in episodes.iter().enumerate() {
                let task = pb::TaskSpec {
                    name: "walker_speed".into(),
                    mode: "eval".into(),
                    params: [("v_target".to_string(), speed as f64)].into(),
                };
                for (metric, value) in [("return", *value), ("length", 500.0)] {
                    rows.push(pb::EvaluationRow {
                        job_id: job.into(),
                        task: Some(task.clone()),
                        episode: episode as i32,
                        metric: metric.into(),
                        value,
                    });
                }
            }
        }
        rows
    }

    #[test]
    fn means_are_per_entry_over_its_episodes() {
        // Entry v_target=1 comes first in the rows: the table still sorts by speed.
        let mut rows = walker_rows("job-2", &[&[10.0, 20.0], &[1.0, 2.0, 6.0]]);
        rows.rotate_left(4);
        let results = summarize("job-2", Some("director".into()), &rows);
        let flat: Vec<(Option<f64>, usize, f64, f64)> = results
            .entries
            .iter()
            .map(|e| {
                (
                    e.entry.param("v_target"),
                    e.episodes,
                    e.means["return"],
                    e.means["length"],
                )
            })
            .collect();
        assert_eq!(
            flat,
            [(Some(0.0), 2, 15.0, 500.0), (Some(1.0), 3, 3.0, 500.0)]
        );
        assert_eq!(results.metrics(), ["return", "length"]);
        assert_eq!(
            results_table(&[results]),
            concat!(
                "                        job-2 director\n",
                "task          v_target  episodes  return  length\n",
                "walker_speed         0         2   15.00  500.00\n",
                "walker_speed         1         3    3.00  500.00\n",
            )
        );
    }

    #[test]
    fn two_jobs_print_side_by_side_with_a_dash_for_a_missing_entry() {
        let director = summarize(
            "job-3",
            Some("director".into()),
            &walker_rows("job-3", &[&[100.0], &[80.0]]),
        );
        let dreamer = summarize(
            "job-4",
            Some("dreamerv3".into()),
            &walker_rows("job-4", &[&[50.0]]),
        );
        let table = results_table(&[director, dreamer]);
        let lines: Vec<&str> = table.lines().collect();
        assert_eq!(lines.len(), 4, "{table}");
        let group_3 = lines[0].find("job-3 director").unwrap();
        let group_4 = lines[0].find("job-4 dreamerv3").unwrap();
        assert!(group_3 < group_4, "{table}");
        assert_eq!(
            lines[1].split_whitespace().collect::<Vec<_>>(),
            ["task", "v_target", "episodes", "return", "length", "episodes", "return", "length"]
        );
        assert_eq!(
            lines[2].split_whitespace().collect::<Vec<_>>(),
            [
                "walker_speed",
                "0",
                "1",
                "100.00",
                "500.00",
                "1",
                "50.00",
                "500.00"
            ]
        );
        assert_eq!(
            lines[3].split_whitespace().collect::<Vec<_>>(),
            ["walker_speed", "1", "1", "80.00", "500.00", "-", "-", "-"]
        );
        // The second group's columns start where its label does.
        assert_eq!(
            lines[1][group_4..].split_whitespace().next(),
            Some("episodes")
        );
    }

    #[test]
    fn csv_has_one_line_per_job_and_entry_with_full_precision() {
        let a = summarize("job-3", None, &walker_rows("job-3", &[&[1.0, 2.0]]));
        let b = summarize(
            "job-4",
            Some("dreamerv3".into()),
            &walker_rows("job-4", &[&[0.125], &[7.0]]),
        );
        assert_eq!(
            results_csv(&[a, b]),
            concat!(
                "job,agent,task,v_target,episodes,return,length\n",
                "job-3,,walker_speed,0,2,1.5,500\n",
                "job-4,dreamerv3,walker_speed,0,1,0.125,500\n",
                "job-4,dreamerv3,walker_speed,1,1,7,500\n",
            )
        );
    }

    #[test]
    fn json_carries_params_episodes_and_means() {
        let a = summarize(
            "job-3",
            Some("director".into()),
            &walker_rows("job-3", &[&[1.0, 3.0]]),
        );
        let value: serde_json::Value =
            serde_json::from_str(&json_text(results_json(&[a]))).unwrap();
        assert_eq!(value[0]["job"], "job-3");
        assert_eq!(value[0]["agent"], "director");
        assert_eq!(value[0]["entries"][0]["params"]["v_target"], 0.0);
        assert_eq!(value[0]["entries"][0]["episodes"], 2);
        assert_eq!(value[0]["entries"][0]["means"]["return"], 2.0);
    }

    /// Rows of one ant_smaze evaluation: per episode `(success, steps_to_first_reach)`.
    pub(crate) fn maze_rows(job: &str, episodes: &[(f64, f64)]) -> Vec<pb::EvaluationRow> {
        let task = pb::TaskSpec {
            name: "ant_smaze".into(),
            mode: "eval".into(),
            params: Default::default(),
        };
        episodes
            .iter()
            .enumerate()
            .flat_map(|(episode, (success, steps))| {
                [("success", *success), ("steps_to_first_reach", *steps)].map(|(metric, value)| {
                    pb::EvaluationRow {
                        job_id: job.into(),
                        task: Some(task.clone()),
                        episode: episode as i32,
                        metric: metric.into(),
                        value,
                    }
                })
            })
            .collect()
    }

    #[test]
    fn steps_to_first_reach_is_over_the_episodes_that_reached_and_success_has_its_count() {
        let rows = maze_rows("job-9", &[(1.0, 1000.0), (0.0, -1.0), (1.0, 1420.0)]);
        let results = summarize("job-9", Some("director".into()), &rows);
        let entry = &results.entries[0];
        assert_eq!(entry.means["steps_to_first_reach"], 1210.0, "-1 left out");
        assert_eq!(entry.counted["steps_to_first_reach"], 2);
        assert_eq!(entry.counted["success"], 3);
        let table = results_table(std::slice::from_ref(&results));
        let lines: Vec<&str> = table.lines().collect();
        assert_eq!(
            lines[2].split_whitespace().collect::<Vec<_>>(),
            ["ant_smaze", "3", "1210.00", "0.67", "(2/3)"]
        );
        assert!(lines[3].starts_with("steps_to_first_reach: mean over the episodes that reached"));
        let value: serde_json::Value =
            serde_json::from_str(&json_text(results_json(std::slice::from_ref(&results)))).unwrap();
        assert_eq!(value[0]["entries"][0]["counted"]["steps_to_first_reach"], 2);
        // No episode reached: the column stays, its cell is a dash.
        let never = summarize(
            "job-9",
            None,
            &maze_rows("job-9", &[(0.0, -1.0), (0.0, -1.0)]),
        );
        assert!(!never.entries[0].means.contains_key("steps_to_first_reach"));
        let table = results_table(&[never]);
        assert_eq!(
            table
                .lines()
                .nth(2)
                .unwrap()
                .split_whitespace()
                .collect::<Vec<_>>(),
            ["ant_smaze", "2", "-", "0.00", "(0/2)"]
        );
    }

    #[test]
    fn the_training_table_shows_the_env_steps_to_the_threshold() {
        let finetune = TrainingResults {
            job: "job-3".into(),
            agent: Some("director".into()),
            kind: "finetune",
            task: "ant_smaze".into(),
            freeze: vec!["wm".into(), "vae".into()],
            threshold: Some(-10000.0),
            window: 10,
            summary: SolveSummary {
                episodes: 96,
                env_steps: Some(288000.0),
                moving_mean: Some(-9120.554),
                solved_env_steps: Some(252000.0),
            },
        };
        let train = TrainingResults {
            job: "job-1".into(),
            kind: "train",
            task: "ant_box5".into(),
            freeze: Vec::new(),
            threshold: None,
            summary: SolveSummary {
                solved_env_steps: None,
                ..finetune.summary.clone()
            },
            ..finetune.clone()
        };
        let unsolved = TrainingResults {
            job: "job-4".into(),
            summary: SolveSummary {
                solved_env_steps: None,
                ..finetune.summary.clone()
            },
            ..finetune.clone()
        };
        let table = training_table(&[train, finetune.clone(), unsolved]);
        let words = |n: usize| -> Vec<String> {
            table
                .lines()
                .nth(n)
                .unwrap()
                .split_whitespace()
                .map(String::from)
                .collect()
        };
        assert_eq!(words(0)[7], "return_mean_last_10");
        assert_eq!(
            words(1),
            ["job-1", "director", "train", "ant_box5", "-", "96", "288000", "-9120.55", "-", "-"]
        );
        assert_eq!(
            words(2),
            [
                "job-3",
                "director",
                "finetune",
                "ant_smaze",
                "wm+vae",
                "96",
                "288000",
                "-9120.55",
                "-10000.00",
                "252000"
            ]
        );
        assert_eq!(words(3)[9..], ["not", "reached"]);
        assert_eq!(
            training_csv(&[finetune]).lines().nth(1),
            Some("job-3,director,finetune,ant_smaze,wm+vae,96,288000,10,-9120.554,-10000,252000")
        );
    }

    #[test]
    fn the_job_list_shows_step_of_steps_age_and_reason() {
        let job = pb::Job {
            id: "job-7".into(),
            spec: Some(pb::JobSpec {
                kind: Some(pb::job_spec::Kind::Train(pb::TrainJob {
                    steps: 500,
                    ..Default::default()
                })),
            }),
            state: pb::JobState::Failed as i32,
            reason: "learner crashed".into(),
            created_ms: 1_000,
            step: 120,
            ..Default::default()
        };
        let table = jobs_table(&[job], 1_000 + 125_000);
        let lines: Vec<&str> = table.lines().collect();
        assert_eq!(
            lines[0].split_whitespace().collect::<Vec<_>>(),
            ["id", "kind", "state", "step", "created", "reason"]
        );
        assert_eq!(
            lines[1].split_whitespace().collect::<Vec<_>>(),
            ["job-7", "train", "FAILED", "120/500", "2m", "ago", "learner", "crashed"]
        );
    }
}
