//! The `hrl-learner` configuration, and the sections an actor's configuration shares with it
//! (which agent, where replay is, where parameters come from).
//!
//! ```toml
//! run_dir = "runs/walker"          # checkpoints/, metrics.jsonl
//! max_updates = 0                  # 0: train until SIGTERM
//! episode_param_bin = 0.5          # episode_return/<param>=<bin> grid width; 0: off
//! prefetch = true                  # read the next batch on its own thread while training
//! torch_threads = 0                # torch intra-op threads; 0: one per core
//!
//! [agent]
//! preset = "tiny"
//! overrides = ["agent=dreamerv3", "seed=1"]
//!
//! [replay]
//! transport = "shm"                # "shm" (same host, iceoryx2) or "grpc"
//! address = "127.0.0.1:50051"      # gRPC address of replay
//! shm_prefix = "hrl/replay"        # replay's [server] shm_prefix
//! table = "train"
//! batch_size = 16
//! seq_len = 64
//! # [replay.tls]                   # optional: TLS to a replay with [server.tls]
//! # ca = "tls/ca.pem"              # the CA that signed replay's certificate
//! # domain = "replay"              # the name it carries, if not the address's host
//!
//! [params]
//! publish_every = 10               # updates between parameter versions
//! grpc_listen = "127.0.0.1:0"      # Params.WatchParams and Health; port 0 picks one
//! shm_service = "hrl/run/params"   # iceoryx2 publish-subscribe service; "" turns it off
//! # [params.tls]                   # optional: TLS for WatchParams (PEM files)
//! # cert = "tls/cert.pem"
//! # key = "tls/key.pem"
//!
//! [checkpoint]
//! every_minutes = 10.0
//! keep = 3
//! ```

use std::path::{Path, PathBuf};

use hrl_agent::{AgentConfig, ConfigError as AgentConfigError};
use serde::{Deserialize, Serialize};
use thiserror::Error;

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
    #[error("[agent]: {0}")]
    Agent(#[from] AgentConfigError),
}

/// Reads the TOML file at `path` and parses it with `parse` (which also checks it): the
/// `load` of every process config.
pub fn read_config<T>(
    path: &Path,
    parse: impl FnOnce(&str) -> Result<T, ConfigError>,
) -> Result<T, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    parse(&text)
}

/// Which agent: a preset plus dotted overrides (`AgentConfig::preset`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AgentSection {
    pub preset: String,
    pub overrides: Vec<String>,
}

impl Default for AgentSection {
    fn default() -> Self {
        Self {
            preset: "tiny".into(),
            overrides: Vec::new(),
        }
    }
}

impl AgentSection {
    pub fn agent_config(&self) -> Result<AgentConfig, ConfigError> {
        Ok(AgentConfig::preset(&self.preset, &self.overrides)?)
    }
}

/// How a process reaches another one: same-host shared memory or gRPC.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Transport {
    Shm,
    Grpc,
}

/// Where replay is and which table to use.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReplaySection {
    pub transport: Transport,
    /// `host:port` of replay's gRPC front end (used when `transport = "grpc"`).
    pub address: String,
    /// Replay's `[server] shm_prefix` (used when `transport = "shm"`).
    pub shm_prefix: String,
    pub table: String,
    /// Sequences per batch and steps per sequence (learner only).
    pub batch_size: usize,
    pub seq_len: usize,
    /// TLS to replay's gRPC (`[replay.tls] ca = "ca.pem"`, optional `domain`;
    /// `hrl_proto::tls`), for a replay whose `[server.tls]` is set; unset: plain HTTP/2.
    pub tls: Option<hrl_proto::tls::ClientTls>,
}

impl Default for ReplaySection {
    fn default() -> Self {
        Self {
            transport: Transport::Shm,
            address: "127.0.0.1:50051".into(),
            shm_prefix: "hrl/replay".into(),
            table: "train".into(),
            batch_size: 16,
            seq_len: 64,
            tls: None,
        }
    }
}

/// How the learner publishes parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ParamsSection {
    /// Updates between two published versions (version 1 is published before training).
    pub publish_every: u64,
    /// `host:port` of the learner's gRPC server (Params and Health); port 0 picks one.
    pub grpc_listen: String,
    /// iceoryx2 publish-subscribe service for same-host actors; empty: none.
    pub shm_service: String,
    /// Whether WatchParams callers must carry a token of this job (`hrl_proto::credential`).
    /// The job key comes from [`ParamsSection::job_key`] or `HRL_JOB_KEY` (the orchestrator
    /// sets it); false serves the weights to anyone who can reach the port, for a learner on a
    /// private machine only. The learner's own calls to replay carry the learner's token
    /// whenever it has the key.
    pub authenticate: bool,
    /// The job key, when the embedding program has it (tests); never in the TOML file.
    #[serde(skip)]
    pub job_key: Option<hrl_proto::credential::JobKey>,
    /// TLS for the gRPC server (`[params.tls] cert = "...", key = "..."`, PEM files;
    /// `hrl_proto::tls`); unset: plain HTTP/2. Actors then need the CA (`[params.tls] ca`).
    pub tls: Option<hrl_proto::tls::ServerTls>,
}

impl Default for ParamsSection {
    fn default() -> Self {
        Self {
            publish_every: 10,
            grpc_listen: "127.0.0.1:0".into(),
            shm_service: "hrl/params".into(),
            authenticate: true,
            job_key: None,
            tls: None,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CheckpointSection {
    /// Minutes between checkpoints (one is also written on SIGTERM and at `max_updates`).
    pub every_minutes: f64,
    /// Checkpoints kept; older ones are deleted.
    pub keep: usize,
}

impl Default for CheckpointSection {
    fn default() -> Self {
        Self {
            every_minutes: 10.0,
            keep: 3,
        }
    }
}

/// The whole `hrl-learner` configuration file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LearnerConfig {
    /// Holds `checkpoints/` and `metrics.jsonl`; created if missing.
    pub run_dir: PathBuf,
    /// Stop (with a final checkpoint) after this many updates in total; 0: never.
    pub max_updates: u64,
    /// Updates between two metrics records.
    pub log_every: u64,
    /// Each metrics record carries the actors' episodes that finished since the last one
    /// (from replay's Episodes); their mean return per task parameter is logged as
    /// `episode_return/<key>=<bin>`, `bin` the parameter rounded to a grid of this width.
    /// 0: no per-parameter returns.
    pub episode_param_bin: f64,
    /// Read the next batch on a thread of its own while the current one trains (false:
    /// read it between updates, on the training thread).
    pub prefetch: bool,
    /// Intra-op threads of torch for training (the actors' and `hrl-eval`'s setting of the
    /// same name is theirs); 0: torch's default, one per core.
    pub torch_threads: usize,
    /// Applied on start (also when resuming); empty: train every component. It replaces
    /// the agent config's own `freeze` (an `[agent]` override of it has no effect).
    pub freeze: Vec<String>,
    /// Start from this checkpoint when `run_dir` holds none (fine-tuning).
    pub init_checkpoint: Option<PathBuf>,
    pub agent: AgentSection,
    pub replay: ReplaySection,
    pub params: ParamsSection,
    pub checkpoint: CheckpointSection,
}

impl Default for LearnerConfig {
    fn default() -> Self {
        Self {
            run_dir: PathBuf::from("run"),
            max_updates: 0,
            log_every: 10,
            episode_param_bin: 0.5,
            prefetch: true,
            torch_threads: 0,
            freeze: Vec::new(),
            init_checkpoint: None,
            agent: AgentSection::default(),
            replay: ReplaySection::default(),
            params: ParamsSection::default(),
            checkpoint: CheckpointSection::default(),
        }
    }
}

impl LearnerConfig {
    pub fn from_toml_str(text: &str) -> Result<LearnerConfig, ConfigError> {
        let config: LearnerConfig =
            toml::from_str(text).map_err(|e| ConfigError::Toml(e.to_string()))?;
        config.validate()?;
        Ok(config)
    }

    pub fn load(path: &Path) -> Result<LearnerConfig, ConfigError> {
        read_config(path, Self::from_toml_str)
    }

    fn validate(&self) -> Result<(), ConfigError> {
        let bad = |field: &str, value: String, reason: &str| {
            Err(ConfigError::BadValue {
                field: field.into(),
                value,
                reason: reason.into(),
            })
        };
        self.agent.agent_config()?;
        if self.replay.batch_size == 0 || self.replay.seq_len == 0 {
            return bad(
                "replay.batch_size x replay.seq_len",
                format!("{} x {}", self.replay.batch_size, self.replay.seq_len),
                "both must be at least 1",
            );
        }
        if self.params.publish_every == 0 {
            return bad("params.publish_every", "0".into(), "must be at least 1");
        }
        if self.log_every == 0 {
            return bad("log_every", "0".into(), "must be at least 1");
        }
        if !(self.episode_param_bin.is_finite() && self.episode_param_bin >= 0.0) {
            return bad(
                "episode_param_bin",
                self.episode_param_bin.to_string(),
                "must be a finite width >= 0 (0 turns per-parameter returns off)",
            );
        }
        let minutes = self.checkpoint.every_minutes;
        if let Err(reason) = hrl_proto::duration::checked_secs(minutes * 60.0, true) {
            return bad(
                "checkpoint.every_minutes",
                minutes.to_string(),
                &format!("{minutes} minutes: {reason}"),
            );
        }
        if self.checkpoint.keep == 0 {
            return bad("checkpoint.keep", "0".into(), "keep at least 1 checkpoint");
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_empty_file_takes_every_default() {
        let config = LearnerConfig::from_toml_str("").unwrap();
        assert_eq!(config, LearnerConfig::default());
        assert_eq!(config.replay.batch_size, 16);
        assert_eq!(config.replay.seq_len, 64);
    }

    #[test]
    fn unknown_fields_and_bad_values_are_errors_that_name_them() {
        let e = LearnerConfig::from_toml_str("[replay]\nbatchsize = 3").unwrap_err();
        assert!(e.to_string().contains("batchsize"), "{e}");
        let e = LearnerConfig::from_toml_str("[params]\npublish_every = 0").unwrap_err();
        assert!(e.to_string().contains("params.publish_every"), "{e}");
        let e = LearnerConfig::from_toml_str("[replay]\ntransport = \"udp\"").unwrap_err();
        assert!(e.to_string().contains("udp"), "{e}");
        let e = LearnerConfig::from_toml_str("[agent]\npreset = \"huge\"").unwrap_err();
        assert!(e.to_string().contains("huge"), "{e}");
    }

    #[test]
    fn a_checkpoint_interval_that_is_no_duration_is_refused() {
        for value in ["inf", "nan", "0.0", "-2.0", "1e308"] {
            let text = format!("[checkpoint]\nevery_minutes = {value}");
            let e = LearnerConfig::from_toml_str(&text).unwrap_err().to_string();
            assert!(
                e.contains("checkpoint.every_minutes") && e.contains("30 days"),
                "{value}: {e}"
            );
        }
    }

    #[test]
    fn the_example_config_in_configs_parses() {
        let text = include_str!("../../configs/local-walker/learner.toml");
        let config = LearnerConfig::from_toml_str(text).unwrap();
        assert_eq!(config.agent.agent_config().unwrap().action_size, 6);
        assert_eq!(config.replay.transport, Transport::Shm);
    }
}
