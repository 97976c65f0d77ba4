//! The `hrl-orchestrator` configuration.
//!
//! ```toml
//! listen = "127.0.0.1:50070"        # JobService and Health; port 0 picks a free one
//! data_dir = "hrl-data"             # orchestrator.sqlite and jobs/<id>/
//! token = ""                        # bearer token; empty: the HRL_TOKEN environment variable
//! launcher = "local"                # "local" (processes on this host) or "kubernetes"
//!
//! [local]                           # the local launcher
//! bin_dir = ""                      # hrl-replay, hrl-learner, hrl-actor; empty: next to this binary
//! restart_limit = 3                 # restarts of one crashed process before the job fails
//! restart_backoff_secs = 1.0        # first restart delay; doubles with every restart
//! start_timeout_secs = 300.0        # a process that has not said "listening" by then crashed
//! stop_timeout_secs = 60.0          # SIGTERM, then SIGKILL after this long
//!
//! [kubernetes]                      # the Kubernetes launcher (deploy/k8s/job-templates/)
//! namespace = "hrl"                 # where every job's objects are created
//! image = "hrl:latest"              # the image of replay, learner, actor and evaluator pods
//! image_pull_policy = "IfNotPresent"  # Always, IfNotPresent or Never
//! api_url = ""                      # empty: in-cluster service account, else the kubeconfig
//! data_claim = "hrl-data"           # PVC with data_dir, mounted at data_dir in learner and
//!                                   # evaluator pods (checkpoints); data_dir must be absolute
//! replay_storage = "20Gi"           # each job's replay log volume (a volumeClaimTemplate)
//! backoff_limit = 3                 # pod retries of a learner or evaluator Job before it fails
//! poll_secs = 5.0                   # how often a job's Kubernetes Job status is read
//! tls = true                        # gRPC between a job's pods behind a fresh per-job CA
//!
//! [kubernetes.resources.learner]    # requests and limits of each component's pods (also
//! cpu_request = "2"                 # replay, actor, evaluator); a component given here
//! memory_request = "4Gi"            # needs all four; the defaults are in the code
//! cpu_limit = "8"
//! memory_limit = "16Gi"
//!
//! [run]                             # the data-plane shape of every job's processes
//! batch_size = 16                   # B
//! seq_len = 64                      # T
//! chunk_steps = 64                  # C
//! samples_per_insert = 512.0        # the train ratio
//! agent_samples_per_insert = { director = 64.0 }  # per agent, in place of the one above
//! tolerance = 16384.0
//! min_size = 4096
//! max_steps = 1000000               # replay capacity in steps
//! envs_per_actor = 1
//! publish_every = 10
//! log_every = 1
//! checkpoint_every_minutes = 10.0
//!
//! [run.torch_threads]               # torch intra-op threads of each job process
//! learner = 0                       # 0: one per core (2 beat 1 by 1.2x beside two actors
//!                                   # on 2 cores: scripts/learner_compare.sh)
//! actor = 1                         # policy inference on a few envs
//! eval = 2                          # hrl-eval
//! ```

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The most steps in one chunk (`run.chunk_steps`).
pub const MAX_CHUNK_STEPS: usize = 4096;
/// The most steps in one batch (`run.batch_size x run.seq_len`).
pub const MAX_BATCH_STEPS: usize = 4096;
/// The most envs one actor process steps (`run.envs_per_actor`).
pub const MAX_ENVS_PER_ACTOR: usize = 256;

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
    pub launcher: LauncherKind,
    pub local: LocalConfig,
    pub kubernetes: KubernetesConfig,
    pub run: RunShape,
}

/// Which launcher runs the jobs' processes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LauncherKind {
    /// Processes on this host.
    Local,
    /// Objects in a Kubernetes namespace (the orchestrator usually runs in it too).
    Kubernetes,
}

impl Default for OrchestratorConfig {
    fn default() -> Self {
        Self {
            listen: "127.0.0.1:50070".into(),
            data_dir: PathBuf::from("hrl-data"),
            token: String::new(),
            launcher: LauncherKind::Local,
            local: LocalConfig::default(),
            kubernetes: KubernetesConfig::default(),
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

/// Settings of the Kubernetes launcher.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KubernetesConfig {
    pub namespace: String,
    pub image: String,
    pub image_pull_policy: String,
    /// The API server, e.g. `https://10.0.0.1:6443` or a test's `http://127.0.0.1:port`;
    /// empty: the in-cluster service account, else the local kubeconfig.
    pub api_url: String,
    /// The PersistentVolumeClaim that holds `data_dir`; learner and evaluator pods mount it
    /// at `data_dir`, so checkpoints keep the paths the orchestrator sees.
    pub data_claim: String,
    /// Size of each job's replay log volume (a Kubernetes quantity).
    pub replay_storage: String,
    /// Pod retries of a learner or evaluator Job before the Job (and the hrl job) fails.
    pub backoff_limit: u32,
    pub poll_secs: f64,
    /// CPU and memory requests and limits of each component's pods.
    pub resources: ComponentResources,
    /// TLS between a job's pods: the launcher makes a fresh CA and a certificate for the
    /// job's replay and learner Services (in the job's Secret), replay and the learner serve
    /// gRPC behind it, and the learner and actors trust only that CA. False: plain HTTP/2
    /// (the job token and the NetworkPolicy are then the only boundaries).
    pub tls: bool,
}

/// CPU and memory of one component's pods (Kubernetes quantities: `"2"`, `"500m"`, `"4Gi"`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PodResources {
    pub cpu_request: String,
    pub memory_request: String,
    pub cpu_limit: String,
    pub memory_limit: String,
}

impl PodResources {
    fn new(cpu_request: &str, memory_request: &str, cpu_limit: &str, memory_limit: &str) -> Self {
        Self {
            cpu_request: cpu_request.into(),
            memory_request: memory_request.into(),
            cpu_limit: cpu_limit.into(),
            memory_limit: memory_limit.into(),
        }
    }
}

/// [`PodResources`] per component; the defaults fit a `small` preset learner on CPU.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ComponentResources {
    pub replay: PodResources,
    pub learner: PodResources,
    pub actor: PodResources,
    pub evaluator: PodResources,
}

impl Default for ComponentResources {
    fn default() -> Self {
        Self {
            replay: PodResources::new("1", "2Gi", "2", "8Gi"),
            learner: PodResources::new("2", "4Gi", "8", "16Gi"),
            actor: PodResources::new("1", "1Gi", "2", "4Gi"),
            evaluator: PodResources::new("1", "1Gi", "2", "4Gi"),
        }
    }
}

impl Default for KubernetesConfig {
    fn default() -> Self {
        Self {
            namespace: "hrl".into(),
            image: "hrl:latest".into(),
            image_pull_policy: "IfNotPresent".into(),
            api_url: String::new(),
            data_claim: "hrl-data".into(),
            replay_storage: "20Gi".into(),
            backoff_limit: 3,
            poll_secs: 5.0,
            tls: true,
            resources: ComponentResources::default(),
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
    /// The train ratio of one agent's jobs, in place of `samples_per_insert` (the
    /// reference's differ: DreamerV3 512, Director 64 replayed steps per env step).
    pub agent_samples_per_insert: AgentSamplesPerInsert,
    pub tolerance: f64,
    pub min_size: u64,
    pub max_steps: u64,
    pub envs_per_actor: usize,
    pub publish_every: u64,
    pub log_every: u64,
    pub checkpoint_every_minutes: f64,
    pub torch_threads: TorchThreads,
}

/// `run.agent_samples_per_insert`: an agent without one uses `run.samples_per_insert`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AgentSamplesPerInsert {
    pub director: Option<f64>,
    pub dreamerv3: Option<f64>,
}

impl RunShape {
    /// The train ratio of `agent`'s jobs.
    pub fn samples_per_insert_of(&self, agent: hrl_agent::AgentKind) -> f64 {
        let own = match agent {
            hrl_agent::AgentKind::Director => self.agent_samples_per_insert.director,
            hrl_agent::AgentKind::Dreamerv3 => self.agent_samples_per_insert.dreamerv3,
        };
        own.unwrap_or(self.samples_per_insert)
    }
}

/// The one setting that decides torch's intra-op threads for every process of a job: it is
/// written into the learner's, each actor's and the evaluator's config (`torch_threads`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TorchThreads {
    /// 0: torch's default, one per core.
    pub learner: usize,
    pub actor: usize,
    pub eval: usize,
}

impl Default for TorchThreads {
    fn default() -> Self {
        Self {
            learner: 0,
            actor: 1,
            eval: 2,
        }
    }
}

impl Default for RunShape {
    fn default() -> Self {
        Self {
            batch_size: 16,
            seq_len: 64,
            chunk_steps: 64,
            samples_per_insert: 512.0,
            agent_samples_per_insert: AgentSamplesPerInsert::default(),
            tolerance: 16384.0,
            min_size: 4096,
            max_steps: 1_000_000,
            envs_per_actor: 1,
            publish_every: 10,
            log_every: 1,
            checkpoint_every_minutes: 10.0,
            torch_threads: TorchThreads::default(),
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
            // The learner's 0 means one per core; actors and hrl-eval need a number.
            ("run.torch_threads.actor", run.torch_threads.actor),
            ("run.torch_threads.eval", run.torch_threads.eval),
        ] {
            if value == 0 {
                return bad(field, "0".into(), "must be at least 1");
            }
        }
        // What one chunk and one batch can be: both travel as one gRPC message of at most
        // 64 MiB (replay's `server.max_message_bytes`), ~12.3 kB per 64x64x3 step.
        for (field, value, max) in [
            ("run.chunk_steps", run.chunk_steps, MAX_CHUNK_STEPS),
            (
                "run.batch_size x run.seq_len",
                run.batch_size.saturating_mul(run.seq_len),
                MAX_BATCH_STEPS,
            ),
            ("run.envs_per_actor", run.envs_per_actor, MAX_ENVS_PER_ACTOR),
        ] {
            if value > max {
                return bad(
                    field,
                    value.to_string(),
                    &format!("must be at most {max} (a chunk or a batch travels as one 64 MiB gRPC message)"),
                );
            }
        }
        if run.publish_every == 0 || run.log_every == 0 {
            return bad(
                "run.publish_every / run.log_every",
                "0".into(),
                "must be at least 1",
            );
        }
        let per_agent = &run.agent_samples_per_insert;
        for (field, value) in [
            ("run.samples_per_insert", Some(run.samples_per_insert)),
            ("run.agent_samples_per_insert.director", per_agent.director),
            (
                "run.agent_samples_per_insert.dreamerv3",
                per_agent.dreamerv3,
            ),
        ] {
            if let Some(value) = value.filter(|v| !(*v > 0.0 && v.is_finite())) {
                return bad(field, value.to_string(), "must be positive");
            }
        }
        if self.launcher == LauncherKind::Kubernetes {
            self.validate_kubernetes()?;
        }
        // Durations become `Duration`s (a restart backoff doubles, up to 2^restart_limit).
        let local = &self.local;
        let doublings = 2f64.powi(local.restart_limit.min(64) as i32);
        for (field, secs, positive) in [
            (
                "local.restart_backoff_secs",
                local.restart_backoff_secs,
                false,
            ),
            (
                "local.restart_backoff_secs x 2^restart_limit",
                local.restart_backoff_secs * doublings,
                false,
            ),
            ("local.start_timeout_secs", local.start_timeout_secs, true),
            ("local.stop_timeout_secs", local.stop_timeout_secs, true),
            ("kubernetes.poll_secs", self.kubernetes.poll_secs, true),
            (
                "run.checkpoint_every_minutes (x 60)",
                run.checkpoint_every_minutes * 60.0,
                true,
            ),
        ] {
            if let Err(reason) = hrl_proto::duration::checked_secs(secs, positive) {
                return bad(field, secs.to_string(), &reason);
            }
        }
        Ok(())
    }

    /// The `[kubernetes]` values end up inside object names and YAML scalars: refuse any
    /// the API server would refuse, with the field's name.
    fn validate_kubernetes(&self) -> Result<(), ConfigError> {
        let kube = &self.kubernetes;
        let bad = |field: &str, value: &str, reason: &str| {
            Err(ConfigError::BadValue {
                field: format!("kubernetes.{field}"),
                value: format!("{value:?}"),
                reason: reason.into(),
            })
        };
        for (field, value) in [
            ("namespace", &kube.namespace),
            ("data_claim", &kube.data_claim),
        ] {
            if !is_dns_label(value) {
                return bad(
                    field,
                    value,
                    "must be a DNS label: 1-63 lowercase letters, digits or '-', starting and ending with a letter or digit",
                );
            }
        }
        if kube.image.is_empty()
            || kube
                .image
                .chars()
                .any(|c| c.is_whitespace() || c == '"' || c == '\\' || c.is_control())
        {
            return bad(
                "image",
                &kube.image,
                "must be an image reference, e.g. hrl:latest or registry.example/hrl:1",
            );
        }
        if !["Always", "IfNotPresent", "Never"].contains(&kube.image_pull_policy.as_str()) {
            return bad(
                "image_pull_policy",
                &kube.image_pull_policy,
                "must be Always, IfNotPresent or Never",
            );
        }
        if !is_quantity(&kube.replay_storage) {
            return bad(
                "replay_storage",
                &kube.replay_storage,
                "must be a Kubernetes quantity, e.g. 20Gi or 500M",
            );
        }
        let r = &kube.resources;
        for (component, pod) in [
            ("replay", &r.replay),
            ("learner", &r.learner),
            ("actor", &r.actor),
            ("evaluator", &r.evaluator),
        ] {
            for (field, value, cpu) in [
                ("cpu_request", &pod.cpu_request, true),
                ("memory_request", &pod.memory_request, false),
                ("cpu_limit", &pod.cpu_limit, true),
                ("memory_limit", &pod.memory_limit, false),
            ] {
                let ok = if cpu {
                    is_quantity(value) || value.strip_suffix('m').is_some_and(is_quantity)
                } else {
                    is_quantity(value)
                };
                if !ok {
                    return Err(ConfigError::BadValue {
                        field: format!("kubernetes.resources.{component}.{field}"),
                        value: value.clone(),
                        reason: "must be a Kubernetes quantity, e.g. 2, 500m (cpu), 4Gi (memory)"
                            .into(),
                    });
                }
            }
        }
        if kube.poll_secs.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
            return bad("poll_secs", &kube.poll_secs.to_string(), "must be positive");
        }
        let data_dir = self.data_dir.display().to_string();
        if !self.data_dir.is_absolute() || data_dir.contains(['"', '\\', '\n']) {
            return Err(ConfigError::BadValue {
                field: "data_dir".into(),
                value: format!("{data_dir:?}"),
                reason: "must be an absolute path with launcher = \"kubernetes\" (pods mount the data volume there), e.g. /var/lib/hrl".into(),
            });
        }
        Ok(())
    }
}

/// An RFC 1123 label, what Kubernetes accepts as a namespace or object name.
pub(crate) fn is_dns_label(text: &str) -> bool {
    let bytes = text.as_bytes();
    !bytes.is_empty()
        && bytes.len() <= 63
        && bytes
            .iter()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || *b == b'-')
        && bytes[0] != b'-'
        && bytes[bytes.len() - 1] != b'-'
}

/// A plain Kubernetes quantity: digits, an optional fraction, an optional binary or decimal
/// suffix (`20Gi`, `1.5T`, `500M`).
fn is_quantity(text: &str) -> bool {
    let number_end = text
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(text.len());
    let (number, suffix) = text.split_at(number_end);
    number.parse::<f64>().is_ok_and(|n| n > 0.0)
        && ["", "Ki", "Mi", "Gi", "Ti", "Pi", "k", "M", "G", "T", "P"].contains(&suffix)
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
        let e = OrchestratorConfig::from_toml_str("[run.torch_threads]\nactor = 0").unwrap_err();
        assert!(e.to_string().contains("run.torch_threads.actor"), "{e}");
        let e = OrchestratorConfig::from_toml_str("[run.torch_threads]\nlerner = 2").unwrap_err();
        assert!(e.to_string().contains("lerner"), "{e}");
        let e = OrchestratorConfig::from_toml_str("[run]\nseq_len = 0").unwrap_err();
        assert!(e.to_string().contains("run.seq_len"), "{e}");
        for (text, field) in [
            ("[run]\nchunk_steps = 5000", "run.chunk_steps"),
            (
                "[run]\nbatch_size = 64\nseq_len = 128",
                "run.batch_size x run.seq_len",
            ),
            ("[run]\nenvs_per_actor = 1000", "run.envs_per_actor"),
        ] {
            let e = OrchestratorConfig::from_toml_str(text).unwrap_err();
            assert!(
                e.to_string().contains(field) && e.to_string().contains("at most"),
                "{text}: {e}"
            );
        }
    }

    #[test]
    fn each_agent_may_have_its_own_train_ratio() {
        use hrl_agent::AgentKind;
        let config = OrchestratorConfig::from_toml_str(
            "[run]\nsamples_per_insert = 256.0\nagent_samples_per_insert = { director = 64.0 }",
        )
        .unwrap();
        assert_eq!(config.run.samples_per_insert_of(AgentKind::Director), 64.0);
        assert_eq!(
            config.run.samples_per_insert_of(AgentKind::Dreamerv3),
            256.0
        );
        for text in [
            "[run.agent_samples_per_insert]\ndreamerv3 = -1.0",
            "[run.agent_samples_per_insert]\ndirector = 0.0",
            "[run.agent_samples_per_insert]\ndirector = inf",
        ] {
            let e = OrchestratorConfig::from_toml_str(text)
                .unwrap_err()
                .to_string();
            assert!(
                e.contains("run.agent_samples_per_insert.") && e.contains("must be positive"),
                "{text}: {e}"
            );
        }
        let e = OrchestratorConfig::from_toml_str("[run.agent_samples_per_insert]\ndirecter = 1.0")
            .unwrap_err();
        assert!(e.to_string().contains("directer"), "{e}");
    }

    #[test]
    fn durations_must_be_finite_and_at_most_30_days() {
        for (text, field) in [
            (
                "[local]\nrestart_backoff_secs = inf",
                "local.restart_backoff_secs",
            ),
            (
                "[local]\nrestart_backoff_secs = nan",
                "local.restart_backoff_secs",
            ),
            (
                "[local]\nrestart_backoff_secs = 1000000.0",
                "local.restart_backoff_secs x 2^restart_limit",
            ),
            (
                "[local]\nstart_timeout_secs = -1.0",
                "local.start_timeout_secs",
            ),
            (
                "[local]\nstop_timeout_secs = 0.0",
                "local.stop_timeout_secs",
            ),
            ("[kubernetes]\npoll_secs = 1e308", "kubernetes.poll_secs"),
            (
                "[run]\ncheckpoint_every_minutes = 1e308",
                "run.checkpoint_every_minutes",
            ),
        ] {
            let e = OrchestratorConfig::from_toml_str(text).unwrap_err();
            assert!(
                e.to_string().starts_with(field) && e.to_string().contains("30 days"),
                "{text}: {e}"
            );
        }
        let ok = "[local]\nrestart_backoff_secs = 2.0\n[run]\ncheckpoint_every_minutes = 0.5";
        assert_eq!(
            OrchestratorConfig::from_toml_str(ok)
                .unwrap()
                .local
                .restart_backoff_secs,
            2.0
        );
    }

    #[test]
    fn the_kubernetes_launcher_needs_valid_names_and_an_absolute_data_dir() {
        let base = "launcher = \"kubernetes\"\ndata_dir = \"/var/lib/hrl\"\n";
        let config = OrchestratorConfig::from_toml_str(base).unwrap();
        assert_eq!(config.launcher, LauncherKind::Kubernetes);
        assert_eq!(config.kubernetes, KubernetesConfig::default());
        let e = OrchestratorConfig::from_toml_str("launcher = \"kubernetes\"").unwrap_err();
        assert!(e.to_string().starts_with("data_dir = \"hrl-data\""), "{e}");
        for (section, field) in [
            ("namespace = \"Hrl_Jobs\"", "kubernetes.namespace"),
            ("image = \"hrl latest\"", "kubernetes.image"),
            (
                "image_pull_policy = \"always\"",
                "kubernetes.image_pull_policy",
            ),
            ("replay_storage = \"20 GB\"", "kubernetes.replay_storage"),
            // A value is inserted into the pod YAML verbatim: one that is not a quantity
            // (here one that would add a field) is refused.
            (
                "resources.learner = { cpu_request = \"2\", memory_request = \"4Gi\", cpu_limit = \"8\", memory_limit = \"16Gi\\\"\\nkind: Pod\" }",
                "kubernetes.resources.learner.memory_limit",
            ),
            (
                "resources.actor = { cpu_request = \"500m\", memory_request = \"1Gi\", cpu_limit = \"2x\", memory_limit = \"4Gi\" }",
                "kubernetes.resources.actor.cpu_limit",
            ),
            ("poll_secs = 0.0", "kubernetes.poll_secs"),
            ("namspace = \"hrl\"", "namspace"),
        ] {
            let text = format!("{base}[kubernetes]\n{section}\n");
            let e = OrchestratorConfig::from_toml_str(&text).unwrap_err();
            assert!(e.to_string().contains(field), "{section}: {e}");
        }
        let e = OrchestratorConfig::from_toml_str("launcher = \"slurm\"").unwrap_err();
        assert!(e.to_string().contains("slurm"), "{e}");
    }
}
