//! The `hrl-replay` service configuration: [`ReplayConfig`] (tables and log) plus a
//! `[server]` section for the front ends.
//!
//! Why this exists: one TOML file configures the whole process, and the library core's
//! [`ReplayConfig`] stays the one place its own defaults live; this file adds only the
//! network and shared-memory settings, with their defaults written once here.
//!
//! ```toml
//! [server]
//! grpc_listen = "127.0.0.1:50051"   # port 0 picks a free port (printed on start)
//! shm_enabled = true                 # iceoryx2 front end for same-host actors and learners
//! shm_prefix = "hrl/replay"          # iceoryx2 service names start with this
//! shm_max_actors = 32                # same-host chunk senders at once
//! shm_max_learners = 2               # same-host batch readers at once
//! max_message_bytes = 67108864       # largest gRPC message (a 16 x 64 batch is ~13 MB)
//! drain_timeout_secs = 10.0          # graceful shutdown gives in-flight streams this long
//! max_insert_streams = 64            # gRPC Insert streams open at once; past it RESOURCE_EXHAUSTED
//! max_sample_streams = 16            # gRPC Sample streams open at once; past it RESOURCE_EXHAUSTED
//! max_read_ahead_bytes = 268435456   # chunk bytes read off all Insert streams, not yet stored
//! max_blocking_threads = 160         # tokio's blocking pool (the binary's runtime)
//! authenticate = true                # job tokens on every call but Health (HRL_JOB_KEY)
//!
//! [server.tls]                       # optional: TLS for the gRPC front end (PEM files);
//! cert = "tls/cert.pem"              # clients then set [replay.tls] ca
//! key = "tls/key.pem"
//!
//! [log]
//! dir = "replay-log"
//!
//! [tables.train]
//! samples_per_insert = 512.0
//! ```

use std::path::Path;
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::config::{ConfigError, ReplayConfig};

/// The `[server]` section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServerConfig {
    /// `host:port` the gRPC services (Replay, Health) listen on; port 0 picks a free one.
    pub grpc_listen: String,
    /// Whether to serve same-host actors and learners over iceoryx2 shared memory.
    pub shm_enabled: bool,
    /// Prefix of the iceoryx2 service names (`<prefix>/<table>/insert`, `.../sample`).
    /// Two replay processes on one host need different prefixes.
    pub shm_prefix: String,
    /// Same-host chunk senders (actors) that may be connected at once.
    pub shm_max_actors: usize,
    /// Same-host batch readers (learners) that may be connected at once.
    pub shm_max_learners: usize,
    /// Largest gRPC message, in bytes, either way.
    pub max_message_bytes: usize,
    /// How long graceful shutdown waits for in-flight streams before it closes them.
    pub drain_timeout_secs: f64,
    /// gRPC Insert streams open at once; one more is refused with RESOURCE_EXHAUSTED.
    pub max_insert_streams: usize,
    /// gRPC Sample streams open at once; one more is refused with RESOURCE_EXHAUSTED.
    pub max_sample_streams: usize,
    /// Chunk bytes read off all Insert streams together and not yet stored. A stream whose
    /// next chunk does not fit waits (and stops reading, so HTTP/2 flow control holds its
    /// sender back); at least `max_message_bytes`, so any one chunk fits.
    pub max_read_ahead_bytes: usize,
    /// Threads of the binary's blocking pool, where every call into the library core runs.
    /// A stream uses at most one at a time, so this must be at least both stream caps plus
    /// 8 spare for Stats and LastSequence: waiting streams can never take them all.
    pub max_blocking_threads: usize,
    /// Whether every gRPC call but Health must carry a token of this job
    /// (`hrl_proto::credential`): Insert and LastSequence an actor's, Sample and Episodes the
    /// learner's, Stats either. The job key comes from [`ServerConfig::job_key`] or the
    /// `HRL_JOB_KEY` environment variable (the orchestrator sets it); false lets anyone who
    /// can reach the port in, for a replay on a private machine only.
    pub authenticate: bool,
    /// The job key, when the embedding program has it (tests); never read from or written to
    /// the TOML file.
    #[serde(skip)]
    pub job_key: Option<hrl_proto::credential::JobKey>,
    /// TLS for the gRPC front end (`[server.tls] cert = "...", key = "..."`, PEM files;
    /// `hrl_proto::tls`); unset: plain HTTP/2. Clients then need the CA (`tls_ca`).
    pub tls: Option<hrl_proto::tls::ServerTls>,
}

/// Blocking threads kept for calls other than the streams' (Stats, LastSequence).
pub const SPARE_BLOCKING_THREADS: usize = 8;

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            grpc_listen: "127.0.0.1:50051".into(),
            shm_enabled: true,
            shm_prefix: "hrl/replay".into(),
            shm_max_actors: 32,
            shm_max_learners: 2,
            max_message_bytes: 64 << 20,
            drain_timeout_secs: 10.0,
            max_insert_streams: 64,
            max_sample_streams: 16,
            max_read_ahead_bytes: 256 << 20,
            max_blocking_threads: 160,
            authenticate: true,
            job_key: None,
            tls: None,
        }
    }
}

impl ServerConfig {
    pub fn drain_timeout(&self) -> Duration {
        Duration::from_secs_f64(self.drain_timeout_secs)
    }

    /// The check every gRPC method runs: with `authenticate`, the job key from
    /// [`ServerConfig::job_key`] or `HRL_JOB_KEY`, and an error naming both when neither has
    /// one.
    pub fn gate(&self) -> Result<hrl_proto::credential::Gate, String> {
        use hrl_proto::credential::{Gate, JobKey, KEY_ENV};
        if !self.authenticate {
            return Ok(Gate::new(None, "replay"));
        }
        let key = match &self.job_key {
            Some(key) => key.clone(),
            None => JobKey::from_env()?.ok_or_else(|| {
                format!(
                    "[server] authenticate = true but {KEY_ENV} is not set: start replay with the \
                     job's key in {KEY_ENV} (the orchestrator does; `hrl credentials` makes one \
                     for a hand-started run), or set [server] authenticate = false on a private \
                     machine"
                )
            })?,
        };
        Ok(Gate::new(Some(key), "replay"))
    }
}

/// The whole `hrl-replay` configuration file.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct ServiceConfig {
    pub replay: ReplayConfig,
    pub server: ServerConfig,
}

impl ServiceConfig {
    /// Parses and validates TOML: `[server]` here, everything else by [`ReplayConfig`]
    /// (unknown fields are refused in both). Missing fields take their defaults.
    pub fn from_toml_str(text: &str) -> Result<ServiceConfig, ConfigError> {
        let toml_error = |e: toml::de::Error| ConfigError::Toml {
            message: e.to_string(),
        };
        let mut document: toml::Table = toml::from_str(text).map_err(toml_error)?;
        let server = match document.remove("server") {
            None => ServerConfig::default(),
            Some(section) => {
                section
                    .try_into()
                    .map_err(|e: toml::de::Error| ConfigError::Toml {
                        message: format!("[server]: {e}"),
                    })?
            }
        };
        let replay: ReplayConfig = toml::Value::Table(document)
            .try_into()
            .map_err(toml_error)?;
        replay.validate()?;
        let config = ServiceConfig { replay, server };
        config.validate_server()?;
        Ok(config)
    }

    pub fn load(path: &Path) -> Result<ServiceConfig, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text)
    }

    fn validate_server(&self) -> Result<(), ConfigError> {
        let s = &self.server;
        let bad = |field: &str, value: String, reason: &str| {
            Err(ConfigError::BadValue {
                field: format!("server.{field}"),
                value,
                reason: reason.into(),
            })
        };
        if s.grpc_listen.parse::<std::net::SocketAddr>().is_err() {
            return bad(
                "grpc_listen",
                s.grpc_listen.clone(),
                "must be an IP address and port, e.g. \"127.0.0.1:50051\" or \"0.0.0.0:0\"",
            );
        }
        if s.shm_prefix.is_empty() || s.shm_prefix.len() > 128 {
            return bad(
                "shm_prefix",
                s.shm_prefix.clone(),
                "must be 1 to 128 characters, e.g. \"hrl/replay\"",
            );
        }
        if s.shm_max_actors == 0 {
            return bad("shm_max_actors", "0".into(), "must be at least 1");
        }
        if s.shm_max_learners == 0 {
            return bad("shm_max_learners", "0".into(), "must be at least 1");
        }
        if s.max_message_bytes < 1 << 20 {
            return bad(
                "max_message_bytes",
                s.max_message_bytes.to_string(),
                "must be at least 1048576 (a chunk is ~800 kB)",
            );
        }
        if let Err(reason) = hrl_proto::duration::checked_secs(s.drain_timeout_secs, false) {
            return bad(
                "drain_timeout_secs",
                s.drain_timeout_secs.to_string(),
                &reason,
            );
        }
        if s.max_message_bytes > u32::MAX as usize {
            return bad(
                "max_message_bytes",
                s.max_message_bytes.to_string(),
                "must be below 4 GiB",
            );
        }
        for (field, value) in [
            ("max_insert_streams", s.max_insert_streams),
            ("max_sample_streams", s.max_sample_streams),
        ] {
            if value == 0 || value > 100_000 {
                return bad(field, value.to_string(), "must be 1 to 100000");
            }
        }
        if s.max_read_ahead_bytes < s.max_message_bytes || s.max_read_ahead_bytes > 1 << 40 {
            return bad(
                "max_read_ahead_bytes",
                s.max_read_ahead_bytes.to_string(),
                &format!(
                    "must be at least max_message_bytes ({}), so that any one chunk fits, and at most 1 TiB",
                    s.max_message_bytes
                ),
            );
        }
        // An Insert stream holds up to two threads (a chunk's insert, the wait for the fsync of
        // the one before it), a Sample stream one.
        let needed = 2 * s.max_insert_streams + s.max_sample_streams + SPARE_BLOCKING_THREADS;
        if s.max_blocking_threads < needed || s.max_blocking_threads > 100_000 {
            return bad(
                "max_blocking_threads",
                s.max_blocking_threads.to_string(),
                &format!(
                    "must be at least 2 x max_insert_streams + max_sample_streams + \
                     {SPARE_BLOCKING_THREADS} ({needed}), so that streams waiting on the rate \
                     limiter or an fsync never take every thread, and at most 100000"
                ),
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_toml_is_both_defaults() {
        let config = ServiceConfig::from_toml_str("").unwrap();
        assert_eq!(config, ServiceConfig::default());
        assert_eq!(config.replay, ReplayConfig::default());
        assert_eq!(config.server.grpc_listen, "127.0.0.1:50051");
    }

    #[test]
    fn server_and_replay_sections_parse_side_by_side() {
        let config = ServiceConfig::from_toml_str(
            "[server]\ngrpc_listen = \"127.0.0.1:0\"\nshm_prefix = \"t/1\"\n\
             [log]\ndir = \"/tmp/x\"\n[tables.walker]\nmin_size = 10\n",
        )
        .unwrap();
        assert_eq!(config.server.grpc_listen, "127.0.0.1:0");
        assert_eq!(config.server.shm_prefix, "t/1");
        assert!(config.server.shm_enabled);
        assert_eq!(config.replay.log.dir, Path::new("/tmp/x"));
        assert_eq!(config.replay.tables["walker"].min_size, 10);
    }

    #[test]
    fn a_drain_timeout_that_is_no_duration_is_refused() {
        for value in ["inf", "nan", "-1.0", "1e308"] {
            let text = format!("[server]\ndrain_timeout_secs = {value}\n[tables.train]\n");
            let e = ServiceConfig::from_toml_str(&text).unwrap_err().to_string();
            assert!(
                e.contains("server.drain_timeout_secs") && e.contains("30 days"),
                "{value}: {e}"
            );
        }
    }

    #[test]
    fn unknown_fields_in_either_part_are_refused_by_name() {
        let err = ServiceConfig::from_toml_str("[server]\ngrpc_port = 5\n").unwrap_err();
        assert!(err.to_string().contains("grpc_port"), "{err}");
        let err = ServiceConfig::from_toml_str("[tables.train]\nmax_step = 5\n").unwrap_err();
        assert!(err.to_string().contains("max_step"), "{err}");
    }

    #[test]
    fn bad_server_values_name_the_field() {
        for (text, field) in [
            (
                "[server]\ngrpc_listen = \"localhost\"\n",
                "server.grpc_listen",
            ),
            ("[server]\nshm_max_actors = 0\n", "server.shm_max_actors"),
            (
                "[server]\nmax_message_bytes = 10\n",
                "server.max_message_bytes",
            ),
            (
                "[tables.train]\nmin_size = 2000000\n",
                "tables.train.min_size",
            ),
            (
                "[server]\nmax_insert_streams = 0\n",
                "server.max_insert_streams",
            ),
            (
                "[server]\nmax_sample_streams = 0\n",
                "server.max_sample_streams",
            ),
            (
                "[server]\nmax_read_ahead_bytes = 1048576\n",
                "server.max_read_ahead_bytes",
            ),
            (
                "[server]\nmax_insert_streams = 500\n",
                "server.max_blocking_threads",
            ),
            (
                "[server]\nmax_blocking_threads = 80\n",
                "server.max_blocking_threads",
            ),
            // Enough for one thread per stream (64 + 16 + 8), not for an Insert stream's two.
            (
                "[server]\nmax_blocking_threads = 100\n",
                "server.max_blocking_threads",
            ),
        ] {
            let err = ServiceConfig::from_toml_str(text).unwrap_err();
            assert!(err.to_string().contains(field), "{text}: {err}");
        }
    }

    #[test]
    fn the_example_config_in_configs_parses() {
        let text = include_str!("../../../configs/local-walker/replay.toml");
        let config = ServiceConfig::from_toml_str(text).unwrap();
        assert_eq!(config.server.grpc_listen, "127.0.0.1:50051");
        assert_eq!(config.replay.tables["train"].samples_per_insert, 32.0);
    }
}
