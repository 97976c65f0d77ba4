//! hrl-orchestrator: the gRPC control plane. It serves `hrl.v1.JobService` (behind a bearer
//! token) and `hrl.v1.Health`, validates every job request, keeps jobs, events, metric rows
//! and evaluation rows in a SQLite store (the source of truth), and starts and supervises
//! each job's processes through a [`Launcher`](launcher::Launcher).
//!
//! Launchers: [`LocalLauncher`] (processes on this host) and [`KubernetesLauncher`]
//! (`launcher = "kubernetes"`: per job a ConfigMap of process configs, a replay StatefulSet
//! with a log volume, a learner Job, an actor Deployment with `replicas = actors`, Services,
//! or an evaluator Job, created with kube-rs from `deploy/k8s/job-templates/`; the pods talk
//! gRPC through the Services). The Kubernetes launcher is tested against a mock API server
//! on 127.0.0.1, never against a real cluster here.
//!
//! Done: Train, FineTune and Evaluate jobs with both launchers, ScaleJob, the `hrl` CLI
//! ([`cli`]), and resuming on start the jobs a killed orchestrator left unfinished
//! ([`resume`]).

pub mod auth;
pub mod catalog;
pub mod cli;
pub mod config;
pub mod data_dir;
pub mod evaluation;
pub mod job_configs;
pub mod launcher;
pub mod layout;
pub mod resume;
pub mod service;
pub mod store;
pub mod validate;

pub use config::OrchestratorConfig;
pub use launcher::{KubernetesLauncher, Launcher, LocalLauncher};
pub use service::{serve, JobService};
pub use store::Store;
