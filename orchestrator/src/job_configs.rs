//! The config files of one training job's processes (`hrl-replay`, `hrl-learner`,
//! `hrl-actor`), generated from its [`TrainPlan`] and the orchestrator's [`RunShape`].
//!
//! Layout of a job's working directory:
//!
//! ```text
//! <data_dir>/jobs/<job>/
//!   configs/replay.toml, learner.toml, actor-<i>.toml
//!   logs/<process>.log (stderr), logs/<process>.stdout.log
//!   learner/metrics.jsonl, learner/checkpoints/step-N.ckpt
//!   actor-<i>/episodes.jsonl
//!   replay-log/
//! ```
//!
//! Every process of the job talks over iceoryx2 services under one prefix that no other job
//! (nor another orchestrator) uses, because iceoryx2 service names are host-global.
//!
//! In Kubernetes ([`JobLayout::in_cluster`]) the same files use `transport = "grpc"` to the
//! job's Services instead, listen on every interface, and keep replay's log, the actors' run
//! dirs and the evaluator's output on the pods' own volumes ([`ClusterWiring`]); the learner's
//! run dir stays under the job's directory on the shared data volume.

use std::path::{Path, PathBuf};

use crate::config::RunShape;
use crate::validate::{EvalPlan, TrainPlan};

/// Where one job's files are and which iceoryx2 prefix its services use.
#[derive(Clone, Debug)]
pub struct JobLayout {
    pub dir: PathBuf,
    pub shm_prefix: String,
    /// Set for a job whose processes are pods: they talk gRPC, not shared memory.
    pub cluster: Option<ClusterWiring>,
}

/// How the pods of one job reach each other and where their own volumes are mounted.
#[derive(Clone, Debug, PartialEq)]
pub struct ClusterWiring {
    /// Replay's Service, `host:port`, for the learner and the actors.
    pub replay_address: String,
    /// The learner's Service (Params.WatchParams), `host:port`, for the actors.
    pub params_address: String,
    /// What replay's and the learner's gRPC servers bind, e.g. `0.0.0.0:50051`.
    pub replay_listen: String,
    pub params_listen: String,
    /// Replay's log volume, an actor's scratch run dir, the evaluator's output file.
    pub replay_log_dir: PathBuf,
    pub actor_run_dir: PathBuf,
    pub eval_output: PathBuf,
    /// Where each pod finds the job's TLS files (`ca.pem`, and on replay and the learner
    /// `cert.pem`, `key.pem`); `None`: plain HTTP/2.
    pub tls_dir: Option<PathBuf>,
}

impl JobLayout {
    pub fn new(dir: &Path, job: &str) -> JobLayout {
        JobLayout {
            dir: dir.to_path_buf(),
            shm_prefix: format!("hrl-orch/{}/{job}", std::process::id()),
            cluster: None,
        }
    }

    /// A job whose processes are pods wired as `cluster` says.
    pub fn in_cluster(dir: &Path, job: &str, cluster: ClusterWiring) -> JobLayout {
        JobLayout {
            cluster: Some(cluster),
            ..JobLayout::new(dir, job)
        }
    }

    pub fn configs(&self) -> PathBuf {
        self.dir.join("configs")
    }

    pub fn logs(&self) -> PathBuf {
        self.dir.join("logs")
    }

    pub fn learner_run_dir(&self) -> PathBuf {
        self.dir.join("learner")
    }

    pub fn metrics(&self) -> PathBuf {
        self.learner_run_dir().join("metrics.jsonl")
    }

    /// An Evaluate job's results (`hrl-eval`'s output).
    pub fn evaluation(&self) -> PathBuf {
        self.dir.join("evaluation.jsonl")
    }
}

/// A TOML string literal (quoted and escaped).
fn quoted(text: &str) -> String {
    toml::Value::String(text.to_string()).to_string()
}

fn path(p: &Path) -> String {
    quoted(&p.display().to_string())
}

/// A `[replay]` section's transport lines: replay's iceoryx2 prefix on one host, else its
/// gRPC Service.
fn replay_link(layout: &JobLayout) -> String {
    match &layout.cluster {
        None => format!(
            "transport = \"shm\"\nshm_prefix = {}\n",
            quoted(&format!("{}/replay", layout.shm_prefix))
        ),
        Some(cluster) => format!(
            "transport = \"grpc\"\naddress = {}\n{}",
            quoted(&cluster.replay_address),
            client_tls_line(cluster)
        ),
    }
}

/// `tls = { ca = ... }` for a client section when the job's pods use TLS, else nothing.
fn client_tls_line(cluster: &ClusterWiring) -> String {
    cluster.tls_dir.as_ref().map_or(String::new(), |dir| {
        format!("tls = {{ ca = {} }}\n", path(&dir.join("ca.pem")))
    })
}

/// `tls = { cert = ..., key = ... }` for a server section when the job's pods use TLS.
fn server_tls_line(cluster: Option<&ClusterWiring>) -> String {
    cluster
        .and_then(|c| c.tls_dir.as_ref())
        .map_or(String::new(), |dir| {
            format!(
                "tls = {{ cert = {}, key = {} }}\n",
                path(&dir.join("cert.pem")),
                path(&dir.join("key.pem"))
            )
        })
}

fn agent_section(plan: &TrainPlan) -> String {
    let overrides: Vec<String> = plan.overrides.iter().map(|o| quoted(o)).collect();
    format!(
        "[agent]\npreset = {}\noverrides = [{}]\n",
        quoted(&plan.preset),
        overrides.join(", ")
    )
}

pub fn replay_toml(layout: &JobLayout, shape: &RunShape, plan: &TrainPlan) -> String {
    let cluster = layout.cluster.as_ref();
    format!(
        r#"[server]
grpc_listen = {listen}
{shm_enabled}shm_prefix = {prefix}
{tls}
[log]
dir = {log}

[tables.train]
max_steps = {max_steps}
samples_per_insert = {spi:?}
tolerance = {tolerance:?}
min_size = {min_size}
batch_size = {b}
seq_len = {t}
action_size = {action_size}
proprio_size = {proprio_size}
"#,
        listen = quoted(cluster.map_or("127.0.0.1:0", |c| &c.replay_listen)),
        shm_enabled = if cluster.is_some() {
            "shm_enabled = false\n"
        } else {
            ""
        },
        prefix = quoted(&format!("{}/replay", layout.shm_prefix)),
        tls = server_tls_line(cluster),
        log = path(&cluster.map_or_else(
            || layout.dir.join("replay-log"),
            |c| c.replay_log_dir.clone()
        )),
        max_steps = shape.max_steps,
        spi = shape.samples_per_insert_of(plan.agent),
        tolerance = shape.tolerance,
        min_size = shape.min_size,
        b = shape.batch_size,
        t = shape.seq_len,
        action_size = plan.task.action_size,
        proprio_size = plan.task.proprio_size,
    )
}

pub fn learner_toml(layout: &JobLayout, shape: &RunShape, plan: &TrainPlan) -> String {
    let init = plan.init_checkpoint.as_ref().map_or(String::new(), |p| {
        format!("init_checkpoint = {}\n", path(p))
    });
    let freeze: Vec<String> = plan.freeze.iter().map(|f| quoted(f)).collect();
    let cluster = layout.cluster.as_ref();
    format!(
        r#"run_dir = {run_dir}
max_updates = {max_updates}
log_every = {log_every}
torch_threads = {threads}
freeze = [{freeze}]
{init}
{agent}
[replay]
{replay}table = "train"
batch_size = {b}
seq_len = {t}

[params]
publish_every = {publish_every}
grpc_listen = {listen}
shm_service = {params}
{tls}
[checkpoint]
every_minutes = {every:?}
"#,
        run_dir = path(&layout.learner_run_dir()),
        max_updates = plan.max_updates,
        log_every = shape.log_every,
        threads = shape.torch_threads.learner,
        freeze = freeze.join(", "),
        agent = agent_section(plan),
        replay = replay_link(layout),
        b = shape.batch_size,
        t = shape.seq_len,
        publish_every = shape.publish_every,
        listen = quoted(cluster.map_or("127.0.0.1:0", |c| &c.params_listen)),
        // Pods share no memory: the actors follow the parameters over gRPC only.
        params = quoted(&cluster.map_or_else(
            || format!("{}/params", layout.shm_prefix),
            |_| String::new()
        )),
        tls = server_tls_line(cluster),
        every = shape.checkpoint_every_minutes,
    )
}

/// Actor `id` (1-based): `envs_per_actor` envs of the job's task in train mode.
pub fn actor_toml(layout: &JobLayout, shape: &RunShape, plan: &TrainPlan, id: u32) -> String {
    format!(
        r#"actor_id = {id}
run_dir = {run_dir}
chunk_steps = {chunk}
torch_threads = {threads}

[envs]
task = {task}
count = {count}
mode = "train"
seed = {seed}
action_repeat = {repeat}
{layout}
{agent}
[replay]
{replay}table = "train"

[params]
{params}"#,
        run_dir = path(&layout.cluster.as_ref().map_or_else(
            || layout.dir.join(format!("actor-{id}")),
            |c| c.actor_run_dir.clone()
        )),
        chunk = shape.chunk_steps,
        threads = shape.torch_threads.actor,
        task = quoted(plan.task.name),
        count = shape.envs_per_actor,
        seed = plan.seed,
        repeat = plan.action_repeat,
        layout = layout_line(plan.layout.as_deref()),
        agent = agent_section(plan),
        replay = replay_link(layout),
        params = match &layout.cluster {
            None => format!(
                "transport = \"shm\"\nshm_service = {}\n",
                quoted(&format!("{}/params", layout.shm_prefix))
            ),
            Some(c) => format!(
                "transport = \"grpc\"\naddress = {}\n{}",
                quoted(&c.params_address),
                client_tls_line(c)
            ),
        },
    )
}

/// The evaluator of an Evaluate job: the checkpoint's agent on every entry of the suite.
pub fn eval_toml(layout: &JobLayout, shape: &RunShape, plan: &EvalPlan) -> String {
    format!(
        r#"checkpoint = {checkpoint}
output = {output}
torch_threads = {threads}
suite = {suite}
episodes = {episodes}
seed = {seed}
action_repeat = {repeat}
policy = {policy}
{layout}"#,
        checkpoint = path(&plan.checkpoint),
        threads = shape.torch_threads.eval,
        output = path(
            &layout
                .cluster
                .as_ref()
                .map_or_else(|| layout.evaluation(), |c| c.eval_output.clone())
        ),
        suite = quoted(plan.task.name),
        episodes = plan.episodes,
        seed = plan.seed,
        repeat = plan.action_repeat,
        policy = quoted(plan.policy),
        layout = layout_line(plan.layout.as_deref()),
    )
}

/// `layout = "..."` for a job's custom navigation layout, else nothing.
fn layout_line(layout: Option<&str>) -> String {
    layout.map_or(String::new(), |text| format!("layout = {}\n", quoted(text)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use hrl_proto::v1 as pb;

    fn plan() -> TrainPlan {
        let spec = pb::JobSpec {
            kind: Some(pb::job_spec::Kind::Train(pb::TrainJob {
                agent: "dreamerv3".into(),
                task: "walker_speed".into(),
                preset: "tiny".into(),
                steps: 10,
                actors: 2,
                seed: 4,
                ..Default::default()
            })),
        };
        match crate::validate::validate(Some(&spec)).unwrap() {
            crate::validate::JobPlan::Train(plan) => plan,
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn generated_configs_parse_and_share_the_job_prefix() {
        let layout = JobLayout::new(Path::new("/data/jobs/job-3"), "job-3");
        let shape = RunShape::default();
        let plan = plan();
        let learner: toml::Table = learner_toml(&layout, &shape, &plan).parse().unwrap();
        let actor: toml::Table = actor_toml(&layout, &shape, &plan, 2).parse().unwrap();
        let replay: toml::Table = replay_toml(&layout, &shape, &plan).parse().unwrap();
        let prefix = format!("hrl-orch/{}/job-3/replay", std::process::id());
        assert_eq!(
            replay["server"]["shm_prefix"].as_str(),
            Some(prefix.as_str())
        );
        assert_eq!(
            learner["replay"]["shm_prefix"].as_str(),
            Some(prefix.as_str())
        );
        assert_eq!(
            actor["replay"]["shm_prefix"].as_str(),
            Some(prefix.as_str())
        );
        assert_eq!(
            learner["params"]["shm_service"],
            actor["params"]["shm_service"]
        );
        assert_eq!(learner["max_updates"].as_integer(), Some(10));
        assert_eq!(
            learner["run_dir"].as_str(),
            Some("/data/jobs/job-3/learner")
        );
        assert_eq!(actor["actor_id"].as_integer(), Some(2));
        assert_eq!(actor["envs"]["action_repeat"].as_integer(), Some(2));
        assert_eq!(learner["agent"], actor["agent"]);
        // One setting, [run.torch_threads], reaches every process of the job.
        let shape = RunShape {
            torch_threads: crate::config::TorchThreads {
                learner: 3,
                actor: 2,
                eval: 5,
            },
            ..RunShape::default()
        };
        let learner: toml::Table = learner_toml(&layout, &shape, &plan).parse().unwrap();
        let actor: toml::Table = actor_toml(&layout, &shape, &plan, 1).parse().unwrap();
        assert_eq!(learner["torch_threads"].as_integer(), Some(3));
        assert_eq!(actor["torch_threads"].as_integer(), Some(2));
        assert_eq!(
            replay["tables"]["train"]["action_size"].as_integer(),
            Some(6)
        );
        // The train ratio: the agent's own where the shape gives one.
        assert_eq!(
            replay["tables"]["train"]["samples_per_insert"].as_float(),
            Some(512.0)
        );
        let shape = RunShape {
            agent_samples_per_insert: crate::config::AgentSamplesPerInsert {
                director: Some(64.0),
                dreamerv3: Some(128.0),
            },
            ..RunShape::default()
        };
        let replay: toml::Table = replay_toml(&layout, &shape, &plan).parse().unwrap();
        assert_eq!(
            replay["tables"]["train"]["samples_per_insert"].as_float(),
            Some(128.0)
        );
    }

    #[test]
    fn a_custom_layout_and_an_evaluation_policy_reach_the_processes_configs() {
        let grid = "# a box\n11111\n1...1\n1.P.1\n1...1\n11111\n";
        let spec = pb::JobSpec {
            kind: Some(pb::job_spec::Kind::Train(pb::TrainJob {
                agent: "director".into(),
                task: "point_box5".into(),
                preset: "tiny".into(),
                steps: 10,
                actors: 1,
                layout: Some(grid.into()),
                ..Default::default()
            })),
        };
        let crate::validate::JobPlan::Train(custom) =
            crate::validate::validate(Some(&spec)).unwrap()
        else {
            panic!("a train plan")
        };
        let layout = JobLayout::new(Path::new("/data/jobs/job-4"), "job-4");
        let shape = RunShape::default();
        let actor: toml::Table = actor_toml(&layout, &shape, &custom, 1).parse().unwrap();
        assert_eq!(actor["envs"]["layout"].as_str(), Some(grid));
        // Director's action repeat: its default (1), or the job's `action_repeat` override.
        assert_eq!(actor["envs"]["action_repeat"].as_integer(), Some(1));
        let mut repeat2 = spec.clone();
        if let Some(pb::job_spec::Kind::Train(train)) = repeat2.kind.as_mut() {
            train.overrides = vec!["action_repeat=2".into()];
        }
        let crate::validate::JobPlan::Train(repeat2) =
            crate::validate::validate(Some(&repeat2)).unwrap()
        else {
            panic!("a train plan")
        };
        assert_eq!(repeat2.action_repeat, 2);
        let actor: toml::Table = actor_toml(&layout, &shape, &repeat2, 1).parse().unwrap();
        assert_eq!(actor["envs"]["action_repeat"].as_integer(), Some(2));
        assert!(actor["agent"]["overrides"]
            .as_array()
            .unwrap()
            .iter()
            .any(|o| o.as_str() == Some("action_repeat=2")));
        // Without one, the key is absent (the task's own layout).
        let actor: toml::Table = actor_toml(&layout, &shape, &plan(), 1).parse().unwrap();
        assert!(!actor["envs"].as_table().unwrap().contains_key("layout"));
        let eval = crate::validate::EvalPlan {
            agent: hrl_agent::AgentKind::Director,
            checkpoint: "/data/jobs/job-4/learner/checkpoints/step-0000000010.ckpt".into(),
            task: crate::catalog::task("point_smaze").unwrap(),
            episodes: 2,
            seed: 1,
            policy: "sampled_goal_greedy_action",
            layout: Some(grid.into()),
            action_repeat: 1,
        };
        let eval: toml::Table = eval_toml(&layout, &shape, &eval).parse().unwrap();
        assert_eq!(eval["policy"].as_str(), Some("sampled_goal_greedy_action"));
        assert_eq!(eval["layout"].as_str(), Some(grid));
        assert_eq!(eval["action_repeat"].as_integer(), Some(1));
    }
}
