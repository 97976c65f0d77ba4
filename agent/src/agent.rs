//! The one interface the learner and actors use: `Agent`, held as `Box<dyn Agent>` and built
//! by `build` from a config, so that no caller branches on the agent kind.

use std::collections::BTreeMap;
use std::path::Path;

use tch::Tensor;

use crate::batch::{Batch, Obs};
use crate::config::{AgentConfig, AgentKind};
use crate::director::Director;
use crate::dreamer::DreamerV3;
use crate::error::{AgentError, BatchError};
use crate::metrics::Metrics;

/// How `Agent::policy` picks actions, per level of the policy: the goal (Director's
/// manager picks a skill, which its goal autoencoder turns into a goal) and the action (the
/// flat actor, or Director's worker). The flat agent has the action level only.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PolicyMode {
    /// Sample both levels (training data).
    Sample,
    /// The mode of both levels.
    Greedy,
    /// Sample the goal, take the action's mode: Director's evaluation policy in the
    /// reference (`danijar/director`, `eval` policy), where a greedy manager's argmax flips
    /// with small logit changes. The flat agent takes its action's mode, as `Greedy`.
    SampledGoalGreedyAction,
}

impl PolicyMode {
    /// Whether the goal level samples.
    pub fn samples_goal(self) -> bool {
        matches!(
            self,
            PolicyMode::Sample | PolicyMode::SampledGoalGreedyAction
        )
    }

    /// Whether the action level samples.
    pub fn samples_action(self) -> bool {
        self == PolicyMode::Sample
    }
}

/// Per-environment recurrent state of acting: named tensors whose first axis is the env
/// (the flat agent: `deter`, `stoch`, `action`; Director adds its goal and the step within
/// the goal block). Built by `Agent::initial_state`; `policy` updates it in place.
pub struct PolicyState {
    n: usize,
    tensors: Vec<(String, Tensor)>,
}

impl PolicyState {
    pub fn new(n: usize) -> PolicyState {
        PolicyState {
            n,
            tensors: Vec::new(),
        }
    }

    /// Number of environments.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Sets (or adds) the tensor `name`.
    pub fn set(&mut self, name: &str, tensor: Tensor) {
        match self.tensors.iter_mut().find(|(n, _)| n == name) {
            Some((_, slot)) => *slot = tensor,
            None => self.tensors.push((name.to_string(), tensor)),
        }
    }

    pub fn get(&self, name: &str) -> Option<&Tensor> {
        self.tensors.iter().find(|(n, _)| n == name).map(|(_, t)| t)
    }

    /// An error unless this state is for `n` environments (`obs.n`).
    pub fn expect_envs(&self, n: usize) -> Result<(), BatchError> {
        if self.n == n {
            Ok(())
        } else {
            Err(BatchError::Size {
                field: "policy state n",
                expected: n,
                actual: self.n,
            })
        }
    }

    /// The tensor `name`, which must have shape `[n, rest..]`.
    pub fn expect(&self, name: &str, rest: &[i64]) -> Result<&Tensor, BatchError> {
        let mut expected = vec![self.n as i64];
        expected.extend_from_slice(rest);
        match self.get(name) {
            Some(t) if t.size() == expected => Ok(t),
            other => Err(BatchError::PolicyState {
                name: name.to_string(),
                expected,
                found: other.map(Tensor::size),
            }),
        }
    }

    pub fn names(&self) -> Vec<&str> {
        self.tensors.iter().map(|(n, _)| n.as_str()).collect()
    }
}

/// A trainable agent. Every method that takes `&mut self` leaves the agent unchanged when it
/// returns an error.
pub trait Agent: Send {
    /// One update of every component that is not frozen, on a batch of sequences.
    /// Frozen components get no gradient and no update; with every policy component frozen
    /// (e.g. `actor` and `critic` of the flat agent) this is a world-model-only update.
    fn train(&mut self, batch: &Batch) -> Result<Metrics, AgentError>;

    /// Policy state for `n` environments; their first observation must have `is_first = 1`.
    fn initial_state(&self, n: usize) -> PolicyState;

    /// Actions `[N, A]` (row-major, in [-1, 1]) for one step of N environments; resets the
    /// state of environments whose `is_first` is set and advances `state`.
    fn policy(
        &self,
        obs: &Obs,
        state: &mut PolicyState,
        mode: PolicyMode,
    ) -> Result<Vec<f32>, AgentError>;

    /// Writes a checkpoint: weights, optimizer state, counters, config and RNG state.
    fn save(&self, path: &Path) -> Result<(), AgentError>;

    /// Restores a checkpoint written by `save` of an agent with the same kind and shapes.
    /// Weights, optimizer state, counters and RNG state are restored; the config stays this
    /// agent's (read the stored one with `read_checkpoint_config`).
    fn load(&mut self, path: &Path) -> Result<(), AgentError>;

    /// The weights actors need, as a safetensors blob.
    fn params(&self) -> Result<Vec<u8>, AgentError>;

    /// Replaces the acting weights by a blob from `params` of a same-shaped agent.
    fn load_params(&mut self, blob: &[u8]) -> Result<(), AgentError>;

    /// Values that explain each env's last `policy` step, for diagnosis (`hrl-eval`'s
    /// `diagnostics` file): one map per env of `state`, computed from the state `policy`
    /// left, with `candidates` random alternatives where the agent compares its choice
    /// against some. Agents with nothing to explain return no maps (the default); both
    /// agents here give at least `reward_now`, the reward head's prediction for the state.
    fn diagnostics(
        &self,
        _state: &PolicyState,
        _candidates: usize,
    ) -> Result<Vec<BTreeMap<String, f64>>, AgentError> {
        Ok(Vec::new())
    }

    fn config(&self) -> &AgentConfig;

    /// Updates done (restored by `load`).
    fn step(&self) -> u64;

    /// Replaces the freeze mask by exactly these components (see `FreezeMask`).
    fn set_freeze_mask(&mut self, components: &[&str]) -> Result<(), AgentError>;

    /// The means of the scalars of the updates since the metrics were last read (`train`
    /// reads them every `metrics_every` updates); empty when there are none. For a run that
    /// ends between two reads: the learner calls it after its last update.
    fn close_metric_window(&mut self) -> Metrics;
}

/// Builds the agent a config names (validating the config first).
pub fn build(config: AgentConfig) -> Result<Box<dyn Agent>, AgentError> {
    match config.agent {
        AgentKind::Dreamerv3 => Ok(Box::new(DreamerV3::new(config)?)),
        AgentKind::Director => Ok(Box::new(Director::new(config)?)),
    }
}

/// What a checkpoint's header says: the agent config and the learner step it was saved at.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckpointHeader {
    pub config: AgentConfig,
    pub step: u64,
}

/// The config and step of a checkpoint file, read from its header alone: the tensors are
/// not read (a checkpoint of a large model is gigabytes), only the header's offsets are
/// checked against the file's length. Loading the file checks the rest (shapes, checksum).
pub fn read_checkpoint_header(path: &Path) -> Result<CheckpointHeader, AgentError> {
    let metadata = crate::checkpoint::read_header_metadata(path)?;
    let step = metadata.get("step").and_then(|s| s.parse().ok()).ok_or(
        crate::error::CheckpointError::Metadata {
            what: path.display().to_string(),
            key: "step",
        },
    )?;
    Ok(CheckpointHeader {
        config: config_in(path, &metadata)?,
        step,
    })
}

/// The config stored in a checkpoint, to rebuild the agent that wrote it (from the header
/// alone, as [`read_checkpoint_header`]).
pub fn read_checkpoint_config(path: &Path) -> Result<AgentConfig, AgentError> {
    let metadata = crate::checkpoint::read_header_metadata(path)?;
    config_in(path, &metadata)
}

fn config_in(
    path: &Path,
    metadata: &std::collections::HashMap<String, String>,
) -> Result<AgentConfig, AgentError> {
    let text = metadata
        .get("config")
        .ok_or(crate::error::CheckpointError::Metadata {
            what: path.display().to_string(),
            key: "config",
        })?;
    Ok(AgentConfig::from_toml_str(text)?)
}
