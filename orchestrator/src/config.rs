//! The `hrl-orchestrator` configuration.
//!
//! ```toml
//! listen = "127.0.0.1:50070"        # JobService and Health; port 0 picks a free one
//! data_dir = "hrl-data"             # orchestrator.sqlite and jobs/<id>/
//! token = ""                        # bearer token; empty: the HRL_TOKEN environment variable
//!
//! [local]                           # the local launcher
//! bin_dir = ""                      # hrl-replay, hrl-learner, hrl-actor; empty: next to this binary
//! restart_limit = 3                 # restarts of one crashed process before the job fails
//! restart_backoff_secs = 1.0        # first restart delay; doubles with every restart
//! start_timeout_secs = 300.0        # a process that has not said "listening" by then crashed
//! stop_timeout_secs = 60.0          # SIGTERM, then SIGKILL after this long
//!
//! [run]                             # the data-plane shape of every job's processes
//! batch_size = 16                   # B
//! seq_len = 64                      # T
//! chunk_steps = 64                  # C
//! samples_per_insert = 512.0        # the train ratio
//! tolerance = 16384.0
//! min_size = 4096
//! max_steps = 1000000               # replay capacity in steps
//! envs_per_actor = 1
//! publish_every = 10
//! log_every = 1
//! checkpoint_every_minutes = 10.0
//! ```

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The environment variable that holds the bearer token when the config does not.
pub const TOKEN_ENV: &str = "HRL_TOKEN";

#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("cannot read the config {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("invalid config: {0}")]
    Toml(String),
    #[error("{field} = {value}: {reason}")]
    BadValue {
        field: String,
        value: String,
        reason: String,
    },
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OrchestratorConfig {
    pub listen: String,
    pub data_dir: PathBuf,
    /// Bearer token every JobService call must carry; empty: read `HRL_TOKEN`.
    pub token: String,
    pub local: LocalConfig,
    pub run: RunShape,
}

impl Default for OrchestratorConfig {
    fn default() -> Self {
        Self {
            listen: "127.0.0.1:50070".into(),
            data_dir: PathBuf::from("hrl-data"),
            token: String::new(),
            local: LocalConfig::default(),
            run: RunShape::default(),
        }
    }
}

/// Settings of the local launcher.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LocalConfig {
    /// Where `hrl-replay`, `hrl-learner` and `hrl-actor` are; empty: the directory of the
    /// running orchestrator executable.
    pub bin_dir: PathBuf,
    pub restart_limit: u32,
    pub restart_backoff_secs: f64,
    pub start_timeout_secs: f64,
    pub stop_timeout_secs: f64,
}

impl Default for LocalConfig {
    fn default() -> Self {
        Self {
            bin_dir: PathBuf::new(),
            restart_limit: 3,
            restart_backoff_secs: 1.0,
            start_timeout_secs: 300.0,
            stop_timeout_secs: 60.0,
        }
    }
}

/// The data-plane shape every job's replay, learner and actors are configured with.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunShape {
    pub batch_size: usize,
    pub seq_len: usize,
    pub chunk_steps: usize,
    pub samples_per_insert: f64,
    pub tolerance: f64,
    pub min_size: u64,
    pub max_steps: u64,
    pub envs_per_actor: usize,
    pub publish_every: u64,
    pub log_every: u64,
    pub checkpoint_every_minutes: f64,
}

impl Default for RunShape {
    fn default() -> Self {
        Self {
            batch_size: 16,
            seq_len: 64,
            chunk_steps: 64,
            samples_per_insert: 512.0,
            tolerance: 16384.0,
            min_size: 4096,
            max_steps: 1_000_000,
            envs_per_actor: 1,
            publish_every: 10,
            log_every: 1,
            checkpoint_every_minutes: 10.0,
        }
    }
}

impl OrchestratorConfig {
    pub fn from_toml_str(text: &str) -> Result<OrchestratorConfig, ConfigError> {
        let config: OrchestratorConfig =
            toml::from_str(text).map_err(|e| ConfigError::Toml(e.to_string()))?;
        config.validate()?;
        Ok(config)
    }

    pub fn load(path: &Path) -> Result<OrchestratorConfig, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text)
    }

    /// The token from the config, else from `HRL_TOKEN`; neither is an error (the service
    /// never runs open).
    pub fn resolve_token(&self) -> Result<String, ConfigError> {
        if !self.token.is_empty() {
            return Ok(self.token.clone());
        }
        match std::env::var(TOKEN_ENV) {
            Ok(token) if !token.is_empty() => Ok(token),
            _ => Err(ConfigError::BadValue {
                field: "token".into(),
                value: "\"\"".into(),
                reason: format!("set token in the config or the {TOKEN_ENV} environment variable"),
            }),
        }
    }

    fn validate(&self) -> Result<(), ConfigError> {
        let bad = |field: &str, value: String, reason: &str| {
            Err(ConfigError::BadValue {
                field: field.into(),
                value,
                reason: reason.into(),
            })
        };
        if self.listen.parse::<std::net::SocketAddr>().is_err() {
            return bad(
                "listen",
                self.listen.clone(),
                "must be host:port, e.g. 127.0.0.1:50070",
            );
        }
        let run = &self.run;
        for (field, value) in [
            ("run.batch_size", run.batch_size),
            ("run.seq_len", run.seq_len),
            ("run.chunk_steps", run.chunk_steps),
            ("run.envs_per_actor", run.envs_per_actor),
        ] {
            if value == 0 {
                return bad(field, "0".into(), "must be at least 1");
            }
        }
        if run.publish_every == 0 || run.log_every == 0 {
            return bad(
                "run.publish_every / run.log_every",
                "0".into(),
                "must be at least 1",
            );
        }
        if !(run.samples_per_insert > 0.0) {
            return bad(
                "run.samples_per_insert",
                run.samples_per_insert.to_string(),
                "must be positive",
            );
        }
        if !(self.local.restart_backoff_secs >= 0.0) {
            return bad(
                "local.restart_backoff_secs",
                self.local.restart_backoff_secs.to_string(),
                "must be zero or positive",
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_empty_file_takes_every_default_and_unknown_fields_are_named() {
        assert_eq!(
            OrchestratorConfig::from_toml_str("").unwrap(),
            OrchestratorConfig::default()
        );
        let e = OrchestratorConfig::from_toml_str("[local]\nrestart_limt = 2").unwrap_err();
        assert!(e.to_string().contains("restart_limt"), "{e}");
        let e = OrchestratorConfig::from_toml_str("[run]\nseq_len = 0").unwrap_err();
        assert!(e.to_string().contains("run.seq_len"), "{e}");
    }
}
