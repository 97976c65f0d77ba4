//! Zero-shot evaluation (`hrl-eval`): the agent of a checkpoint acts, without learning, on
//! every entry of a task's evaluation suite (`hrl_envs.eval_suite`: the speed grid of a
//! locomotion task, the one layout of a navigation task) for a fixed number of episodes.
//!
//! Episode `e` of every entry runs on an env seeded `seed + e`, in eval mode with the entry's
//! parameters. Envs of several entries share one batched policy call (up to `max_envs` at a
//! time); each env counts its first episode only. Every finished episode becomes one line of
//! `output` (format: `hrl_orchestrator::evaluation`), written to `<output>.partial` and
//! renamed when the whole suite is done, so a results file is never half-written.
//!
//! ```toml
//! checkpoint = "jobs/job-1/learner/checkpoints/step-200.ckpt"
//! output = "jobs/job-2/evaluation.jsonl"
//! suite = "walker_speed"
//! episodes = 1          # per suite entry
//! seed = 0
//! action_repeat = 2     # as in training (DreamerV3 2, Director 1)
//! policy = "sample"     # or "greedy", or "sampled_goal_greedy_action" (Director: sampled
//!                        # manager, worker's mode, as the reference evaluates)
//! max_envs = 16         # envs stepped together (one policy batch)
//! torch_threads = 2
//! layout = """..."""     # optional: a navigation suite's text grid (hrl_envs `layout`)
//! mode = "eval"           # the envs' mode: "eval" (the default; the evaluation reward), or
//!                          # "train" (the training reward, as the agent learnt with it)
//! diagnostics = "jobs/job-2/diagnostics.jsonl"  # optional: the agent's per-step values
//! diagnostic_candidates = 64  # alternatives the agent scores its choice against
//! diagnostic_features = false # also write each step's latent (`deter` then `stoch`) into
//!                             # `diagnostics`, which it needs
//! ```
//!
//! `diagnostics` (Director's goals; the flat agent's only `reward_now`) writes
//! one line per env step of every episode: `{"entry", "episode", "step", "values"}`, where
//! `step` indexes the episode's `top_down.path` (0 = after reset) and `values` are
//! `Agent::diagnostics` of the step (the goal's predicted reward, the best a random goal
//! would get, ...). Diagnostics draw from their own noise stream: the episodes and their
//! results are the same with or without them.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use hrl_agent::{build, read_checkpoint_config, Obs, PolicyMode};
use hrl_learner::ConfigError;
use hrl_replay::Shutdown;
use pyo3::prelude::*;
use serde::{Deserialize, Serialize};
use tracing::info;

use crate::actor_loop::ActorError;
use crate::python::import_hrl_envs;
use crate::{EnvError, EnvSpec, EnvVec, TopDown};

/// `hrl-eval` prints each result line after this prefix on stdout, too.
pub const RESULT_PREFIX: &str = "hrl-eval result ";

/// How the evaluated policy picks, per level (`hrl_agent::PolicyMode`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PolicyChoice {
    /// Sample goals and actions.
    Sample,
    /// The mode of both.
    Greedy,
    /// Sample Director's goals, take the worker's mode (the reference's evaluation); the
    /// flat agent takes its mode.
    SampledGoalGreedyAction,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalConfig {
    pub checkpoint: PathBuf,
    pub output: PathBuf,
    pub suite: String,
    pub episodes: u32,
    pub seed: u64,
    pub action_repeat: u32,
    pub policy: PolicyChoice,
    pub max_envs: usize,
    pub torch_threads: usize,
    /// A navigation suite's layout (a text grid); unset: the task's own.
    pub layout: Option<String>,
    /// The envs' mode: `eval` (the evaluation reward and rules) or `train` (the training
    /// reward, which the world model sees as an input under task conditioning: what a
    /// diagnosis of the trained agent's world model needs).
    pub mode: String,
    /// Where to write the agent's per-step diagnostic values; unset: none are computed.
    pub diagnostics: Option<PathBuf>,
    /// Random alternatives `Agent::diagnostics` compares each choice against.
    pub diagnostic_candidates: usize,
    /// Also write each step's latent (`feat`: the policy state's `deter` then `stoch`), for
    /// probes of what the world model holds.
    pub diagnostic_features: bool,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            checkpoint: PathBuf::new(),
            output: PathBuf::from("evaluation.jsonl"),
            suite: "walker_speed".into(),
            episodes: 1,
            seed: 0,
            action_repeat: 2,
            policy: PolicyChoice::Sample,
            max_envs: 16,
            torch_threads: 2,
            layout: None,
            mode: "eval".into(),
            diagnostics: None,
            diagnostic_candidates: 64,
            diagnostic_features: false,
        }
    }
}

impl EvalConfig {
    pub fn from_toml_str(text: &str) -> Result<EvalConfig, ConfigError> {
        let config: EvalConfig =
            toml::from_str(text).map_err(|e| ConfigError::Toml(e.to_string()))?;
        let bad = |field: &str, value: String, reason: &str| {
            Err(ConfigError::BadValue {
                field: field.into(),
                value,
                reason: reason.into(),
            })
        };
        if config.checkpoint.as_os_str().is_empty() {
            return bad(
                "checkpoint",
                String::new(),
                "missing; the path of a step-N.ckpt",
            );
        }
        for (field, value) in [
            ("episodes", config.episodes as usize),
            ("action_repeat", config.action_repeat as usize),
            ("max_envs", config.max_envs),
            ("torch_threads", config.torch_threads),
            ("diagnostic_candidates", config.diagnostic_candidates),
        ] {
            if value == 0 {
                return bad(field, "0".into(), "must be at least 1");
            }
        }
        if !["eval", "train"].contains(&config.mode.as_str()) {
            return bad("mode", config.mode.clone(), "must be \"eval\" or \"train\"");
        }
        if config.diagnostic_features && config.diagnostics.is_none() {
            return bad(
                "diagnostic_features",
                "true".into(),
                "the latents go into the diagnostics file; set `diagnostics` too",
            );
        }
        Ok(config)
    }

    pub fn load(path: &Path) -> Result<EvalConfig, ConfigError> {
        hrl_learner::read_config(path, Self::from_toml_str)
    }
}

/// The parameter sets of `task`'s evaluation suite, from `hrl_envs.eval_suite`.
pub fn eval_suite(task: &str) -> Result<Vec<BTreeMap<String, f64>>, EnvError> {
    Python::attach(|py| {
        let module = import_hrl_envs(py)?;
        module
            .getattr("eval_suite")
            .and_then(|f| f.call1((task,)))
            .and_then(|suite| suite.extract::<Vec<BTreeMap<String, f64>>>())
            .map_err(|e| EnvError::python(py, "hrl_envs.eval_suite", e))
    })
}

/// One finished evaluation episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeResult {
    pub task: String,
    pub mode: String,
    /// The suite entry's parameters (`v_target` for the speed grids, none for navigation).
    pub params: BTreeMap<String, f64>,
    pub episode: u32,
    /// The task's own metrics (`return`, `mean_reward`, ...) and `length` (agent steps).
    pub metrics: BTreeMap<String, f64>,
    /// Navigation tasks: the episode seen from above (torso path, targets, walls) for
    /// `hrl plot`'s trajectory pictures; absent for the others.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub top_down: Option<TopDown>,
}

#[derive(Clone, Debug)]
pub struct EvalSummary {
    pub entries: usize,
    pub results: Vec<EpisodeResult>,
    pub env_steps: u64,
    pub seconds: f64,
    /// The checkpoint's learner step.
    pub agent_step: u64,
}

/// Env `i` of a wave: which suite entry and episode it runs.
#[derive(Clone, Copy, Debug)]
struct Slot {
    entry: usize,
    episode: u32,
}

/// Each env's latent after a `policy` step: its `deter` then its `stoch`, as the heads read
/// them.
fn latent_features(state: &hrl_agent::PolicyState) -> Result<Vec<Vec<f32>>, ActorError> {
    let part = |name: &str| -> Result<tch::Tensor, ActorError> {
        // Any width: `expect` checks only the env count here.
        let width = state
            .get(name)
            .map_or(0, |t| t.size().get(1).copied().unwrap_or(0));
        let t = state
            .expect(name, &[width])
            .map_err(hrl_agent::AgentError::from)?;
        Ok(t.shallow_clone())
    };
    let feat = tch::Tensor::cat(&[part("deter")?, part("stoch")?], -1).to_device(tch::Device::Cpu);
    let width = feat.size()[1] as usize;
    let flat = Vec::<f32>::try_from(feat.flatten(0, -1)).map_err(hrl_agent::AgentError::from)?;
    Ok(flat.chunks(width).map(<[f32]>::to_vec).collect())
}

/// Runs the whole suite; `ready` is called once the agent is loaded (before envs start).
pub fn run(
    config: &EvalConfig,
    shutdown: &Shutdown,
    ready: impl FnOnce(&str, usize),
) -> Result<EvalSummary, ActorError> {
    let _span = tracing::info_span!("eval", suite = %config.suite).entered();
    tch::set_num_threads(config.torch_threads as i32);
    let mut agent_config = read_checkpoint_config(&config.checkpoint)?;
    // Acting runs on the CPU whatever device the learner trained on.
    agent_config.device = "cpu".into();
    let mut agent = build(agent_config.clone())?;
    agent.load(&config.checkpoint)?;
    let suite = eval_suite(&config.suite)?;
    ready(agent_config.agent.name(), suite.len());
    info!(
        checkpoint = %config.checkpoint.display(),
        step = agent.step(),
        entries = suite.len(),
        episodes = config.episodes,
        "evaluating"
    );
    let mode = match config.policy {
        PolicyChoice::Sample => PolicyMode::Sample,
        PolicyChoice::Greedy => PolicyMode::Greedy,
        PolicyChoice::SampledGoalGreedyAction => PolicyMode::SampledGoalGreedyAction,
    };
    let slots: Vec<Slot> = (0..suite.len())
        .flat_map(|entry| (0..config.episodes).map(move |episode| Slot { entry, episode }))
        .collect();
    let mut diagnostics = match &config.diagnostics {
        Some(path) => Some(std::io::BufWriter::new(
            std::fs::File::create(path).map_err(|source| ActorError::Io {
                what: "creating",
                path: path.clone(),
                source,
            })?,
        )),
        None => None,
    };
    let started = Instant::now();
    let mut results = Vec::with_capacity(slots.len());
    let mut env_steps = 0u64;
    let waves: Vec<&[Slot]> = slots.chunks(config.max_envs).collect();
    for (wave_index, wave) in waves.iter().enumerate() {
        // Consecutive slots of one entry share an EnvVec (their seeds are consecutive).
        let mut groups: Vec<(usize, u32, usize)> = Vec::new(); // (entry, first episode, count)
        for slot in wave.iter() {
            match groups.last_mut() {
                Some((entry, _, count)) if *entry == slot.entry => *count += 1,
                _ => groups.push((slot.entry, slot.episode, 1)),
            }
        }
        let mut envs = Vec::with_capacity(groups.len());
        for &(entry, first, count) in &groups {
            let spec = EnvSpec {
                name: config.suite.clone(),
                mode: config.mode.clone(),
                seed: config.seed + u64::from(first),
                action_repeat: config.action_repeat,
                params: suite[entry].clone(),
                layout: config.layout.clone(),
            };
            let vec = EnvVec::new(&spec, count)?;
            for (field, configured, actual) in [
                ("action_size", agent_config.action_size, vec.action_size()),
                (
                    "proprio_size",
                    agent_config.proprio_size,
                    vec.proprio_size(),
                ),
            ] {
                if configured != actual {
                    return Err(ActorError::Shape {
                        field,
                        configured,
                        actual,
                        task: spec.name.clone(),
                    });
                }
            }
            envs.push(vec);
        }
        let n = wave.len();
        let a = agent_config.action_size;
        let length = envs[0].episode_length();
        let mut state = agent.initial_state(n);
        let mut finished = vec![false; n];
        let mut step_in_episode = vec![0u64; n];
        for vec in envs.iter_mut() {
            vec.reset()?;
        }
        let mut step = 0usize;
        while finished.iter().any(|f| !f) {
            if shutdown.is_triggered() {
                return Err(ActorError::Interrupted);
            }
            let mut obs = Obs {
                n,
                image: Vec::new(),
                proprio: Vec::new(),
                reward: Vec::new(),
                is_first: Vec::new(),
            };
            let mut row = 0;
            for vec in &envs {
                let buffers = vec.buffers();
                obs.image.extend_from_slice(&buffers.image);
                obs.proprio.extend_from_slice(&buffers.proprio);
                obs.reward.extend_from_slice(&buffers.reward);
                obs.is_first.extend_from_slice(&buffers.is_first);
                for i in 0..vec.num_envs() {
                    if buffers.is_first[i] == 0 {
                        step_in_episode[row] += 1;
                    }
                    if !finished[row] && buffers.is_last[i] == 1 {
                        finished[row] = true;
                        let slot = wave[row];
                        let mut metrics = buffers.metrics[i].clone();
                        metrics.insert("length".into(), step_in_episode[row] as f64);
                        results.push(EpisodeResult {
                            task: config.suite.clone(),
                            mode: config.mode.clone(),
                            // The suite entry's parameters, not the env's: a navigation
                            // task's sampled target would make every episode its own row.
                            params: suite[slot.entry].clone(),
                            episode: slot.episode,
                            metrics,
                            top_down: buffers.top_down[i].clone(),
                        });
                    }
                    row += 1;
                }
            }
            if finished.iter().all(|f| *f) {
                break;
            }
            let actions = agent.policy(&obs, &mut state, mode)?;
            if let (Some(out), Some(path)) = (diagnostics.as_mut(), config.diagnostics.as_ref()) {
                let rows = agent.diagnostics(&state, config.diagnostic_candidates)?;
                let features = if config.diagnostic_features {
                    Some(latent_features(&state)?)
                } else {
                    None
                };
                for (row, values) in rows.into_iter().enumerate() {
                    if finished[row] {
                        continue;
                    }
                    let mut line = serde_json::json!({
                        "entry": wave[row].entry,
                        "episode": wave[row].episode,
                        "step": step_in_episode[row],
                        "values": values,
                    });
                    if let Some(f) = &features {
                        line["feat"] = serde_json::json!(f[row]);
                    }
                    writeln!(out, "{line}").map_err(|source| ActorError::Io {
                        what: "writing",
                        path: path.clone(),
                        source,
                    })?;
                }
            }
            let mut offset = 0;
            for vec in envs.iter_mut() {
                let k = vec.num_envs();
                vec.step(&actions[offset * a..(offset + k) * a])?;
                offset += k;
                env_steps += (k as u64) * u64::from(config.action_repeat);
            }
            step += 1;
            if step % 100 == 0 {
                info!(
                    wave = wave_index + 1,
                    waves = waves.len(),
                    step,
                    of = length,
                    "evaluation progress"
                );
            }
        }
    }
    // Suite order, then episode (waves finish in any order).
    results.sort_by(|x, y| {
        let values = |r: &EpisodeResult| r.params.values().copied().collect::<Vec<f64>>();
        values(x)
            .partial_cmp(&values(y))
            .unwrap_or(std::cmp::Ordering::Equal)
            .then(x.episode.cmp(&y.episode))
    });
    if let (Some(mut out), Some(path)) = (diagnostics, config.diagnostics.as_ref()) {
        out.flush().map_err(|source| ActorError::Io {
            what: "writing",
            path: path.clone(),
            source,
        })?;
    }
    write_results(&config.output, &results)?;
    Ok(EvalSummary {
        entries: suite.len(),
        results,
        env_steps,
        seconds: started.elapsed().as_secs_f64(),
        agent_step: agent.step(),
    })
}

/// Writes `results` to `<path>.partial`, syncs it and renames it to `path`.
fn write_results(path: &Path, results: &[EpisodeResult]) -> Result<(), ActorError> {
    let io = |what, path: &Path| {
        let path = path.to_path_buf();
        move |source| ActorError::Io { what, path, source }
    };
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(io("creating", parent))?;
    }
    let partial = path.with_extension("jsonl.partial");
    let mut file = std::fs::File::create(&partial).map_err(io("creating", &partial))?;
    for result in results {
        let line = serde_json::to_string(result).expect("finite numbers and string keys");
        writeln!(file, "{line}").map_err(io("writing", &partial))?;
    }
    file.sync_all().map_err(io("syncing", &partial))?;
    std::fs::rename(&partial, path).map_err(io("renaming", &partial))?;
    Ok(())
}

/// A table of the mean of each metric per suite entry (rows) for a person to read.
pub fn summary_table(results: &[EpisodeResult]) -> String {
    let metrics: Vec<String> = {
        let mut names: Vec<String> = results
            .iter()
            .flat_map(|r| r.metrics.keys().cloned())
            .collect();
        names.sort();
        names.dedup();
        names
    };
    let mut entries: Vec<(String, Vec<&EpisodeResult>)> = Vec::new();
    for result in results {
        let label = if result.params.is_empty() {
            result.task.clone()
        } else {
            result
                .params
                .iter()
                .map(|(k, v)| format!("{k}={v}"))
                .collect::<Vec<_>>()
                .join(" ")
        };
        match entries.iter_mut().find(|(l, _)| *l == label) {
            Some((_, group)) => group.push(result),
            None => entries.push((label, vec![result])),
        }
    }
    let width = entries
        .iter()
        .map(|(l, _)| l.len())
        .max()
        .unwrap_or(5)
        .max(5);
    let mut out = format!("{:<width$} {:>8}", "entry", "episodes");
    for metric in &metrics {
        out.push_str(&format!(" {:>w$}", metric, w = metric.len().max(10)));
    }
    out.push('\n');
    for (label, group) in &entries {
        out.push_str(&format!("{label:<width$} {:>8}", group.len()));
        for metric in &metrics {
            let values: Vec<f64> = group
                .iter()
                .filter_map(|r| r.metrics.get(metric).copied())
                .collect();
            let mean = values.iter().sum::<f64>() / values.len().max(1) as f64;
            out.push_str(&format!(" {:>w$.3}", mean, w = metric.len().max(10)));
        }
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn config_defaults_and_errors_name_the_field() {
        let config = EvalConfig::from_toml_str("checkpoint = \"a/step-3.ckpt\"").unwrap();
        assert_eq!((config.episodes, config.max_envs), (1, 16));
        assert_eq!(config.policy, PolicyChoice::Sample);
        let e = EvalConfig::from_toml_str("suite = \"walker_speed\"").unwrap_err();
        assert!(e.to_string().contains("checkpoint"), "{e}");
        let e = EvalConfig::from_toml_str("checkpoint = \"c\"\nepisodes = 0").unwrap_err();
        assert!(e.to_string().contains("episodes"), "{e}");
        let e = EvalConfig::from_toml_str("checkpoint = \"c\"\npolicy = \"best\"").unwrap_err();
        assert!(e.to_string().contains("policy"), "{e}");
        assert_eq!(
            (config.diagnostics.clone(), config.diagnostic_candidates),
            (None, 64)
        );
        let e =
            EvalConfig::from_toml_str("checkpoint = \"c\"\ndiagnostic_candidates = 0").unwrap_err();
        assert!(e.to_string().contains("diagnostic_candidates"), "{e}");
        assert_eq!(config.mode, "eval");
        assert!(!config.diagnostic_features);
        let e = EvalConfig::from_toml_str("checkpoint = \"c\"\nmode = \"test\"").unwrap_err();
        assert!(e.to_string().contains("mode"), "{e}");
        // Latents without a file to write them to would be dropped without a word.
        let e = EvalConfig::from_toml_str("checkpoint = \"c\"\ndiagnostic_features = true")
            .unwrap_err();
        assert!(e.to_string().contains("set `diagnostics` too"), "{e}");
        let ok = EvalConfig::from_toml_str(
            "checkpoint = \"c\"\ndiagnostic_features = true\ndiagnostics = \"d.jsonl\"",
        )
        .unwrap();
        assert!(ok.diagnostic_features);
    }

    #[test]
    fn the_walker_suite_is_the_speed_grid() {
        let suite = eval_suite("walker_speed").unwrap();
        let speeds: Vec<f64> = suite.iter().map(|p| p["v_target"]).collect();
        assert_eq!(speeds, (0..=8).map(f64::from).collect::<Vec<_>>());
        let e = eval_suite("walker_sped").unwrap_err();
        assert!(e.to_string().contains("walker_sped"), "{e}");
    }

    #[test]
    fn the_summary_table_has_one_row_per_entry_with_means() {
        let result = |v: f64, episode: u32, ret: f64| EpisodeResult {
            task: "walker_speed".into(),
            mode: "eval".into(),
            params: [("v_target".to_string(), v)].into(),
            episode,
            metrics: [("return".to_string(), ret)].into(),
            top_down: None,
        };
        let table = summary_table(&[
            result(0.0, 0, 1.0),
            result(0.0, 1, 3.0),
            result(1.0, 0, 5.0),
        ]);
        let lines: Vec<&str> = table.lines().collect();
        assert_eq!(lines.len(), 3, "{table}");
        assert!(
            lines[1].starts_with("v_target=0") && lines[1].ends_with("2.000"),
            "{table}"
        );
        assert!(
            lines[2].starts_with("v_target=1") && lines[2].ends_with("5.000"),
            "{table}"
        );
    }
}
