//! The `hrl` command-line client: a thin gRPC client of `hrl.v1.JobService` (plus `hrl up`,
//! which runs a local orchestrator in the foreground). One concept a file:
//!
//! - [`args`]: the command line (clap), and how flags fall back to `HRL_ADDRESS`/`HRL_TOKEN`;
//! - [`client`]: connecting with the bearer token, and the errors every command shares;
//! - [`commands`]: one function per subcommand;
//! - [`experiment`]: `hrl experiment plan|run`, the study's items as files of jobs;
//! - [`metrics`]: the study's metrics (success counts, steps to first reach, solve points);
//! - [`up`]: `hrl up`, a local `hrl-orchestrator` with embedded defaults;
//! - [`progress`]: the progress bar / progress lines of a followed job;
//! - [`table`]: evaluation rows as tables (text, CSV, JSON) and the job list;
//! - [`plot`]: PNG charts (learning curves, return vs target speed).
//!
//! Exit codes: 0 success; 1 a followed job ended other than SUCCEEDED; 2 an error (a gRPC
//! status, a connection failure, bad input).

pub mod args;
pub mod client;
pub mod commands;
pub mod experiment;
pub mod metrics;
pub mod plot;
pub mod progress;
pub mod table;
pub mod up;

pub use args::Cli;
pub use client::CliError;
pub use commands::run;
