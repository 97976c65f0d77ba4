//! The experiment file (`experiments/*.toml`): one item of the study as data. Agents x seeds x
//! train task x budget (`[[train]]`), then zero-shot evaluation suites of those checkpoints
//! (`[[evaluate]]`), then fine-tunings of them with freeze masks (`[[finetune]]`).
//!
//! ```toml
//! title = "Table 1 (proxy): point_box5 -> point_box9, point_lmaze, point_smaze"
//! paper = "arXiv 2407.19142, Table 1"   # the item of the study it reproduces
//!
//! [smoke]          # what `--scale smoke` runs instead (these are the defaults)
//! steps = 4        # every train and fine-tune budget, in learner updates
//! episodes = 1     # episodes per evaluation suite entry
//! seeds = 1        # seeds per agent and train entry
//!
//! [metrics]
//! solve_window = 10   # training episodes in the moving mean of the solve point
//!
//! [layouts]        # optional: custom navigation layouts, by name
//! corridor = "layouts/corridor.txt"   # a grid file (envs/hrl_envs/layouts/README.md),
//!                                     # relative to this file's folder
//!
//! [[train]]
//! name = "box5"                       # evaluations and fine-tunings refer to it
//! agents = ["director", "dreamerv3"]
//! seeds = 3                           # seeds 0, 1, 2 of every agent
//! task = "point_box5"
//! steps = 20000                       # learner updates; or { director = .., dreamerv3 = .. }
//! preset = "tiny"                     # or per agent: { director = "director", dreamerv3 = "medium" }
//! actors = 1                          # optional, 1
//! overrides = []                      # optional: agent-config overrides, every agent;
//!                                     # or by agent: { all = [..], director = [..] }
//! layout = "corridor"                 # optional: a [layouts] name; the task's own if unset
//!
//! [[evaluate]]
//! train = ["box5"]                    # the final checkpoint of each of their jobs
//! suites = ["point_box9", "point_lmaze", "point_smaze"]
//! episodes = 10                       # per suite entry
//! policy = "sample"                   # sample | greedy | sampled_goal_greedy_action
//! seed = 0                            # optional: env seeds seed + episode
//! layout = "corridor"                 # optional: for every suite (navigation suites only)
//!
//! [[finetune]]
//! name = "smaze"
//! train = ["box5"]
//! agents = ["director"]               # optional: default every agent of those entries
//! task = "point_smaze"
//! steps = 5000                        # learner updates after the checkpoint
//! freeze = ["none", "wm", "wm+manager"]   # masks: components joined by '+', or "none"
//! actors = 1                          # optional, 1
//! overrides = ["model_opt.lr=3e-4"]   # optional: as [[train]], fields that keep the networks
//! layout = "corridor"                 # optional, as [[train]]
//! ```
//!
//! A task or suite with a custom layout is shown as `task@name` (`point_smaze@corridor`) in
//! job keys, the plan and the results' tables.
//!
//! Every key is checked (`deny_unknown_fields`); a refusal names the file, the line and the
//! place (`train[0] 'box5'.agents[1]`), and nothing is submitted.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use hrl_agent::{AgentConfig, AgentKind};
use serde::Deserialize;

use crate::catalog::{self, TaskInfo};
use crate::cli::metrics::DEFAULT_SOLVE_WINDOW;
use crate::validate::{MAX_ACTORS, MAX_EVAL_EPISODES};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFile {
    title: String,
    paper: String,
    #[serde(default)]
    smoke: Smoke,
    #[serde(default)]
    metrics: MetricsSettings,
    #[serde(default)]
    train: Vec<RawTrain>,
    #[serde(default)]
    evaluate: Vec<RawEvaluate>,
    #[serde(default)]
    finetune: Vec<RawFinetune>,
    #[serde(default)]
    layouts: BTreeMap<String, String>,
}

/// What `--scale smoke` puts in place of the file's budgets: a run of every job of the file
/// (every agent, task, suite and mask) with a handful of learner updates and one episode per
/// suite entry. Evaluation episodes keep their task's length: neither `EvaluateJob` nor
/// `hrl_envs` has an episode-length setting.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct Smoke {
    /// Learner updates of every Train job and of every FineTune job after its checkpoint.
    pub steps: i64,
    /// Episodes per evaluation suite entry.
    pub episodes: i32,
    /// Seeds per agent and train entry (the first ones: 0, 1, ...).
    pub seeds: u32,
}

impl Default for Smoke {
    fn default() -> Smoke {
        Smoke {
            steps: 4,
            episodes: 1,
            seeds: 1,
        }
    }
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct MetricsSettings {
    /// Training episodes in the moving mean whose crossing of the threshold is the solve
    /// point.
    pub solve_window: usize,
}

impl Default for MetricsSettings {
    fn default() -> MetricsSettings {
        MetricsSettings {
            solve_window: DEFAULT_SOLVE_WINDOW,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTrain {
    name: String,
    agents: Vec<String>,
    seeds: u32,
    task: String,
    steps: toml::Value,
    preset: toml::Value,
    #[serde(default = "one_actor")]
    actors: i32,
    #[serde(default = "no_overrides")]
    overrides: toml::Value,
    #[serde(default)]
    layout: Option<String>,
}

fn no_overrides() -> toml::Value {
    toml::Value::Array(Vec::new())
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawEvaluate {
    train: Vec<String>,
    suites: Vec<String>,
    episodes: i32,
    policy: Policy,
    #[serde(default)]
    seed: u64,
    #[serde(default)]
    layout: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFinetune {
    name: String,
    train: Vec<String>,
    #[serde(default)]
    agents: Vec<String>,
    task: String,
    steps: toml::Value,
    freeze: Vec<String>,
    #[serde(default = "one_actor")]
    actors: i32,
    #[serde(default = "no_overrides")]
    overrides: toml::Value,
    #[serde(default)]
    layout: Option<String>,
}

fn one_actor() -> i32 {
    1
}

/// How an evaluated policy picks (`hrl-eval`'s `policy`).
#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum Policy {
    /// Sample goals and actions.
    Sample,
    /// The mode of both.
    Greedy,
    /// Sample Director's goals, take the worker's mode; the flat agent takes its mode.
    SampledGoalGreedyAction,
}

impl Policy {
    pub fn name(self) -> &'static str {
        match self {
            Policy::Sample => "sample",
            Policy::Greedy => "greedy",
            Policy::SampledGoalGreedyAction => "sampled_goal_greedy_action",
        }
    }
}

/// A freeze mask: component names, none for a fine-tuning that trains everything.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct FreezeMask(pub Vec<String>);

impl std::fmt::Display for FreezeMask {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.0.is_empty() {
            f.write_str("none")
        } else {
            f.write_str(&self.0.join("+"))
        }
    }
}

/// A custom navigation layout of the file's `[layouts]` table.
#[derive(Clone, Debug, PartialEq)]
pub struct NamedLayout {
    /// Its name in `[layouts]`: tasks with it are shown as `task@name`.
    pub name: String,
    /// The grid file, as the experiment file gives it (relative to the file's folder).
    pub path: String,
    /// The grid's text, sent with each job that uses it.
    pub text: String,
}

/// `task` with the custom layout `layout`, if any: `point_smaze@corridor`.
pub fn task_label(task: &TaskInfo, layout: Option<&NamedLayout>) -> String {
    match layout {
        Some(l) => format!("{}@{}", task.name, l.name),
        None => task.name.to_string(),
    }
}

/// A checked experiment file.
#[derive(Clone, Debug, PartialEq)]
pub struct Experiment {
    /// The file's stem: `results/<name>/`.
    pub name: String,
    pub file: PathBuf,
    pub title: String,
    pub paper: String,
    pub smoke: Smoke,
    pub solve_window: usize,
    pub train: Vec<Train>,
    pub evaluate: Vec<Evaluate>,
    pub finetune: Vec<Finetune>,
    /// The `[layouts]` table, by name.
    pub layouts: BTreeMap<String, NamedLayout>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Train {
    pub name: String,
    /// Each agent with its budget in learner updates.
    pub agents: Vec<(AgentKind, i64)>,
    pub seeds: u32,
    pub task: &'static TaskInfo,
    /// Each agent's preset (one name for every agent, or a table by agent).
    pub presets: Vec<(AgentKind, String)>,
    pub actors: i32,
    /// Each agent's agent-config overrides (the file's list for every agent, then its own).
    pub overrides: Vec<(AgentKind, Vec<String>)>,
    /// The task's custom layout.
    pub layout: Option<NamedLayout>,
}

impl Train {
    /// The preset of `agent`'s jobs.
    pub fn preset_of(&self, agent: AgentKind) -> &str {
        self.presets
            .iter()
            .find(|(a, _)| *a == agent)
            .map_or("", |(_, p)| p.as_str())
    }

    /// The agent-config overrides of `agent`'s jobs.
    pub fn overrides_of(&self, agent: AgentKind) -> &[String] {
        self.overrides
            .iter()
            .find(|(a, _)| *a == agent)
            .map_or(&[], |(_, o)| o.as_slice())
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Evaluate {
    /// Its place in the file, `evaluate[0]`.
    pub place: String,
    pub train: Vec<String>,
    pub suites: Vec<&'static TaskInfo>,
    pub episodes: i32,
    pub policy: Policy,
    pub seed: u64,
    /// Every suite's custom layout.
    pub layout: Option<NamedLayout>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Finetune {
    pub name: String,
    pub train: Vec<String>,
    /// Each agent fine-tuned, with its budget in learner updates after the checkpoint.
    pub agents: Vec<(AgentKind, i64)>,
    pub task: &'static TaskInfo,
    pub masks: Vec<FreezeMask>,
    pub actors: i32,
    /// Per agent: overrides of the checkpoint's config (fields that keep its networks).
    pub overrides: Vec<(AgentKind, Vec<String>)>,
    /// The task's custom layout.
    pub layout: Option<NamedLayout>,
}

impl Finetune {
    pub fn overrides_of(&self, agent: AgentKind) -> &[String] {
        self.overrides
            .iter()
            .find(|(a, _)| *a == agent)
            .map_or(&[], |(_, o)| o.as_slice())
    }
}

/// One thing wrong with a file: where, and what.
#[derive(Clone, Debug, PartialEq)]
pub struct Problem {
    /// `line 12: train[1].stepz`, `train[0] 'box5'.agents[1]`.
    pub place: String,
    pub message: String,
}

/// Why a file was refused: every problem found, each with its place.
#[derive(Clone, Debug, PartialEq)]
pub struct FileError {
    pub file: PathBuf,
    pub problems: Vec<Problem>,
}

impl std::fmt::Display for FileError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let file = self.file.display();
        match self.problems.as_slice() {
            [one] => write!(
                f,
                "{file}: {}: {}; nothing submitted",
                one.place, one.message
            ),
            many => {
                write!(f, "{file}: {} problems; nothing submitted", many.len())?;
                for p in many {
                    write!(f, "\n  {}: {}", p.place, p.message)?;
                }
                Ok(())
            }
        }
    }
}

/// Reads and checks the experiment file at `path`.
pub fn load(path: &Path) -> Result<Experiment, FileError> {
    let text = std::fs::read_to_string(path).map_err(|e| FileError {
        file: path.into(),
        problems: vec![Problem {
            place: "file".into(),
            message: format!("cannot read it: {e}"),
        }],
    })?;
    parse(path, &text)
}

/// Checks the experiment `text` (the file at `path`).
pub fn parse(path: &Path, text: &str) -> Result<Experiment, FileError> {
    let refuse = |problems| FileError {
        file: path.into(),
        problems,
    };
    let raw: RawFile = toml::from_str(text).map_err(|e| refuse(vec![toml_problem(text, &e)]))?;
    let name = path
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or_default()
        .to_string();
    let mut check = Checker::default();
    let experiment = check.experiment(name, path, raw);
    if check.problems.is_empty() {
        Ok(experiment)
    } else {
        Err(refuse(check.problems))
    }
}

/// A TOML or schema error as a problem: its line and its table path (`train[1]`) with the
/// key it is about.
fn toml_problem(text: &str, e: &toml::de::Error) -> Problem {
    let Some(span) = e.span() else {
        return Problem {
            place: "file".into(),
            message: e.message().to_string(),
        };
    };
    let start = span.start.min(text.len());
    let line_number = text[..start].matches('\n').count() + 1;
    let mut table = String::new();
    let mut arrays: std::collections::BTreeMap<String, usize> = Default::default();
    let line_start = text[..start].rfind('\n').map_or(0, |i| i + 1);
    for line in text[..line_start].lines() {
        let line = line.trim();
        if let Some(name) = line.strip_prefix("[[").and_then(|l| l.split("]]").next()) {
            let count = arrays.entry(name.trim().to_string()).or_insert(0);
            table = format!("{}[{}]", name.trim(), *count);
            *count += 1;
        } else if let Some(name) = line.strip_prefix('[').and_then(|l| l.split(']').next()) {
            table = name.trim().to_string();
        }
    }
    let line = text[line_start..].lines().next().unwrap_or_default();
    let key = match line.split_once('=') {
        Some((key, _)) if !line.trim_start().starts_with('[') => key.trim(),
        _ => "",
    };
    let place = match (table.is_empty(), key.is_empty()) {
        (true, true) => String::new(),
        (true, false) => key.to_string(),
        (false, true) => table,
        (false, false) => format!("{table}.{key}"),
    };
    Problem {
        place: format!("line {line_number}: {place}")
            .trim_end_matches(": ")
            .into(),
        message: e.message().trim().to_string(),
    }
}

#[derive(Default)]
struct Checker {
    problems: Vec<Problem>,
    /// `[[train]]` entries refused for problems of their own: references to them are not
    /// problems again.
    refused_train: BTreeSet<String>,
    /// The `[layouts]` that could be read.
    layouts: BTreeMap<String, NamedLayout>,
    /// `[layouts]` names refused for problems of their own.
    refused_layouts: BTreeSet<String>,
}

impl Checker {
    fn problem(&mut self, place: impl Into<String>, message: impl Into<String>) {
        self.problems.push(Problem {
            place: place.into(),
            message: message.into(),
        });
    }

    fn experiment(&mut self, name: String, path: &Path, raw: RawFile) -> Experiment {
        if raw.train.is_empty() {
            self.problem(
                "train",
                "no [[train]] entry; an experiment trains at least one",
            );
        }
        if raw.smoke.steps < 1 {
            self.problem("smoke.steps", "must be at least 1 learner update");
        }
        if !(1..=MAX_EVAL_EPISODES).contains(&raw.smoke.episodes) {
            self.problem(
                "smoke.episodes",
                format!("must be between 1 and {MAX_EVAL_EPISODES}"),
            );
        }
        if raw.smoke.seeds == 0 {
            self.problem("smoke.seeds", "0 seeds; must be at least 1");
        }
        if raw.metrics.solve_window == 0 {
            self.problem("metrics.solve_window", "must be at least 1 episode");
        }
        self.read_layouts(path, &raw.layouts);
        let train: Vec<Train> = raw
            .train
            .into_iter()
            .enumerate()
            .filter_map(|(i, t)| self.train(i, t))
            .collect();
        let mut names = BTreeSet::new();
        for (i, t) in train.iter().enumerate() {
            if !names.insert(t.name.clone()) {
                self.problem(
                    format!("train[{i}].name"),
                    format!("'{}' names two [[train]] entries", t.name),
                );
            }
        }
        let evaluate = raw
            .evaluate
            .into_iter()
            .enumerate()
            .filter_map(|(i, e)| self.evaluate(i, e, &train))
            .collect();
        let mut finetune_names = BTreeSet::new();
        let finetune = raw
            .finetune
            .into_iter()
            .enumerate()
            .filter_map(|(i, f)| {
                if !finetune_names.insert(f.name.clone()) {
                    self.problem(
                        format!("finetune[{i}].name"),
                        format!("'{}' names two [[finetune]] entries", f.name),
                    );
                }
                self.finetune(i, f, &train)
            })
            .collect();
        Experiment {
            name,
            file: path.into(),
            title: raw.title,
            paper: raw.paper,
            smoke: raw.smoke,
            solve_window: raw.metrics.solve_window,
            train,
            evaluate,
            finetune,
            layouts: std::mem::take(&mut self.layouts),
        }
    }

    /// Reads each `[layouts]` file, relative to the experiment file's folder. Its grid is
    /// checked where an entry uses it (a maze and a box have different rules).
    fn read_layouts(&mut self, path: &Path, layouts: &BTreeMap<String, String>) {
        let folder = path.parent().unwrap_or(Path::new(""));
        for (name, file) in layouts {
            let place = format!("layouts.{name}");
            if name.is_empty()
                || !name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
            {
                self.problem(
                    place,
                    "a layout name is letters, digits, '_' and '-' (it is shown as task@name)",
                );
                self.refused_layouts.insert(name.clone());
                continue;
            }
            match std::fs::read_to_string(folder.join(file)) {
                Ok(text) => {
                    self.layouts.insert(
                        name.clone(),
                        NamedLayout {
                            name: name.clone(),
                            path: file.clone(),
                            text,
                        },
                    );
                }
                Err(e) => {
                    self.problem(
                        place,
                        format!(
                            "cannot read the layout file {} (relative to the experiment \
                             file's folder): {e}",
                            folder.join(file).display()
                        ),
                    );
                    self.refused_layouts.insert(name.clone());
                }
            }
        }
    }

    /// The layout `name` of an entry at `place` for `tasks`: it must be in `[layouts]`,
    /// and each task must take it (a navigation task whose kind's grid rules it passes).
    fn layout(
        &mut self,
        place: &str,
        name: Option<&str>,
        tasks: &[&'static TaskInfo],
    ) -> Option<NamedLayout> {
        let name = name?;
        let Some(layout) = self.layouts.get(name).cloned() else {
            if !self.refused_layouts.contains(name) {
                let defined: Vec<&str> = self.layouts.keys().map(String::as_str).collect();
                self.problem(
                    format!("{place}.layout"),
                    format!(
                        "no [layouts] entry named '{name}'; defined: {}",
                        if defined.is_empty() {
                            "none".to_string()
                        } else {
                            defined.join(", ")
                        }
                    ),
                );
            }
            return None;
        };
        for task in tasks {
            if let Err(e) = crate::validate::checked_layout("layout", task, Some(&layout.text)) {
                let message = match e {
                    crate::validate::ValidationError::Invalid { message, .. }
                    | crate::validate::ValidationError::NotFound { message, .. } => message,
                };
                self.problem(
                    format!("{place}.layout"),
                    format!("'{name}' ({}): {message}", layout.path),
                );
            }
        }
        Some(layout)
    }

    fn agents(&mut self, place: &str, names: &[String]) -> Vec<AgentKind> {
        let mut kinds = Vec::new();
        for (i, name) in names.iter().enumerate() {
            match catalog::agent_kind(name) {
                Some(kind) if kinds.contains(&kind) => {
                    self.problem(format!("{place}.agents[{i}]"), format!("'{name}' twice"))
                }
                Some(kind) => kinds.push(kind),
                None => self.problem(
                    format!("{place}.agents[{i}]"),
                    format!("unknown agent '{name}'; known: dreamerv3, director"),
                ),
            }
        }
        kinds
    }

    /// `steps`: one count for every agent, or a table of counts by agent name.
    /// `all_known`: every agent name of the entry was known (else a budget key may be meant
    /// for a misspelt one, already a problem).
    fn budget(
        &mut self,
        place: &str,
        steps: &toml::Value,
        agents: &[AgentKind],
        all_known: bool,
    ) -> Vec<i64> {
        let positive = |value: &toml::Value| value.as_integer().filter(|n| *n >= 1);
        self.by_agent(
            &format!("{place}.steps"),
            steps,
            (agents, all_known),
            "budget",
            positive,
            |v| format!("{v} learner updates; must be an integer of at least 1"),
            "learner updates (an integer of at least 1) or a table of them per agent, e.g. \
             { director = 1000, dreamerv3 = 500 }",
        )
    }

    /// `preset`: one name for every agent, or a table of names by agent (every agent of the
    /// entry needs one). The names themselves are checked with the orchestrator's own
    /// checks of each agent's job.
    fn presets(
        &mut self,
        place: &str,
        preset: &toml::Value,
        agents: &[AgentKind],
        all_known: bool,
    ) -> Vec<String> {
        self.by_agent(
            &format!("{place}.preset"),
            preset,
            (agents, all_known),
            "preset",
            |v| v.as_str().map(str::to_string),
            |v| format!("{v}: expected a preset name"),
            "a preset name or a table of them per agent, e.g. \
             { director = \"director\", dreamerv3 = \"medium\" }",
        )
    }

    /// A setting given once for every agent, or as a table by agent name (every agent of the
    /// entry needs one; a key for an agent the entry does not run is a problem when every
    /// agent name was known). `one` reads a value; `bad` says what is wrong with a table's
    /// value, `expected` what the setting takes.
    #[allow(clippy::too_many_arguments)]
    fn by_agent<T: Clone>(
        &mut self,
        place: &str,
        value: &toml::Value,
        (agents, all_known): (&[AgentKind], bool),
        noun: &str,
        one: impl Fn(&toml::Value) -> Option<T>,
        bad: impl Fn(&toml::Value) -> String,
        expected: &str,
    ) -> Vec<T> {
        match value {
            toml::Value::Table(table) => {
                for key in table.keys().filter(|_| all_known) {
                    if !agents.iter().any(|a| a.name() == key) {
                        self.problem(
                            format!("{place}.{key}"),
                            format!(
                                "a {noun} for '{key}', which this entry does not run (agents: {})",
                                agent_list(agents)
                            ),
                        );
                    }
                }
                agents
                    .iter()
                    .filter_map(|agent| match table.get(agent.name()) {
                        Some(v) => match one(v) {
                            Some(x) => Some(x),
                            None => {
                                self.problem(format!("{place}.{}", agent.name()), bad(v));
                                None
                            }
                        },
                        None => {
                            self.problem(place, format!("no {noun} for '{}'", agent.name()));
                            None
                        }
                    })
                    .collect()
            }
            value => match one(value) {
                Some(x) => vec![x; agents.len()],
                None => {
                    self.problem(place, format!("{value}: expected {expected}"));
                    Vec::new()
                }
            },
        }
    }

    /// `overrides`: a list for every agent, or a table with an optional `all` list and a
    /// list per agent name (applied after `all`, so an agent's own value wins).
    fn overrides(
        &mut self,
        place: &str,
        value: &toml::Value,
        agents: &[AgentKind],
        all_known: bool,
    ) -> Vec<(AgentKind, Vec<String>)> {
        let place = format!("{place}.overrides");
        let mut strings = |place: String, value: &toml::Value| -> Vec<String> {
            let list = value.as_array().map(|items| {
                items
                    .iter()
                    .map(|v| v.as_str().map(str::to_string))
                    .collect::<Option<Vec<_>>>()
            });
            match list {
                Some(Some(list)) => list,
                _ => {
                    self.problem(
                        place,
                        format!("{value}: expected a list of \"key=value\" strings"),
                    );
                    Vec::new()
                }
            }
        };
        match value {
            toml::Value::Table(table) => {
                let all = table
                    .get("all")
                    .map(|v| strings(format!("{place}.all"), v))
                    .unwrap_or_default();
                let mut unknown = Vec::new();
                for key in table.keys().filter(|_| all_known) {
                    if key != "all" && !agents.iter().any(|a| a.name() == key) {
                        unknown.push(key.clone());
                    }
                }
                let out = agents
                    .iter()
                    .map(|agent| {
                        let mut list = all.clone();
                        if let Some(own) = table.get(agent.name()) {
                            list.extend(strings(format!("{place}.{}", agent.name()), own));
                        }
                        (*agent, list)
                    })
                    .collect();
                for key in unknown {
                    self.problem(
                        format!("{place}.{key}"),
                        format!(
                            "overrides for '{key}', which this entry does not run (agents: {}; \
                             'all' is every agent)",
                            agent_list(agents)
                        ),
                    );
                }
                out
            }
            value => {
                let list = strings(place, value);
                agents.iter().map(|a| (*a, list.clone())).collect()
            }
        }
    }

    fn trainable_task(&mut self, place: &str, name: &str) -> Option<&'static TaskInfo> {
        match catalog::task(name) {
            Some(task) if task.trainable => Some(task),
            Some(_) => {
                self.problem(
                    place,
                    format!(
                        "'{name}' is an evaluation-only task; tasks with a training \
                         distribution: {}",
                        catalog::trainable_task_names()
                    ),
                );
                None
            }
            None => {
                self.problem(
                    place,
                    format!("unknown task '{name}'; known: {}", catalog::task_names()),
                );
                None
            }
        }
    }

    fn actors(&mut self, place: &str, actors: i32) {
        if !(1..=MAX_ACTORS).contains(&actors) {
            self.problem(
                format!("{place}.actors"),
                format!("{actors} actors; must be between 1 and {MAX_ACTORS}"),
            );
        }
    }

    fn train(&mut self, index: usize, raw: RawTrain) -> Option<Train> {
        let place = format!("train[{index}] '{}'", raw.name);
        let before = self.problems.len();
        if raw.name.is_empty() || raw.name.contains('/') {
            self.problem(
                format!("train[{index}].name"),
                "must be a non-empty name without '/'",
            );
        }
        if raw.agents.is_empty() {
            self.problem(format!("{place}.agents"), "empty; name at least one agent");
        }
        let kinds = self.agents(&place, &raw.agents);
        if raw.seeds == 0 {
            self.problem(format!("{place}.seeds"), "0 seeds; must be at least 1");
        }
        let task = self.trainable_task(&format!("{place}.task"), &raw.task);
        let layout = self.layout(&place, raw.layout.as_deref(), task.as_slice());
        let steps = self.budget(&place, &raw.steps, &kinds, kinds.len() == raw.agents.len());
        self.actors(&place, raw.actors);
        let overrides = self.overrides(
            &place,
            &raw.overrides,
            &kinds,
            kinds.len() == raw.agents.len(),
        );
        let before_presets = self.problems.len();
        let presets = self.presets(&place, &raw.preset, &kinds, kinds.len() == raw.agents.len());
        let presets_named = self.problems.len() == before_presets;
        if let Some(task) = task.filter(|_| presets_named) {
            // The orchestrator's own checks of preset and overrides, for every agent.
            for ((kind, overrides), (_, preset)) in overrides.iter().zip(kinds.iter().zip(&presets))
            {
                let spec = hrl_proto::v1::JobSpec {
                    kind: Some(hrl_proto::v1::job_spec::Kind::Train(
                        hrl_proto::v1::TrainJob {
                            agent: kind.name().into(),
                            task: task.name.into(),
                            preset: preset.clone(),
                            overrides: overrides.clone(),
                            steps: 1,
                            actors: 1,
                            seed: 0,
                            layout: None,
                        },
                    )),
                };
                if let Err(e) = crate::validate::validate(Some(&spec)) {
                    let (field, message) = match &e {
                        crate::validate::ValidationError::Invalid { field, message }
                        | crate::validate::ValidationError::NotFound { field, message } => {
                            (field.trim_start_matches("train."), message)
                        }
                    };
                    self.problem(
                        format!("{place}.{field}"),
                        format!("{}: {message}", kind.name()),
                    );
                    break;
                }
            }
        }
        if self.problems.len() > before {
            self.refused_train.insert(raw.name);
            return None;
        }
        let presets = kinds.iter().copied().zip(presets).collect();
        Some(Train {
            name: raw.name,
            agents: kinds.into_iter().zip(steps).collect(),
            seeds: raw.seeds,
            task: task?,
            presets,
            actors: raw.actors,
            overrides,
            layout,
        })
    }

    /// The train entries `names` refer to; a missing one is a problem at `place.train[i]`.
    fn references<'t>(
        &mut self,
        place: &str,
        names: &[String],
        train: &'t [Train],
    ) -> Vec<&'t Train> {
        if names.is_empty() {
            self.problem(
                format!("{place}.train"),
                "empty; name at least one [[train]] entry",
            );
        }
        let defined: Vec<&str> = train.iter().map(|t| t.name.as_str()).collect();
        names
            .iter()
            .enumerate()
            .filter_map(|(i, name)| match train.iter().find(|t| &t.name == name) {
                Some(t) => Some(t),
                None if self.refused_train.contains(name) => None,
                None => {
                    self.problem(
                        format!("{place}.train[{i}]"),
                        format!(
                            "no [[train]] entry named '{name}'; defined: {}",
                            defined.join(", ")
                        ),
                    );
                    None
                }
            })
            .collect()
    }

    /// A checkpoint of `from` acts on `task` only if their observation and action sizes agree.
    fn same_shapes(&mut self, place: &str, from: &Train, task: &TaskInfo) {
        if (from.task.action_size, from.task.proprio_size) != (task.action_size, task.proprio_size)
        {
            self.problem(
                place,
                format!(
                    "'{}' has {} actions and proprio size {}, but '{}' (trained on {}) has {} and {}",
                    task.name,
                    task.action_size,
                    task.proprio_size,
                    from.name,
                    from.task.name,
                    from.task.action_size,
                    from.task.proprio_size
                ),
            );
        }
    }

    fn evaluate(&mut self, index: usize, raw: RawEvaluate, train: &[Train]) -> Option<Evaluate> {
        let place = format!("evaluate[{index}]");
        let before = self.problems.len();
        let from = self.references(&place, &raw.train, train);
        if raw.suites.is_empty() {
            self.problem(format!("{place}.suites"), "empty; name at least one task");
        }
        let mut suites = Vec::new();
        for (i, name) in raw.suites.iter().enumerate() {
            let suite_place = format!("{place}.suites[{i}]");
            match catalog::task(name) {
                Some(task) => {
                    for t in &from {
                        self.same_shapes(&suite_place, t, task);
                    }
                    suites.push(task);
                }
                None => self.problem(
                    suite_place,
                    format!("unknown task '{name}'; known: {}", catalog::task_names()),
                ),
            }
        }
        let layout = self.layout(&place, raw.layout.as_deref(), &suites);
        if !(1..=MAX_EVAL_EPISODES).contains(&raw.episodes) {
            self.problem(
                format!("{place}.episodes"),
                format!(
                    "{} episodes; must be between 1 and {MAX_EVAL_EPISODES}",
                    raw.episodes
                ),
            );
        }
        (self.problems.len() == before).then_some(Evaluate {
            place,
            train: raw.train,
            suites,
            episodes: raw.episodes,
            policy: raw.policy,
            seed: raw.seed,
            layout,
        })
    }

    fn finetune(&mut self, index: usize, raw: RawFinetune, train: &[Train]) -> Option<Finetune> {
        let place = format!("finetune[{index}] '{}'", raw.name);
        let before = self.problems.len();
        if raw.name.is_empty() || raw.name.contains('/') {
            self.problem(
                format!("finetune[{index}].name"),
                "must be a non-empty name without '/'",
            );
        }
        let from = self.references(&place, &raw.train, train);
        let trained: Vec<AgentKind> = from
            .iter()
            .flat_map(|t| t.agents.iter().map(|(k, _)| *k))
            .fold(Vec::new(), |mut all, k| {
                if !all.contains(&k) {
                    all.push(k);
                }
                all
            });
        let kinds = if raw.agents.is_empty() {
            trained.clone()
        } else {
            let kinds = self.agents(&place, &raw.agents);
            for (i, kind) in kinds.iter().enumerate() {
                for t in &from {
                    if !t.agents.iter().any(|(k, _)| k == kind) {
                        self.problem(
                            format!("{place}.agents[{i}]"),
                            format!(
                                "'{}' is not trained by [[train]] '{}' (agents: {})",
                                kind.name(),
                                t.name,
                                agent_list(&t.agents.iter().map(|(k, _)| *k).collect::<Vec<_>>())
                            ),
                        );
                    }
                }
            }
            kinds
        };
        let task = self.trainable_task(&format!("{place}.task"), &raw.task);
        if let Some(task) = task {
            for t in &from {
                self.same_shapes(&format!("{place}.task"), t, task);
            }
        }
        let layout = self.layout(&place, raw.layout.as_deref(), task.as_slice());
        let all_known = raw.agents.is_empty() || kinds.len() == raw.agents.len();
        let steps = self.budget(&place, &raw.steps, &kinds, all_known);
        self.actors(&place, raw.actors);
        if raw.freeze.is_empty() {
            self.problem(
                format!("{place}.freeze"),
                "empty; list the masks to fine-tune with (\"none\" trains everything)",
            );
        }
        let mut masks: Vec<FreezeMask> = Vec::new();
        for (i, text) in raw.freeze.iter().enumerate() {
            let mask_place = format!("{place}.freeze[{i}]");
            let components: Vec<String> = match text.trim() {
                "none" => Vec::new(),
                text => text.split('+').map(|c| c.trim().to_string()).collect(),
            };
            for component in &components {
                for kind in &kinds {
                    if !kind.components().contains(&component.as_str()) {
                        self.problem(
                            mask_place.clone(),
                            format!(
                                "unknown freeze mask '{text}': a {} agent has no component \
                                 '{component}' (it has: {}; join them with '+', or \"none\")",
                                kind.name(),
                                kind.components().join(", ")
                            ),
                        );
                    }
                }
            }
            let mut sorted = components.clone();
            sorted.sort();
            sorted.dedup();
            if sorted.len() != components.len() {
                self.problem(
                    mask_place.clone(),
                    format!("'{text}' names a component twice"),
                );
            }
            let mask = FreezeMask(components);
            if masks.contains(&mask) {
                self.problem(mask_place, format!("mask '{mask}' twice"));
            } else {
                masks.push(mask);
            }
        }
        let overrides = self.overrides(&place, &raw.overrides, &kinds, all_known);
        // The checkpoints' configs are those of the train entries: each override must keep
        // their networks (the orchestrator's check of a FineTune's overrides).
        for t in &from {
            for (kind, list) in overrides.iter().filter(|(_, l)| !l.is_empty()) {
                let mut base = vec![
                    format!("agent=\"{}\"", kind.name()),
                    format!("action_size={}", t.task.action_size),
                    format!("proprio_size={}", t.task.proprio_size),
                ];
                base.extend(t.overrides_of(*kind).iter().cloned());
                let Ok(config) = AgentConfig::preset(t.preset_of(*kind), &base) else {
                    continue;
                };
                if let Err(e) = config.with_fine_tune_overrides(list) {
                    self.problem(
                        format!("{place}.overrides"),
                        format!("{}: {e}", kind.name()),
                    );
                }
            }
        }
        if self.problems.len() > before {
            return None;
        }
        Some(Finetune {
            name: raw.name,
            train: raw.train,
            agents: kinds.into_iter().zip(steps).collect(),
            task: task?,
            masks,
            actors: raw.actors,
            overrides,
            layout,
        })
    }
}

fn agent_list(agents: &[AgentKind]) -> String {
    agents
        .iter()
        .map(|a| a.name())
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A small valid file: both agents on ant_box5, an evaluation, a fine-tuning.
    pub(crate) const GOOD: &str = r#"title = "t"
paper = "p"

[[train]]
name = "box5"
agents = ["director", "dreamerv3"]
seeds = 2
task = "ant_box5"
steps = { director = 40, dreamerv3 = 20 }
preset = "tiny"

[[evaluate]]
train = ["box5"]
suites = ["ant_box9", "ant_smaze"]
episodes = 3
policy = "sample"

[[finetune]]
name = "smaze"
train = ["box5"]
agents = ["director"]
task = "ant_smaze"
steps = 10
freeze = ["wm+manager", "none"]
"#;

    fn problems(text: &str) -> Vec<Problem> {
        parse(Path::new("experiments/x.toml"), text)
            .expect_err("refused")
            .problems
    }

    /// The one problem of `text`.
    fn problem(text: &str) -> Problem {
        let mut all = problems(text);
        assert_eq!(all.len(), 1, "{all:?}");
        all.remove(0)
    }

    #[test]
    fn a_good_file_is_checked_into_agents_budgets_suites_and_masks() {
        let e = parse(Path::new("experiments/good.toml"), GOOD).unwrap();
        assert_eq!(e.name, "good");
        assert_eq!(
            e.train[0].agents,
            [(AgentKind::Director, 40), (AgentKind::Dreamerv3, 20)]
        );
        assert_eq!(e.train[0].actors, 1);
        let suites: Vec<&str> = e.evaluate[0].suites.iter().map(|s| s.name).collect();
        assert_eq!(suites, ["ant_box9", "ant_smaze"]);
        assert_eq!(e.finetune[0].agents, [(AgentKind::Director, 10)]);
        let masks: Vec<String> = e.finetune[0].masks.iter().map(|m| m.to_string()).collect();
        assert_eq!(masks, ["wm+manager", "none"]);
        assert_eq!(e.smoke, Smoke::default());
        assert_eq!(e.solve_window, DEFAULT_SOLVE_WINDOW);
    }

    #[test]
    fn an_unknown_key_names_its_line_table_and_key() {
        let text = GOOD.replace("seeds = 2", "seeds = 2\nstepz = 3");
        let p = problem(&text);
        assert_eq!(p.place, "line 8: train[0].stepz", "{p:?}");
        assert!(p.message.contains("unknown field `stepz`"), "{p:?}");
        let p = problem(&GOOD.replace("episodes = 3", "episodes = 3\nepisode_length = 10"));
        assert_eq!(p.place, "line 16: evaluate[0].episode_length", "{p:?}");
        let p = problem(&format!("colour = \"red\"\n{GOOD}"));
        assert_eq!(p.place, "line 1: colour", "{p:?}");
        let text = GOOD.replace(
            "[[finetune]]",
            "[smoke]\nsteps = 2\nepisodez = 1\n\n[[finetune]]",
        );
        assert!(problem(&text).place.ends_with(": smoke.episodez"));
    }

    #[test]
    fn an_unknown_agent_task_policy_or_mask_is_named_where_it_is() {
        let p = problem(&GOOD.replace(r#""director", "dreamerv3"]"#, r#""director", "dreamer"]"#));
        assert_eq!(p.place, "train[0] 'box5'.agents[1]");
        assert_eq!(
            p.message,
            "unknown agent 'dreamer'; known: dreamerv3, director"
        );
        let p = problem(&GOOD.replace(r#"task = "ant_box5""#, r#"task = "ant_box6""#));
        assert_eq!(p.place, "train[0] 'box5'.task");
        assert!(
            p.message
                .starts_with("unknown task 'ant_box6'; known: walker_speed"),
            "{p:?}"
        );
        let p = problem(&GOOD.replace(r#"task = "ant_box5""#, r#"task = "ant_lmaze""#));
        assert!(p.message.contains("evaluation-only"), "{p:?}");
        let p = problem(&GOOD.replace(r#""ant_box9", "#, r#""ant_box10", "#));
        assert_eq!(p.place, "evaluate[0].suites[0]");
        let p = problem(&GOOD.replace(r#"policy = "sample""#, r#"policy = "best""#));
        assert!(p.place.ends_with("evaluate[0].policy"), "{p:?}");
        assert!(p.message.contains("unknown variant `best`"), "{p:?}");
        let p = problem(&GOOD.replace(r#""wm+manager""#, r#""wm+critic""#));
        assert_eq!(p.place, "finetune[0] 'smaze'.freeze[0]");
        assert!(
            p.message.starts_with(
                "unknown freeze mask 'wm+critic': a director agent has no component 'critic'"
            ),
            "{p:?}"
        );
        let p = problem(&GOOD.replace(r#""none"]"#, r#""none", "wm+wm"]"#));
        assert_eq!(p.place, "finetune[0] 'smaze'.freeze[2]");
    }

    #[test]
    fn zero_seeds_and_bad_budgets_are_refused() {
        let p = problem(&GOOD.replace("seeds = 2", "seeds = 0"));
        assert_eq!(
            (p.place.as_str(), p.message.as_str()),
            ("train[0] 'box5'.seeds", "0 seeds; must be at least 1")
        );
        let p = problem(&GOOD.replace("director = 40, ", "director = 40, quadruped = 3, "));
        assert_eq!(p.place, "train[0] 'box5'.steps.quadruped");
        let p = problem(&GOOD.replace("steps = 10", "steps = 0"));
        assert_eq!(p.place, "finetune[0] 'smaze'.steps");
        let p = problem(&GOOD.replace("director = 40, ", ""));
        assert_eq!(p.message, "no budget for 'director'");
        let p = problem(&GOOD.replace("[[finetune]]", "[smoke]\nseeds = 0\n\n[[finetune]]"));
        assert_eq!(p.place, "smoke.seeds");
    }

    #[test]
    fn an_evaluation_or_fine_tuning_of_a_train_entry_that_does_not_exist_is_refused() {
        let text = GOOD.replace("train = [\"box5\"]\nsuites", "train = [\"box6\"]\nsuites");
        let p = problem(&text);
        assert_eq!(p.place, "evaluate[0].train[0]");
        assert!(
            p.message.starts_with("no [[train]] entry named 'box6'")
                && p.message.ends_with("defined: box5"),
            "{p:?}"
        );
        let text = GOOD.replace("train = [\"box5\"]\nagents", "train = [\"box9\"]\nagents");
        let p = problem(&text);
        assert_eq!(p.place, "finetune[0] 'smaze'.train[0]");
        // A fine-tuning of an agent its train entry does not train.
        let text = GOOD
            .replace(
                r#"agents = ["director", "dreamerv3"]"#,
                r#"agents = ["dreamerv3"]"#,
            )
            .replace("director = 40, ", "");
        let p = problem(&text);
        assert_eq!(p.place, "finetune[0] 'smaze'.agents[0]");
        assert!(
            p.message.contains("not trained by [[train]] 'box5'"),
            "{p:?}"
        );
    }

    #[test]
    fn a_suite_of_other_shapes_and_every_problem_at_once_are_reported() {
        let p = problem(&GOOD.replace(r#""ant_box9", "#, r#""walker_speed", "#));
        assert_eq!(p.place, "evaluate[0].suites[0]");
        assert!(p.message.contains("'walker_speed' has 6 actions"), "{p:?}");
        let text = GOOD
            .replace("seeds = 2", "seeds = 0")
            .replace(r#"policy = "sample""#, r#"policy = "greedy""#)
            .replace("episodes = 3", "episodes = 0")
            .replace(r#""none"]"#, r#""nope"]"#);
        let places: Vec<String> = problems(&text).into_iter().map(|p| p.place).collect();
        assert_eq!(
            places,
            [
                "train[0] 'box5'.seeds",
                "evaluate[0].episodes",
                "finetune[0] 'smaze'.freeze[1]",
            ],
            "a reference to a refused train entry is not a problem again"
        );
        let e = parse(Path::new("experiments/x.toml"), &text).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("experiments/x.toml: 3 problems; nothing submitted\n  train[0]"),
            "{e}"
        );
        let e = parse(
            Path::new("experiments/x.toml"),
            "title = \"t\"\npaper = \"p\"\n",
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "experiments/x.toml: train: no [[train]] entry; an experiment trains at least one; \
             nothing submitted"
        );
    }

    #[test]
    fn finetune_overrides_must_keep_the_checkpoints_networks() {
        let good = GOOD.replace(
            "freeze = [\"wm+manager\", \"none\"]",
            "freeze = [\"wm+manager\", \"none\"]\noverrides = [\"director.manager_opt.lr=1e-3\"]",
        );
        let e = parse(Path::new("experiments/x.toml"), &good).unwrap();
        assert_eq!(
            e.finetune[0].overrides_of(AgentKind::Director),
            ["director.manager_opt.lr=1e-3"]
        );
        let jobs =
            crate::cli::experiment::plan::plan(&e, crate::cli::experiment::plan::Scale::Real);
        let tuned: Vec<_> = jobs
            .iter()
            .filter(|j| j.kind == crate::cli::experiment::plan::JobKind::Finetune)
            .collect();
        assert!(!tuned.is_empty());
        for job in tuned {
            let Some(hrl_proto::v1::job_spec::Kind::Finetune(spec)) =
                job.spec(Some("/c/step-40.ckpt")).kind
            else {
                panic!("{job:?}")
            };
            assert_eq!(spec.overrides, ["director.manager_opt.lr=1e-3"]);
        }
        let p = problem(&good.replace("director.manager_opt.lr=1e-3", "rssm.deter=128"));
        assert_eq!(p.place, "finetune[0] 'smaze'.overrides");
        assert!(
            p.message
                .starts_with("director: config field 'rssm.deter' cannot change"),
            "{}",
            p.message
        );
    }

    /// A corridor maze: 'G' three cells right of 'P'.
    pub(crate) const CORRIDOR: &str = "11111111\n4......2\n4.P..G.2\n4......2\n33333333\n";

    /// Both agents trained and fine-tuned on point_smaze with the corridor, evaluated on it
    /// and on the task's own S-maze.
    fn with_layouts(dir: &Path, layout_text: &str) -> String {
        std::fs::create_dir_all(dir.join("layouts")).unwrap();
        std::fs::write(dir.join("layouts/corridor.txt"), layout_text).unwrap();
        r#"title = "t"
paper = "p"

[layouts]
corridor = "layouts/corridor.txt"

[[train]]
name = "c"
agents = ["director", "dreamerv3"]
seeds = 1
task = "point_smaze"
layout = "corridor"
steps = 5
preset = "tiny"

[[evaluate]]
train = ["c"]
suites = ["point_smaze", "point_lmaze"]
layout = "corridor"
episodes = 2
policy = "greedy"

[[evaluate]]
train = ["c"]
suites = ["point_smaze"]
episodes = 2
policy = "greedy"

[[finetune]]
name = "f"
train = ["c"]
task = "point_smaze"
layout = "corridor"
steps = 3
freeze = ["wm"]
"#
        .to_string()
    }

    #[test]
    fn a_custom_layout_goes_with_its_jobs_and_shows_as_task_at_name() {
        use crate::cli::experiment::plan::{plan, plan_table, JobKind, Scale};
        use hrl_proto::v1::job_spec::Kind;
        let tmp = tempfile::tempdir().unwrap();
        let file = tmp.path().join("x.toml");
        let e = parse(&file, &with_layouts(tmp.path(), CORRIDOR)).unwrap();
        assert_eq!(e.layouts["corridor"].text, CORRIDOR);
        assert_eq!(e.train[0].layout.as_ref().unwrap().name, "corridor");
        let jobs = plan(&e, Scale::Real);
        let keys: Vec<&str> = jobs.iter().map(|j| j.key.as_str()).collect();
        assert!(
            keys.contains(&"eval/c/director/seed0/point_smaze@corridor/greedy"),
            "{keys:?}"
        );
        assert!(
            keys.contains(&"eval/c/director/seed0/point_lmaze@corridor/greedy"),
            "{keys:?}"
        );
        assert!(
            keys.contains(&"eval/c/director/seed0/point_smaze/greedy"),
            "{keys:?}"
        );
        for job in &jobs {
            let sent = match job.spec(Some("/c/step-5.ckpt")).kind.unwrap() {
                Kind::Train(t) => t.layout,
                Kind::Evaluate(e) => e.layout,
                Kind::Finetune(f) => f.layout,
            };
            let custom = job.key.contains("@corridor") || job.kind != JobKind::Evaluate;
            assert_eq!(sent.as_deref(), custom.then_some(CORRIDOR), "{}", job.key);
            if job.kind == JobKind::Evaluate {
                assert_eq!(
                    job.task_label, "point_smaze@corridor",
                    "the checkpoint's task"
                );
            }
        }
        let table = plan_table(&jobs);
        let train_line = table.lines().nth(1).unwrap();
        assert!(
            train_line.contains(" point_smaze@corridor "),
            "{train_line}"
        );
        let own = table
            .lines()
            .find(|l| l.contains("point_smaze/greedy"))
            .unwrap();
        let suite = own.split_whitespace().nth(6).unwrap();
        assert_eq!(suite, "point_smaze", "{own}");
    }

    #[test]
    fn a_bad_layout_or_a_layout_name_not_defined_is_refused_at_its_place() {
        let tmp = tempfile::tempdir().unwrap();
        let file = tmp.path().join("x.toml");
        let text = with_layouts(tmp.path(), CORRIDOR);
        // A name not in [layouts].
        let e = parse(
            &file,
            &text.replacen("layout = \"corridor\"", "layout = \"corridr\"", 1),
        )
        .unwrap_err();
        assert_eq!(e.problems.len(), 1, "{e}");
        assert_eq!(e.problems[0].place, "train[0] 'c'.layout");
        assert_eq!(
            e.problems[0].message,
            "no [layouts] entry named 'corridr'; defined: corridor"
        );
        // A file that is not there: one problem at the table, none again at its users.
        let e = parse(
            &file,
            &text.replace("layouts/corridor.txt", "layouts/nope.txt"),
        )
        .unwrap_err();
        assert_eq!(e.problems.len(), 1, "{e}");
        assert_eq!(e.problems[0].place, "layouts.corridor");
        assert!(
            e.problems[0]
                .message
                .starts_with("cannot read the layout file"),
            "{e}"
        );
        // A grid with an open outer wall: refused where it is used, naming row and column.
        let open = CORRIDOR.replacen("4.P", "..P", 1);
        let e = parse(&file, &with_layouts(tmp.path(), &open)).unwrap_err();
        let places: Vec<&str> = e.problems.iter().map(|p| p.place.as_str()).collect();
        assert_eq!(
            places,
            [
                "train[0] 'c'.layout",
                "evaluate[0].layout",
                "evaluate[0].layout",
                "finetune[0] 'f'.layout"
            ],
            "{e}"
        );
        assert!(e.problems[0].message.contains("row 2, column 0"), "{e}");
        // A box grid (no 'G') for a maze, and a maze grid for a box.
        let boxed = CORRIDOR.replace('G', ".");
        let e = parse(&file, &with_layouts(tmp.path(), &boxed)).unwrap_err();
        assert!(e.problems[0].message.contains("'G'"), "{e}");
        let speed = with_layouts(tmp.path(), CORRIDOR).replace(
            "suites = [\"point_smaze\", \"point_lmaze\"]",
            "suites = [\"point_box9\"]",
        );
        let e = parse(&file, &speed).unwrap_err();
        assert_eq!(e.problems[0].place, "evaluate[0].layout", "{e}");
        assert!(e.problems[0].message.contains("a box"), "{e}");
        let e = parse(
            &file,
            &text.replace("corridor = \"layouts", "\"cor ridor\" = \"layouts"),
        )
        .unwrap_err();
        assert!(
            e.problems.iter().any(|p| p.place == "layouts.cor ridor"),
            "{e}"
        );
    }

    #[test]
    fn a_preset_may_be_given_per_agent() {
        let per_agent = GOOD.replace(
            r#"preset = "tiny""#,
            r#"preset = { director = "director", dreamerv3 = "tiny" }"#,
        );
        let e = parse(Path::new("experiments/x.toml"), &per_agent).unwrap();
        assert_eq!(e.train[0].preset_of(AgentKind::Director), "director");
        assert_eq!(e.train[0].preset_of(AgentKind::Dreamerv3), "tiny");
        let jobs =
            crate::cli::experiment::plan::plan(&e, crate::cli::experiment::plan::Scale::Real);
        for job in &jobs {
            let expected = match job.agent {
                AgentKind::Director => "director",
                AgentKind::Dreamerv3 => "tiny",
            };
            assert_eq!(job.preset, expected, "{}", job.key);
        }
        for (preset, place, message) in [
            (
                r#"preset = { director = "director" }"#,
                "train[0] 'box5'.preset",
                "no preset for 'dreamerv3'",
            ),
            (
                r#"preset = { director = "director", dreamerv3 = "tiny", quadruped = "tiny" }"#,
                "train[0] 'box5'.preset.quadruped",
                "a preset for 'quadruped', which this entry does not run",
            ),
            (
                r#"preset = { director = 3, dreamerv3 = "tiny" }"#,
                "train[0] 'box5'.preset.director",
                "3: expected a preset name",
            ),
            (
                r#"preset = { director = "huge", dreamerv3 = "tiny" }"#,
                "train[0] 'box5'.preset",
                "director: unknown preset 'huge'",
            ),
        ] {
            let p = problem(&GOOD.replace(r#"preset = "tiny""#, preset));
            assert_eq!(p.place, place, "{preset}: {p:?}");
            assert!(p.message.starts_with(message), "{preset}: {}", p.message);
        }
    }

    #[test]
    fn overrides_are_checked_against_the_preset_for_every_agent() {
        let text = GOOD.replace(
            r#"preset = "tiny""#,
            "preset = \"tiny\"\noverrides = [\"director.goal_horizn=4\"]",
        );
        let p = problem(&text);
        assert_eq!(p.place, "train[0] 'box5'.overrides");
        assert!(p.message.starts_with("director: "), "{p:?}");
        let p = problem(&GOOD.replace(r#"preset = "tiny""#, r#"preset = "huge""#));
        assert_eq!(p.place, "train[0] 'box5'.preset");
    }

    #[test]
    fn overrides_can_be_given_per_agent_after_those_of_every_agent() {
        let text = GOOD.replace(
            r#"preset = "tiny""#,
            "preset = \"tiny\"\noverrides = { all = [\"model_opt.lr=1e-3\"], director = \
             [\"director.manager_opt.lr=1e-3\"] }",
        );
        let e = parse(Path::new("experiments/x.toml"), &text).unwrap();
        let train = &e.train[0];
        assert_eq!(
            train.overrides_of(AgentKind::Director),
            ["model_opt.lr=1e-3", "director.manager_opt.lr=1e-3"]
        );
        assert_eq!(
            train.overrides_of(AgentKind::Dreamerv3),
            ["model_opt.lr=1e-3"]
        );
        let jobs = super::super::plan::plan(&e, super::super::plan::Scale::Real);
        let director = jobs
            .iter()
            .find(|j| j.agent == AgentKind::Director)
            .unwrap();
        assert_eq!(director.overrides.len(), 2);
        // A flat agent's jobs do not get Director's overrides.
        let flat = jobs
            .iter()
            .find(|j| j.agent == AgentKind::Dreamerv3)
            .unwrap();
        assert_eq!(flat.overrides, ["model_opt.lr=1e-3"]);
        // Overrides for an agent the entry does not run, a bad one of one agent, and a
        // non-list are each refused at their place.
        let p = problem(&GOOD.replace(
            r#"preset = "tiny""#,
            "preset = \"tiny\"\noverrides = { dreamer = [\"seed=1\"] }",
        ));
        assert_eq!(p.place, "train[0] 'box5'.overrides.dreamer");
        let p = problem(&GOOD.replace(
            r#"preset = "tiny""#,
            "preset = \"tiny\"\noverrides = { director = [\"director.goal_horizn=4\"] }",
        ));
        assert_eq!(p.place, "train[0] 'box5'.overrides");
        assert!(p.message.starts_with("director: "), "{p:?}");
        let p = problem(&GOOD.replace(
            r#"preset = "tiny""#,
            "preset = \"tiny\"\noverrides = { all = \"seed=1\" }",
        ));
        assert_eq!(p.place, "train[0] 'box5'.overrides.all");
    }
}
