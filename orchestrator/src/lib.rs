//! hrl-orchestrator: the gRPC control plane. It serves `hrl.v1.JobService` (behind a bearer
//! token) and `hrl.v1.Health`, validates every job request, keeps jobs, events, metric rows
//! and evaluation rows in a SQLite store (the source of truth), and starts and supervises
//! each job's processes through a [`Launcher`](launcher::Launcher).
//!
//! Done: Train, FineTune and Evaluate jobs with the local launcher, ScaleJob, the `hrl` CLI
//! ([`cli`]). Not yet: the Kubernetes launcher.

pub mod auth;
pub mod catalog;
pub mod cli;
pub mod config;
pub mod evaluation;
pub mod job_configs;
pub mod launcher;
pub mod service;
pub mod store;
pub mod validate;

pub use config::OrchestratorConfig;
pub use launcher::{Launcher, LocalLauncher};
pub use service::{serve, JobService};
pub use store::Store;
