//! hrl-agent: the world model shared by both agents, the flat DreamerV3 actor-critic and the
//! hierarchical Director agent, as pure computation on tch tensors.
//!
//! This crate never does I/O beyond reading and writing checkpoint files, never opens a
//! socket and never starts a process.
//!
//! Entry points: `AgentConfig::preset` (presets + dotted overrides), `build` (a
//! `Box<dyn Agent>` of the configured kind), the `Agent` trait (train, act, checkpoint,
//! parameter blobs, freeze masks), and for agents built on the shared world model:
//! `WorldModel` with its verbs `observe`, `imagine` and `loss`, plus the pieces the flat
//! agent is made of (`nets`, `params`, `optim`, `returns`, `twohot`, `categorical`,
//! `checkpoint`, `noise`). See README.md for the data convention and the benchmark.

pub mod actor_critic;
pub mod agent;
pub mod batch;
pub mod categorical;
pub mod checkpoint;
pub mod config;
pub mod director;
pub mod dreamer;
pub mod error;
pub mod freeze;
pub mod fused;
pub mod host;
pub mod metrics;
pub mod nets;
pub mod noise;
pub mod optim;
pub mod params;
pub mod returns;
pub mod rssm;
pub mod twohot;
pub mod world_model;

pub use agent::{
    build, read_checkpoint_config, read_checkpoint_header, Agent, CheckpointHeader, PolicyMode,
    PolicyState,
};
pub use batch::{Batch, BatchTensors, Obs, IMAGE_CHANNELS, IMAGE_SIZE};
pub use config::{
    AgentConfig, AgentKind, DirectorConfig, Precision, TaskConditioning, FINE_TUNABLE,
    MAX_ACTION_REPEAT,
};
pub use director::Director;
pub use dreamer::DreamerV3;
pub use error::{AgentError, BatchError, CheckpointError, ConfigError};
pub use freeze::FreezeMask;
pub use metrics::Metrics;
pub use rssm::Latent;
pub use world_model::{Trajectory, WorldModel, WorldModelLoss};
