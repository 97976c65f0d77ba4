//! The `hrl-actor` configuration.
//!
//! ```toml
//! actor_id = 1                       # unique per actor of a run; keys its sequence numbers;
//!                                    # 0: replay assigns one (gRPC transport only)
//! run_dir = "runs/walker/actor-1"    # episodes.jsonl
//! chunk_steps = 64                   # C
//! max_env_steps = 0                  # env steps over all envs, then flush and exit; 0: never
//! health_listen = "127.0.0.1:0"      # hrl.v1.Health over gRPC
//! torch_threads = 1                  # intra-op threads of policy inference
//!
//! [envs]
//! task = "walker_speed"
//! count = 2
//! mode = "train"
//! seed = 1                           # env i gets seed + i (+ 1000 x actor_id)
//! action_repeat = 2
//! layout = """..."""                   # optional: a navigation task's text grid
//!
//! [agent]                            # the learner's [agent] section
//! preset = "tiny"
//! overrides = ["action_size=6"]
//!
//! [replay]                           # the learner's [replay] section (table, transport)
//! transport = "shm"
//!
//! [params]
//! transport = "shm"                  # "shm": the learner's iceoryx2 service; "grpc": WatchParams
//! shm_service = "hrl/params"
//! address = "127.0.0.1:50061"        # the learner's gRPC address
//! # tls = { ca = "tls/ca.pem" }      # optional: TLS to a learner with [params.tls]
//! # ([replay.tls] likewise for a replay with [server.tls])
//! ```

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use hrl_learner::{AgentSection, ConfigError, ReplaySection, Transport};
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EnvsSection {
    pub task: String,
    pub count: usize,
    pub mode: String,
    pub seed: u64,
    pub action_repeat: u32,
    /// Fixed task parameters (e.g. `v_target` for an evaluation env); empty: the task's
    /// training distribution.
    pub params: BTreeMap<String, f64>,
    /// A navigation task's layout (a text grid, `hrl_envs` `layout` parameter); unset: the
    /// task's own.
    pub layout: Option<String>,
}

impl Default for EnvsSection {
    fn default() -> Self {
        Self {
            task: "walker_speed".into(),
            count: 1,
            mode: "train".into(),
            seed: 0,
            action_repeat: 2,
            params: BTreeMap::new(),
            layout: None,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ParamsSubscription {
    pub transport: Transport,
    /// The learner's iceoryx2 params service (`transport = "shm"`).
    pub shm_service: String,
    /// The learner's gRPC address (`transport = "grpc"`).
    pub address: String,
    /// TLS to the learner (`[params.tls] ca = "ca.pem"`, `hrl_proto::tls`), for a learner
    /// whose `[params.tls]` is set; unset: plain HTTP/2.
    pub tls: Option<hrl_proto::tls::ClientTls>,
}

impl Default for ParamsSubscription {
    fn default() -> Self {
        Self {
            transport: Transport::Shm,
            shm_service: "hrl/params".into(),
            address: "127.0.0.1:50061".into(),
            tls: None,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActorConfig {
    pub actor_id: u64,
    pub run_dir: PathBuf,
    pub chunk_steps: usize,
    pub max_env_steps: u64,
    pub health_listen: String,
    /// Intra-op threads for policy inference. One: a batch of a few envs is too small to
    /// split, and several actors (plus the learner) share the host's cores.
    pub torch_threads: usize,
    /// How long shutdown waits for replay to acknowledge the buffered chunks.
    pub flush_timeout_secs: f64,
    pub envs: EnvsSection,
    pub agent: AgentSection,
    pub replay: ReplaySection,
    pub params: ParamsSubscription,
}

impl Default for ActorConfig {
    fn default() -> Self {
        Self {
            actor_id: 0,
            run_dir: PathBuf::from("actor"),
            chunk_steps: 64,
            max_env_steps: 0,
            health_listen: "127.0.0.1:0".into(),
            torch_threads: 1,
            flush_timeout_secs: 10.0,
            envs: EnvsSection::default(),
            agent: AgentSection::default(),
            replay: ReplaySection::default(),
            params: ParamsSubscription::default(),
        }
    }
}

impl ActorConfig {
    pub fn from_toml_str(text: &str) -> Result<ActorConfig, ConfigError> {
        let config: ActorConfig =
            toml::from_str(text).map_err(|e| ConfigError::Toml(e.to_string()))?;
        config.validate()?;
        Ok(config)
    }

    pub fn load(path: &Path) -> Result<ActorConfig, ConfigError> {
        hrl_learner::read_config(path, Self::from_toml_str)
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
        if self.chunk_steps == 0 {
            return bad("chunk_steps", "0".into(), "must be at least 1");
        }
        if self.torch_threads == 0 {
            return bad("torch_threads", "0".into(), "must be at least 1");
        }
        if self.envs.count == 0 {
            return bad("envs.count", "0".into(), "must be at least 1");
        }
        if let Err(reason) = hrl_proto::duration::checked_secs(self.flush_timeout_secs, false) {
            return bad(
                "flush_timeout_secs",
                self.flush_timeout_secs.to_string(),
                &reason,
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_and_errors_that_name_the_field() {
        let config = ActorConfig::from_toml_str("actor_id = 4").unwrap();
        assert_eq!(config.actor_id, 4);
        assert_eq!(config.chunk_steps, 64);
        assert_eq!(config.envs.task, "walker_speed");
        let e = ActorConfig::from_toml_str("chunk_steps = 0").unwrap_err();
        assert!(e.to_string().contains("chunk_steps"), "{e}");
        let e = ActorConfig::from_toml_str("[envs]\ncount = 0").unwrap_err();
        assert!(e.to_string().contains("envs.count"), "{e}");
        let e = ActorConfig::from_toml_str("[envs]\ntaks = \"x\"").unwrap_err();
        assert!(e.to_string().contains("taks"), "{e}");
    }

    #[test]
    fn a_flush_timeout_that_is_no_duration_is_refused() {
        for value in ["inf", "nan", "-1.0", "1e308"] {
            let e = ActorConfig::from_toml_str(&format!("flush_timeout_secs = {value}"))
                .unwrap_err()
                .to_string();
            assert!(
                e.contains("flush_timeout_secs") && e.contains("30 days"),
                "{value}: {e}"
            );
        }
    }

    #[test]
    fn the_example_configs_in_configs_parse() {
        for (text, transport) in [
            (
                include_str!("../../configs/local-walker/actor-1.toml"),
                Transport::Shm,
            ),
            (
                include_str!("../../configs/local-walker/actor-2.toml"),
                Transport::Grpc,
            ),
        ] {
            let config = ActorConfig::from_toml_str(text).unwrap();
            assert_eq!(config.replay.transport, transport);
            assert_eq!(config.params.transport, transport);
            assert_eq!(config.envs.count, 2);
        }
    }
}
