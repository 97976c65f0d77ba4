//! hrl-learner: samples batches from replay, trains an `hrl-agent` agent with its freeze
//! mask, publishes versioned parameters to actors, checkpoints and resumes, reports metrics.
//!
//! Entry points: [`LearnerConfig`] (the TOML file), [`Learner`] (start = build or resume,
//! serve params; run = the training loop), [`params_bus`] (the params channel both learner and
//! actors use: iceoryx2 on one host, gRPC `WatchParams` across hosts).

pub mod checkpoints;
pub mod config;
pub mod learner;
pub mod metrics_log;
pub mod params_bus;
pub mod prefetch;
pub mod tensorboard;

pub use checkpoints::CheckpointDir;
pub use config::{
    read_config, AgentSection, CheckpointSection, ConfigError, LearnerConfig, ParamsSection,
    ReplaySection, Transport,
};
pub use learner::{Learner, LearnerError, LearnerSummary};
pub use metrics_log::MetricsLog;
pub use params_bus::{
    GrpcParamsSource, ParamsError, ParamsPublisher, ParamsSource, ParamsUpdate, ShmParamsSource,
};
