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

use std::path::{Path, PathBuf};

use crate::config::RunShape;
use crate::validate::{EvalPlan, TrainPlan};

/// Where one job's files are and which iceoryx2 prefix its services use.
#[derive(Clone, Debug)]
pub struct JobLayout {
    pub dir: PathBuf,
    pub shm_prefix: String,
}

impl JobLayout {
    pub fn new(dir: &Path, job: &str) -> JobLayout {
        JobLayout {
            dir: dir.to_path_buf(),
            shm_prefix: format!("hrl-orch/{}/{job}", std::process::id()),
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

fn agent_section(plan: &TrainPlan) -> String {
    let overrides: Vec<String> = plan.overrides.iter().map(|o| quoted(o)).collect();
    format!(
        "[agent]\npreset = {}\noverrides = [{}]\n",
        quoted(&plan.preset),
        overrides.join(", ")
    )
}

pub fn replay_toml(layout: &JobLayout, shape: &RunShape, plan: &TrainPlan) -> String {
    format!(
        r#"[server]
grpc_listen = "127.0.0.1:0"
shm_prefix = {prefix}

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
        prefix = quoted(&format!("{}/replay", layout.shm_prefix)),
        log = path(&layout.dir.join("replay-log")),
        max_steps = shape.max_steps,
        spi = shape.samples_per_insert,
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
    format!(
        r#"run_dir = {run_dir}
max_updates = {max_updates}
log_every = {log_every}
freeze = [{freeze}]
{init}
{agent}
[replay]
transport = "shm"
shm_prefix = {prefix}
table = "train"
batch_size = {b}
seq_len = {t}

[params]
publish_every = {publish_every}
grpc_listen = "127.0.0.1:0"
shm_service = {params}

[checkpoint]
every_minutes = {every:?}
"#,
        run_dir = path(&layout.learner_run_dir()),
        max_updates = plan.max_updates,
        log_every = shape.log_every,
        freeze = freeze.join(", "),
        agent = agent_section(plan),
        prefix = quoted(&format!("{}/replay", layout.shm_prefix)),
        b = shape.batch_size,
        t = shape.seq_len,
        publish_every = shape.publish_every,
        params = quoted(&format!("{}/params", layout.shm_prefix)),
        every = shape.checkpoint_every_minutes,
    )
}

/// Actor `id` (1-based): `envs_per_actor` envs of the job's task in train mode.
pub fn actor_toml(layout: &JobLayout, shape: &RunShape, plan: &TrainPlan, id: u32) -> String {
    format!(
        r#"actor_id = {id}
run_dir = {run_dir}
chunk_steps = {chunk}

[envs]
task = {task}
count = {count}
mode = "train"
seed = {seed}
action_repeat = {repeat}

{agent}
[replay]
transport = "shm"
shm_prefix = {prefix}
table = "train"

[params]
transport = "shm"
shm_service = {params}
"#,
        run_dir = path(&layout.dir.join(format!("actor-{id}"))),
        chunk = shape.chunk_steps,
        task = quoted(plan.task.name),
        count = shape.envs_per_actor,
        seed = plan.seed,
        repeat = crate::catalog::action_repeat(plan.agent),
        agent = agent_section(plan),
        prefix = quoted(&format!("{}/replay", layout.shm_prefix)),
        params = quoted(&format!("{}/params", layout.shm_prefix)),
    )
}

/// The evaluator of an Evaluate job: the checkpoint's agent on every entry of the suite.
pub fn eval_toml(layout: &JobLayout, plan: &EvalPlan) -> String {
    format!(
        r#"checkpoint = {checkpoint}
output = {output}
suite = {suite}
episodes = {episodes}
seed = {seed}
action_repeat = {repeat}
"#,
        checkpoint = path(&plan.checkpoint),
        output = path(&layout.evaluation()),
        suite = quoted(plan.task.name),
        episodes = plan.episodes,
        seed = plan.seed,
        repeat = crate::catalog::action_repeat(plan.agent),
    )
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
        assert_eq!(
            replay["tables"]["train"]["action_size"].as_integer(),
            Some(6)
        );
    }
}
