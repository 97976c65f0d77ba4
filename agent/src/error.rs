//! The typed errors of this crate. Every message names the input that was wrong and, where
//! there is one, the fix. An error returned by a method that takes `&mut self` means the
//! agent was not changed.

use std::path::PathBuf;

/// A configuration (preset, TOML text, override or freeze mask) that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("unknown preset '{name}'; known presets: {}", known.join(", "))]
    UnknownPreset { name: String, known: Vec<String> },
    #[error("unknown config field '{field}'; known fields here: {}", known.join(", "))]
    UnknownField { field: String, known: Vec<String> },
    #[error("config field '{field}' is a table; set one of its fields instead ({})", known.join(", "))]
    NotALeaf { field: String, known: Vec<String> },
    #[error("config field '{field}' is a value, not a table")]
    NotATable { field: String },
    #[error("override '{text}' is not of the form 'dotted.name=value'")]
    BadOverride { text: String },
    #[error("config TOML does not parse or has a value of the wrong type: {message}")]
    Toml { message: String },
    #[error("config field '{field}' = {value} is invalid: {reason}")]
    BadValue {
        field: &'static str,
        value: String,
        reason: String,
    },
    #[error(
        "config field '{field}' cannot change when training goes on from a checkpoint: it \
         shapes the networks or the state the checkpoint holds; fields that may change: {}",
        allowed.join(", ")
    )]
    NotFineTunable {
        field: String,
        allowed: Vec<&'static str>,
    },
    #[error("unknown component '{name}' in freeze mask; a {agent} agent has: {}", allowed.join(", "))]
    UnknownComponent {
        name: String,
        agent: &'static str,
        allowed: Vec<&'static str>,
    },
}

/// A batch (or an observation for acting) whose contents do not fit its declared shape or
/// the agent's config. `field` is the struct field, so the producer knows what to fix.
#[derive(Debug, thiserror::Error)]
pub enum BatchError {
    #[error("batch field '{field}' has {actual} values; expected {expected} ({layout})")]
    Length {
        field: &'static str,
        expected: usize,
        actual: usize,
        layout: String,
    },
    #[error("batch field '{field}' is {actual} but the agent was configured with {expected}")]
    Size {
        field: &'static str,
        expected: usize,
        actual: usize,
    },
    #[error("batch field '{field}' holds a non-finite value ({value}) at flat index {index}")]
    NonFinite {
        field: &'static str,
        index: usize,
        value: f32,
    },
    #[error("batch field '{field}' must hold only 0 or 1; found {value} at flat index {index}")]
    NotBinary {
        field: &'static str,
        index: usize,
        value: u8,
    },
    #[error("batch dimension '{field}' is 0; a batch needs at least one sequence of one step")]
    Empty { field: &'static str },
    #[error("batch sequences have {steps} steps; {why} needs more than {needed}")]
    TooShort {
        steps: usize,
        needed: usize,
        why: &'static str,
    },
    #[error("policy state lacks tensor '{name}' or has the wrong shape: expected {expected:?}, found {found:?}; build it with Agent::initial_state")]
    PolicyState {
        name: String,
        expected: Vec<i64>,
        found: Option<Vec<i64>>,
    },
}

/// A checkpoint or parameter blob that cannot be loaded into this agent.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("cannot {action} '{}': {source}", path.display())]
    Io {
        action: &'static str,
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("'{what}' is truncated or corrupt: {reason}")]
    Corrupt { what: String, reason: String },
    #[error("'{what}' is not an hrl-agent {expected} (format '{found}')")]
    WrongFormat {
        what: String,
        expected: &'static str,
        found: String,
    },
    #[error("'{what}' holds a '{found}' agent; this agent is '{expected}'")]
    AgentKind {
        what: String,
        expected: String,
        found: String,
    },
    #[error("'{what}': tensor '{tensor}' has shape {found:?} there but {expected:?} in this agent (another preset or config?)")]
    Shape {
        what: String,
        tensor: String,
        expected: Vec<i64>,
        found: Vec<i64>,
    },
    #[error("'{what}' lacks tensor '{tensor}' (another agent kind or config?)")]
    MissingTensor { what: String, tensor: String },
    #[error(
        "'{what}' has tensor '{tensor}' that this agent does not (another agent kind or config?)"
    )]
    UnexpectedTensor { what: String, tensor: String },
    #[error("'{what}': metadata '{key}' is missing or malformed")]
    Metadata { what: String, key: &'static str },
}

/// Any failure of an agent operation.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Batch(#[from] BatchError),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error("torch: {0}")]
    Torch(#[from] tch::TchError),
}
