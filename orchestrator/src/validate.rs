//! Validation of a submitted job: every field is checked before anything is stored or
//! started, and a refusal names the field and what it accepts. A valid request becomes a
//! [`TrainPlan`], everything a launcher needs to start the job's processes.
//!
//! The agent config a job would build is checked in full here (`AgentConfig::validate_for`,
//! with the CUDA devices the job's learner can use), with a cap on its size
//! ([`MAX_PARAMETERS`]) and on the overrides that make it, so that nothing a learner would
//! refuse, or run out of memory on, is accepted. Seeds and step counts must fit the i64
//! integers of the processes' TOML configs. On the server ([`Admission::server`]) a
//! checkpoint path must resolve, symlinks followed, to a file inside the data directory;
//! every path that does not (missing, outside, not a file) gets the same NOT_FOUND answer,
//! so that a caller learns nothing about files elsewhere. Only a checkpoint's header is read.

use std::path::{Path, PathBuf};

use hrl_agent::{AgentConfig, AgentKind};
use hrl_proto::v1 as pb;
use thiserror::Error;

use crate::catalog::{self, TaskInfo};

/// Most actor processes one job may ask for.
pub const MAX_ACTORS: i32 = 64;

/// Agent-config fields a job sets itself (from the task and the job's seed).
const JOB_SET_FIELDS: &[&str] = &["agent", "action_size", "proprio_size", "seed"];

/// Largest model a job may build, in trainable parameters (`AgentConfig::parameter_estimate`;
/// the study's largest DreamerV3 has 400M). A learner holds about 4x this in floats
/// (weights, two Adam moments, gradients).
pub const MAX_PARAMETERS: f64 = 1e9;

/// Most agent-config overrides one job may carry, and the longest one, in bytes.
pub const MAX_OVERRIDES: usize = 256;
pub const MAX_OVERRIDE_BYTES: usize = 1024;

/// Largest seed or step count: the processes read them as TOML integers (i64).
const MAX_TOML_INT: u64 = i64::MAX as u64;

/// What the checks need to know beyond the request.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Admission {
    /// Checkpoints must resolve to files under this canonical directory; `None`: anywhere
    /// (client-side checks, e.g. of experiment files, whose entries name no checkpoint).
    pub data_dir: Option<PathBuf>,
    /// CUDA devices a job's learner can use; `None`: only the device's form is checked.
    pub cuda_devices: Option<i64>,
}

impl Admission {
    /// The orchestrator's: checkpoints confined to `data_dir` (canonicalised here), device
    /// indices checked against `cuda_devices`.
    pub fn server(data_dir: &Path, cuda_devices: i64) -> std::io::Result<Admission> {
        Ok(Admission {
            data_dir: Some(std::fs::canonicalize(data_dir)?),
            cuda_devices: Some(cuda_devices),
        })
    }
}

#[derive(Clone, Debug, Error, PartialEq)]
pub enum ValidationError {
    #[error("{field}: {message}")]
    Invalid { field: String, message: String },
    #[error("{field}: {message}")]
    NotFound { field: String, message: String },
}

impl ValidationError {
    fn invalid(field: &str, message: impl Into<String>) -> ValidationError {
        ValidationError::Invalid {
            field: field.into(),
            message: message.into(),
        }
    }
}

impl From<ValidationError> for tonic::Status {
    fn from(e: ValidationError) -> tonic::Status {
        match &e {
            ValidationError::Invalid { .. } => tonic::Status::invalid_argument(e.to_string()),
            ValidationError::NotFound { .. } => tonic::Status::not_found(e.to_string()),
        }
    }
}

/// What a valid job request becomes: the processes a launcher starts.
#[derive(Clone, Debug, PartialEq)]
pub enum JobPlan {
    /// Train, or FineTune (a training run from `init_checkpoint`).
    Train(TrainPlan),
    Evaluate(EvalPlan),
}

impl JobPlan {
    /// The actor processes it starts (an Evaluate job runs one evaluator, no actors).
    pub fn actors(&self) -> u32 {
        match self {
            JobPlan::Train(plan) => plan.actors,
            JobPlan::Evaluate(_) => 0,
        }
    }
}

/// A zero-shot evaluation: `episodes` episodes of every entry of `task`'s evaluation suite,
/// acted by the agent of `checkpoint`.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalPlan {
    pub agent: AgentKind,
    pub checkpoint: PathBuf,
    pub task: &'static TaskInfo,
    pub episodes: u32,
    pub seed: u64,
    /// `hrl-eval`'s `policy`: sample, greedy or sampled_goal_greedy_action.
    pub policy: &'static str,
    /// A custom layout of the (navigation) suite.
    pub layout: Option<String>,
    /// Env steps per agent step: the checkpoint's (`AgentConfig::env_action_repeat`).
    pub action_repeat: u32,
}

/// A training run to start: Train from scratch, or FineTune from `init_checkpoint`.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainPlan {
    pub agent: AgentKind,
    pub task: &'static TaskInfo,
    /// The learner's and actors' `[agent]` section.
    pub preset: String,
    pub overrides: Vec<String>,
    /// The learner's `max_updates`: total updates, counting those of `init_checkpoint`.
    pub max_updates: u64,
    pub actors: u32,
    pub seed: u64,
    pub init_checkpoint: Option<PathBuf>,
    pub freeze: Vec<String>,
    /// FineTune: record the learner step at which an actor episode's return first exceeds
    /// this.
    pub solve_return: Option<f64>,
    /// A custom layout of the (navigation) task, for the actors' envs.
    pub layout: Option<String>,
    /// Env steps per agent step of the actors' envs: the config's
    /// (`AgentConfig::env_action_repeat`; a FineTune's checkpoint's).
    pub action_repeat: u32,
}

/// Checks `spec` as a client can (no confinement of checkpoint paths, no device count);
/// a valid one becomes the plan of its processes.
pub fn validate(spec: Option<&pb::JobSpec>) -> Result<JobPlan, ValidationError> {
    validate_with(spec, &Admission::default())
}

/// Checks `spec` under `admission` (the orchestrator's: [`Admission::server`]).
pub fn validate_with(
    spec: Option<&pb::JobSpec>,
    admission: &Admission,
) -> Result<JobPlan, ValidationError> {
    match spec.and_then(|s| s.kind.as_ref()) {
        None => Err(ValidationError::invalid(
            "spec",
            "missing; set one of spec.train, spec.evaluate, spec.finetune",
        )),
        Some(pb::job_spec::Kind::Train(train)) => {
            validate_train(train, admission).map(JobPlan::Train)
        }
        Some(pb::job_spec::Kind::Finetune(finetune)) => {
            validate_finetune(finetune, admission).map(JobPlan::Train)
        }
        Some(pb::job_spec::Kind::Evaluate(evaluate)) => {
            validate_evaluate(evaluate, admission).map(JobPlan::Evaluate)
        }
    }
}

/// The full agent-config check of a config a job would build, and the size cap.
/// For [`checked_config`] of a checkpoint's own config: the device's form is checked, not
/// whether this machine has it.
const DEVICE_FORM_ONLY: Admission = Admission {
    data_dir: None,
    cuda_devices: None,
};

fn checked_config(
    field: &str,
    config: &AgentConfig,
    admission: &Admission,
) -> Result<(), ValidationError> {
    config
        .validate_for(admission.cuda_devices)
        .map_err(|e| ValidationError::invalid(field, e.to_string()))?;
    let parameters = config.parameter_estimate();
    if parameters > MAX_PARAMETERS {
        return Err(ValidationError::invalid(
            field,
            format!(
                "the model would have about {parameters:.3e} parameters; at most \
                 {MAX_PARAMETERS:.0e} (rssm.deter {}, rssm.units {}, cnn_depth {})",
                config.rssm.deter, config.rssm.units, config.encoder.cnn_depth
            ),
        ));
    }
    Ok(())
}

/// A seed the processes can read back (an i64 in their TOML configs).
fn checked_seed(field: &str, seed: u64) -> Result<u64, ValidationError> {
    if seed > MAX_TOML_INT {
        return Err(ValidationError::invalid(
            field,
            format!("{seed} is above the largest seed, {MAX_TOML_INT} (2^63 - 1)"),
        ));
    }
    Ok(seed)
}

/// Checks a ScaleJob's actor count.
pub fn validate_scale(actors: i32) -> Result<u32, ValidationError> {
    actor_count("actors", actors, false)
}

fn validate_train(
    train: &pb::TrainJob,
    admission: &Admission,
) -> Result<TrainPlan, ValidationError> {
    let agent = catalog::agent_kind(&train.agent).ok_or_else(|| {
        ValidationError::invalid(
            "train.agent",
            format!(
                "unknown agent '{}'; known: dreamerv3, director",
                train.agent
            ),
        )
    })?;
    let task = trainable_task("train.task", &train.task)?;
    let presets = AgentConfig::preset_names();
    if !presets.contains(&train.preset) {
        return Err(ValidationError::invalid(
            "train.preset",
            format!(
                "unknown preset '{}'; known: {}",
                train.preset,
                presets.join(", ")
            ),
        ));
    }
    let max_updates = positive_steps("train.steps", train.steps)?;
    let actors = actor_count("train.actors", train.actors, false)?;
    let seed = checked_seed("train.seed", train.seed)?;
    checked_overrides("train", &train.overrides)?;
    let mut overrides = vec![
        format!("agent=\"{}\"", agent.name()),
        format!("action_size={}", task.action_size),
        format!("proprio_size={}", task.proprio_size),
        format!("seed={}", train.seed),
    ];
    overrides.extend(train.overrides.iter().cloned());
    let config = AgentConfig::preset(&train.preset, &overrides)
        .map_err(|e| ValidationError::invalid("train.overrides", e.to_string()))?;
    checked_config("train.overrides", &config, admission)?;
    Ok(TrainPlan {
        agent,
        task,
        preset: train.preset.clone(),
        overrides,
        max_updates,
        actors,
        seed,
        init_checkpoint: None,
        freeze: Vec::new(),
        solve_return: None,
        layout: checked_layout("train.layout", task, train.layout.as_deref())?,
        action_repeat: config.env_action_repeat(),
    })
}

/// The size caps of a job's overrides, and no override of a field the job sets itself
/// (`kind`: "train" or "finetune", for the field names in the message).
fn checked_overrides(kind: &str, overrides: &[String]) -> Result<(), ValidationError> {
    let field = format!("{kind}.overrides");
    if overrides.len() > MAX_OVERRIDES {
        return Err(ValidationError::invalid(
            &field,
            format!("{} overrides; at most {MAX_OVERRIDES}", overrides.len()),
        ));
    }
    for text in overrides {
        if text.len() > MAX_OVERRIDE_BYTES {
            return Err(ValidationError::invalid(
                &field,
                format!(
                    "an override of {} bytes ('{}...'); at most {MAX_OVERRIDE_BYTES}",
                    text.len(),
                    text.chars().take(32).collect::<String>()
                ),
            ));
        }
        let name = text.split('=').next().unwrap_or_default().trim();
        // The learner applies its job's freeze mask over the agent config's, so an override
        // of it would be replaced without a word (a FineTune's overrides refuse it as a
        // field that is not fine-tunable).
        if name == "freeze" && kind == "train" {
            return Err(ValidationError::invalid(
                &field,
                format!(
                    "'{text}': a Train job trains every component; to train with parts frozen, \
                     fine-tune its checkpoint with finetune.freeze (a Train job of 1 step saves \
                     the initial networks)"
                ),
            ));
        }
        if JOB_SET_FIELDS.contains(&name) {
            let fix = match kind {
                "train" => "use train.agent, train.task or train.seed",
                _ => {
                    "the checkpoint gives the agent and its shapes; use finetune.seed for the seed"
                }
            };
            return Err(ValidationError::invalid(
                &field,
                format!("'{text}' sets a field the job sets itself; {fix}"),
            ));
        }
    }
    Ok(())
}

fn validate_finetune(
    finetune: &pb::FineTuneJob,
    admission: &Admission,
) -> Result<TrainPlan, ValidationError> {
    let checkpoint = Checkpoint::read("finetune.checkpoint", &finetune.checkpoint, admission)?;
    let task = trainable_task("finetune.task", &finetune.task)?;
    let config = &checkpoint.config;
    // The device the checkpoint was trained on need not exist on this machine: a FineTune
    // may move it (`device=cpu`), and the tuned config is checked against this machine below.
    checked_config("finetune.checkpoint", config, &DEVICE_FORM_ONLY)?;
    check_shapes("finetune.task", task, config)?;
    let components = config.agent.components();
    for name in &finetune.freeze {
        if !components.contains(&name.as_str()) {
            return Err(ValidationError::invalid(
                "finetune.freeze",
                format!(
                    "unknown component '{name}'; a {} agent has: {}",
                    config.agent.name(),
                    components.join(", ")
                ),
            ));
        }
    }
    let steps = positive_steps("finetune.steps", finetune.steps)?;
    let max_updates = checkpoint
        .step
        .checked_add(steps)
        .filter(|&total| total <= MAX_TOML_INT)
        .ok_or_else(|| {
            ValidationError::invalid(
                "finetune.steps",
                format!(
                    "{steps} updates after the checkpoint's {} would pass {MAX_TOML_INT} (2^63 - 1)",
                    checkpoint.step
                ),
            )
        })?;
    let seed = checked_seed("finetune.seed", finetune.seed)?;
    if let Some(bar) = finetune.solve_return.filter(|b| !b.is_finite()) {
        return Err(ValidationError::invalid(
            "finetune.solve_return",
            format!("{bar} is not a finite return"),
        ));
    }
    let actors = actor_count("finetune.actors", finetune.actors, true)?;
    checked_overrides("finetune", &finetune.overrides)?;
    let tuned = config
        .with_fine_tune_overrides(&finetune.overrides)
        .map_err(|e| ValidationError::invalid("finetune.overrides", e.to_string()))?;
    checked_config("finetune.overrides", &tuned, &DEVICE_FORM_ONLY)?;
    // Only the device's presence is left to check; its place is where the device came from.
    if tuned.device == config.device {
        checked_config("finetune.checkpoint", &tuned, admission).map_err(|e| match e {
            ValidationError::Invalid { field, message } => ValidationError::Invalid {
                field,
                message: format!(
                    "{message} (the checkpoint was trained on '{}'; fine-tune it here with \
                         the override device=cpu)",
                    config.device
                ),
            },
            other => other,
        })?;
    } else {
        checked_config("finetune.overrides", &tuned, admission)?;
    }
    let mut overrides = overrides_of(&tuned);
    overrides.push(format!("seed={seed}"));
    Ok(TrainPlan {
        agent: config.agent,
        task,
        preset: BASE_PRESET.into(),
        overrides,
        max_updates,
        actors,
        seed,
        init_checkpoint: Some(checkpoint.path),
        freeze: finetune.freeze.clone(),
        solve_return: finetune.solve_return.or(task.solve_return),
        layout: checked_layout("finetune.layout", task, finetune.layout.as_deref())?,
        action_repeat: tuned.env_action_repeat(),
    })
}

/// Most episodes per suite entry of one Evaluate job.
pub const MAX_EVAL_EPISODES: i32 = 100;

fn validate_evaluate(
    evaluate: &pb::EvaluateJob,
    admission: &Admission,
) -> Result<EvalPlan, ValidationError> {
    let checkpoint = Checkpoint::read("evaluate.checkpoint", &evaluate.checkpoint, admission)?;
    // The evaluator acts on the CPU whatever device the checkpoint was trained on
    // (`hrl-eval`), so a checkpoint trained on a GPU evaluates on a CPU-only machine: only the
    // device's form is checked.
    checked_config("evaluate.checkpoint", &checkpoint.config, &DEVICE_FORM_ONLY)?;
    let Some(task) = catalog::task(&evaluate.suite) else {
        return Err(ValidationError::invalid(
            "evaluate.suite",
            format!(
                "unknown task '{}'; known: {}",
                evaluate.suite,
                catalog::task_names()
            ),
        ));
    };
    check_shapes("evaluate.suite", task, &checkpoint.config)?;
    if !(1..=MAX_EVAL_EPISODES).contains(&evaluate.episodes) {
        return Err(ValidationError::invalid(
            "evaluate.episodes",
            format!(
                "{} episodes; must be between 1 and {MAX_EVAL_EPISODES}",
                evaluate.episodes
            ),
        ));
    }
    let policy = match evaluate.policy.as_str() {
        "" | "sample" => "sample",
        "greedy" => "greedy",
        "sampled_goal_greedy_action" => "sampled_goal_greedy_action",
        other => {
            return Err(ValidationError::invalid(
                "evaluate.policy",
                format!(
                    "unknown policy '{other}'; known: sample (the default), greedy, \
                     sampled_goal_greedy_action"
                ),
            ))
        }
    };
    let layout = checked_layout("evaluate.layout", task, evaluate.layout.as_deref())?;
    // Episode e of every entry runs on an env seeded with seed + e.
    if evaluate.seed > MAX_TOML_INT - evaluate.episodes as u64 {
        return Err(ValidationError::invalid(
            "evaluate.seed",
            format!(
                "{} + {} episodes is above the largest seed, {MAX_TOML_INT} (2^63 - 1)",
                evaluate.seed, evaluate.episodes
            ),
        ));
    }
    Ok(EvalPlan {
        agent: checkpoint.config.agent,
        checkpoint: checkpoint.path,
        task,
        episodes: evaluate.episodes as u32,
        seed: evaluate.seed,
        policy,
        layout,
        action_repeat: checkpoint.config.env_action_repeat(),
    })
}

/// A job's custom layout: only navigation tasks take one, and it must pass the task
/// suite's grid rules (`crate::layout`) for the task's kind (a maze needs its 'G', a box
/// has none). Also the experiment file's check of the layouts its entries name.
pub(crate) fn checked_layout(
    field: &str,
    task: &TaskInfo,
    layout: Option<&str>,
) -> Result<Option<String>, ValidationError> {
    let Some(text) = layout else {
        return Ok(None);
    };
    let maze = match task.kind {
        catalog::TaskKind::Maze => true,
        catalog::TaskKind::Box => false,
        catalog::TaskKind::Speed => {
            return Err(ValidationError::invalid(
                field,
                format!(
                    "'{}' is not a navigation task and takes no layout; tasks that do: {}",
                    task.name,
                    catalog::navigation_task_names()
                ),
            ))
        }
    };
    crate::layout::check(text, maze)
        .map(|()| Some(text.to_string()))
        .map_err(|e| {
            ValidationError::invalid(
                field,
                format!(
                    "layout for '{}' ({}): {e}",
                    task.name,
                    if maze { "a maze" } else { "a box" }
                ),
            )
        })
}

/// The task's observation and action sizes must be those of the checkpoint's agent.
fn check_shapes(field: &str, task: &TaskInfo, config: &AgentConfig) -> Result<(), ValidationError> {
    if (config.action_size, config.proprio_size) != (task.action_size, task.proprio_size) {
        return Err(ValidationError::invalid(
            field,
            format!(
                "'{}' has {} actions and proprio size {}, but the checkpoint's agent has {} and {}",
                task.name,
                task.action_size,
                task.proprio_size,
                config.action_size,
                config.proprio_size
            ),
        ));
    }
    Ok(())
}

fn trainable_task(field: &str, name: &str) -> Result<&'static TaskInfo, ValidationError> {
    match catalog::task(name) {
        Some(task) if task.trainable => Ok(task),
        Some(task) => Err(ValidationError::invalid(
            field,
            format!(
                "'{}' is an evaluation-only task; tasks with a training distribution: {}",
                task.name,
                catalog::trainable_task_names()
            ),
        )),
        None => Err(ValidationError::invalid(
            field,
            format!("unknown task '{name}'; known: {}", catalog::task_names()),
        )),
    }
}

fn positive_steps(field: &str, steps: i64) -> Result<u64, ValidationError> {
    if steps < 1 {
        return Err(ValidationError::invalid(
            field,
            format!("{steps} learner updates; must be at least 1"),
        ));
    }
    Ok(steps as u64)
}

fn actor_count(field: &str, actors: i32, zero_is_one: bool) -> Result<u32, ValidationError> {
    match actors {
        0 if zero_is_one => Ok(1),
        1..=MAX_ACTORS => Ok(actors as u32),
        _ => Err(ValidationError::invalid(
            field,
            format!("{actors} actors; must be between 1 and {MAX_ACTORS}"),
        )),
    }
}

/// The preset that FineTune's overrides start from; every field is overridden.
const BASE_PRESET: &str = "tiny";

/// A readable checkpoint: its agent config and the learner step it was saved at.
struct Checkpoint {
    path: PathBuf,
    config: AgentConfig,
    step: u64,
}

impl Checkpoint {
    /// The checkpoint at `text` (relative paths resolve against the orchestrator's working
    /// directory), confined to `admission.data_dir`; its header alone is read.
    fn read(field: &str, text: &str, admission: &Admission) -> Result<Checkpoint, ValidationError> {
        if text.is_empty() {
            return Err(ValidationError::invalid(
                field,
                "missing; give the path of a step-N.ckpt file",
            ));
        }
        // One answer for every path refused before it is read, whatever the reason.
        let not_found = || ValidationError::NotFound {
            field: field.into(),
            message: match &admission.data_dir {
                Some(dir) => format!(
                    "no checkpoint file at {text} inside the data directory {}",
                    dir.display()
                ),
                None => format!("no checkpoint file at {text}"),
            },
        };
        let path = std::fs::canonicalize(text).map_err(|_| not_found())?;
        let inside = admission
            .data_dir
            .as_ref()
            .is_none_or(|dir| path.starts_with(dir));
        if !inside || !path.is_file() {
            return Err(not_found());
        }
        let header = hrl_agent::read_checkpoint_header(&path).map_err(|e| {
            ValidationError::invalid(field, format!("{text} is not a checkpoint: {e}"))
        })?;
        Ok(Checkpoint {
            path,
            config: header.config,
            step: header.step,
        })
    }
}

/// Dotted overrides that turn [`BASE_PRESET`] into exactly `config`: one per leaf field.
pub fn overrides_of(config: &AgentConfig) -> Vec<String> {
    fn leaves(prefix: &str, value: &toml::Value, out: &mut Vec<String>) {
        match value {
            toml::Value::Table(table) => {
                for (key, value) in table {
                    let name = if prefix.is_empty() {
                        key.clone()
                    } else {
                        format!("{prefix}.{key}")
                    };
                    leaves(&name, value, out);
                }
            }
            leaf => out.push(format!("{prefix}={leaf}")),
        }
    }
    let mut out = Vec::new();
    if let Ok(value) = toml::Value::try_from(config) {
        leaves("", &value, &mut out);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn train() -> pb::TrainJob {
        pb::TrainJob {
            agent: "dreamerv3".into(),
            task: "walker_speed".into(),
            preset: "tiny".into(),
            overrides: Vec::new(),
            steps: 10,
            actors: 1,
            seed: 5,
            ..Default::default()
        }
    }

    fn spec(kind: pb::job_spec::Kind) -> pb::JobSpec {
        pb::JobSpec { kind: Some(kind) }
    }

    fn field_of(e: ValidationError) -> String {
        match e {
            ValidationError::Invalid { field, .. } | ValidationError::NotFound { field, .. } => {
                field
            }
        }
    }

    fn train_plan(plan: JobPlan) -> TrainPlan {
        match plan {
            JobPlan::Train(plan) => plan,
            other => panic!("not a training plan: {other:?}"),
        }
    }

    #[test]
    fn a_valid_train_job_gets_the_task_sizes_and_seed() {
        let plan = train_plan(validate(Some(&spec(pb::job_spec::Kind::Train(train())))).unwrap());
        assert_eq!(plan.task.name, "walker_speed");
        assert_eq!(plan.max_updates, 10);
        assert_eq!(plan.actors, 1);
        let config = AgentConfig::preset(&plan.preset, &plan.overrides).unwrap();
        assert_eq!(
            (config.action_size, config.proprio_size, config.seed),
            (6, 0, 5)
        );
    }

    #[test]
    fn every_bad_train_field_is_named() {
        let cases: Vec<(&str, pb::TrainJob)> = vec![
            (
                "train.agent",
                pb::TrainJob {
                    agent: "dreamer".into(),
                    ..train()
                },
            ),
            (
                "train.task",
                pb::TrainJob {
                    task: "walker_sped".into(),
                    ..train()
                },
            ),
            (
                "train.task",
                pb::TrainJob {
                    task: "ant_lmaze".into(),
                    ..train()
                },
            ),
            (
                "train.preset",
                pb::TrainJob {
                    preset: "huge".into(),
                    ..train()
                },
            ),
            (
                "train.steps",
                pb::TrainJob {
                    steps: 0,
                    ..train()
                },
            ),
            (
                "train.steps",
                pb::TrainJob {
                    steps: -5,
                    ..train()
                },
            ),
            (
                "train.actors",
                pb::TrainJob {
                    actors: -1,
                    ..train()
                },
            ),
            (
                "train.overrides",
                pb::TrainJob {
                    overrides: vec!["rssm.detr=3".into()],
                    ..train()
                },
            ),
            (
                "train.overrides",
                pb::TrainJob {
                    overrides: vec!["action_size=3".into()],
                    ..train()
                },
            ),
            // The learner's own (empty) mask would replace it.
            (
                "train.overrides",
                pb::TrainJob {
                    overrides: vec!["freeze=[\"actor\", \"critic\"]".into()],
                    ..train()
                },
            ),
        ];
        for (field, job) in cases {
            let e = validate(Some(&spec(pb::job_spec::Kind::Train(job.clone())))).unwrap_err();
            let message = e.to_string();
            assert_eq!(field_of(e), field, "{job:?}: {message}");
        }
        let e = validate(Some(&spec(pb::job_spec::Kind::Train(pb::TrainJob {
            task: "walker_sped".into(),
            ..train()
        }))))
        .unwrap_err();
        assert!(
            e.to_string()
                .contains("known: walker_speed, quadruped_speed"),
            "{e}"
        );
        let e = validate(Some(&spec(pb::job_spec::Kind::Train(pb::TrainJob {
            overrides: vec!["freeze=[\"wm\"]".into()],
            ..train()
        }))))
        .unwrap_err();
        assert!(e.to_string().contains("finetune.freeze"), "{e}");
        assert_eq!(field_of(validate(None).unwrap_err()), "spec");
    }

    /// The server's admission on a data directory with no CUDA device.
    fn server(data_dir: &Path) -> Admission {
        Admission::server(data_dir, 0).unwrap()
    }

    fn train_error(job: pb::TrainJob, admission: &Admission) -> String {
        let e = validate_with(Some(&spec(pb::job_spec::Kind::Train(job))), admission).unwrap_err();
        assert_eq!(
            tonic::Status::from(e.clone()).code(),
            tonic::Code::InvalidArgument
        );
        e.to_string()
    }

    #[test]
    fn the_agent_config_is_checked_in_full_and_its_size_capped_before_anything_is_stored() {
        let dir = tempfile::tempdir().unwrap();
        let admission = server(dir.path());
        let with = |overrides: &[&str]| pb::TrainJob {
            overrides: overrides.iter().map(|s| s.to_string()).collect(),
            ..train()
        };
        for (overrides, expected) in [
            (vec!["rssm.classes=1"], "train.overrides: config field 'rssm.classes' = 1 is invalid: must be >= 2"),
            (vec!["rssm.unimix=1.5"], "train.overrides: config field 'rssm.unimix' = 1.5"),
            (
                vec!["device=cuda:7"],
                "train.overrides: config field 'device' = 'cuda:7' is invalid: this machine has 0 CUDA",
            ),
            (vec!["device=tpu"], "train.overrides: config field 'device' = 'tpu'"),
            (vec!["rssm.deter=200000"], "train.overrides: the model would have about"),
            (vec!["encoder.cnn_depth=4096"], "train.overrides: the model would have about"),
        ] {
            let message = train_error(with(&overrides), &admission);
            assert!(message.starts_with(expected), "{overrides:?}: {message}");
        }
        let director = pb::TrainJob {
            agent: "director".into(),
            overrides: vec!["director.goal_horizon=0".into()],
            ..train()
        };
        let message = train_error(director, &admission);
        assert!(
            message.starts_with(
                "train.overrides: config field 'director.goal_horizon' = 0 is invalid: must be >= 1"
            ),
            "{message}"
        );
        // The client-side check does not know the server's devices, only the form.
        validate(Some(&spec(pb::job_spec::Kind::Train(with(&[
            "device=cuda:7",
        ])))))
        .unwrap();
        // Override count and length.
        let many: Vec<String> = (0..=MAX_OVERRIDES)
            .map(|_| "rssm.deter=64".to_string())
            .collect();
        let message = train_error(
            pb::TrainJob {
                overrides: many,
                ..train()
            },
            &admission,
        );
        assert!(message.contains("257 overrides; at most 256"), "{message}");
        let long = format!("device={}", "x".repeat(MAX_OVERRIDE_BYTES));
        let message = train_error(with(&[&long]), &admission);
        assert!(message.contains("bytes ('device=xxx"), "{message}");
        // Under the caps, a Director small job passes.
        let ok = pb::TrainJob {
            agent: "director".into(),
            preset: "small".into(),
            ..train()
        };
        validate_with(Some(&spec(pb::job_spec::Kind::Train(ok))), &admission).unwrap();
    }

    #[test]
    fn seeds_and_step_totals_must_fit_the_processes_integers() {
        let dir = tempfile::tempdir().unwrap();
        let admission = server(dir.path());
        let message = train_error(
            pb::TrainJob {
                seed: 1 << 63,
                ..train()
            },
            &admission,
        );
        assert!(
            message.starts_with("train.seed: 9223372036854775808 is above"),
            "{message}"
        );
        let plan = validate_with(
            Some(&spec(pb::job_spec::Kind::Train(pb::TrainJob {
                seed: i64::MAX as u64,
                ..train()
            }))),
            &admission,
        )
        .unwrap();
        assert_eq!(train_plan(plan).seed, i64::MAX as u64);

        let path = dir.path().join("step-0.ckpt");
        let config =
            AgentConfig::preset("tiny", &["action_size=6", "proprio_size=0", "seed=2"]).unwrap();
        hrl_agent::build(config).unwrap().save(&path).unwrap();
        let finetune = |steps: i64, seed: u64| pb::FineTuneJob {
            checkpoint: path.display().to_string(),
            task: "walker_speed".into(),
            steps,
            seed,
            ..Default::default()
        };
        let check = |job: pb::FineTuneJob| {
            validate_with(Some(&spec(pb::job_spec::Kind::Finetune(job))), &admission)
        };
        // The checkpoint is at step 0: i64::MAX updates fit, a seed of 2^63 does not.
        assert_eq!(
            train_plan(check(finetune(i64::MAX, 0)).unwrap()).max_updates,
            i64::MAX as u64
        );
        let e = check(finetune(5, 1 << 63)).unwrap_err();
        assert_eq!(field_of(e), "finetune.seed");
        let evaluate = |seed: u64| pb::EvaluateJob {
            checkpoint: path.display().to_string(),
            suite: "walker_speed".into(),
            episodes: 10,
            seed,
            ..Default::default()
        };
        let check = |job: pb::EvaluateJob| {
            validate_with(Some(&spec(pb::job_spec::Kind::Evaluate(job))), &admission)
        };
        let e = check(evaluate(i64::MAX as u64 - 5)).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("evaluate.seed: 9223372036854775802 + 10 episodes"),
            "{e}"
        );
        check(evaluate(i64::MAX as u64 - 10)).unwrap();
    }

    #[test]
    fn checkpoints_outside_the_data_directory_get_the_answer_of_a_missing_one() {
        let data = tempfile::tempdir().unwrap();
        let elsewhere = tempfile::tempdir().unwrap();
        let config =
            AgentConfig::preset("tiny", &["action_size=6", "proprio_size=0", "seed=2"]).unwrap();
        let agent = hrl_agent::build(config).unwrap();
        let inside = data.path().join("jobs/job-1/step-0.ckpt");
        std::fs::create_dir_all(inside.parent().unwrap()).unwrap();
        agent.save(&inside).unwrap();
        let outside = elsewhere.path().join("step-0.ckpt");
        agent.save(&outside).unwrap();
        // A symlink inside that points outside, and a `..` walk out.
        let link = data.path().join("jobs/job-1/escape.ckpt");
        std::os::unix::fs::symlink(&outside, &link).unwrap();
        let walk = data
            .path()
            .join("jobs/job-1/../../")
            .join(outside.strip_prefix("/").unwrap().to_path_buf());
        let missing_outside = elsewhere.path().join("none.ckpt");
        let missing_inside = data.path().join("jobs/none.ckpt");
        let admission = server(data.path());
        let evaluate = |path: &Path| pb::EvaluateJob {
            checkpoint: path.display().to_string(),
            suite: "walker_speed".into(),
            episodes: 1,
            ..Default::default()
        };
        let check = |path: &Path| {
            validate_with(
                Some(&spec(pb::job_spec::Kind::Evaluate(evaluate(path)))),
                &admission,
            )
        };
        let plan = check(&inside).unwrap();
        let JobPlan::Evaluate(plan) = plan else {
            panic!("{plan:?}")
        };
        assert_eq!(plan.checkpoint, std::fs::canonicalize(&inside).unwrap());
        let data_dir = std::fs::canonicalize(data.path()).unwrap();
        for path in [
            &outside,
            &link,
            &walk,
            &missing_outside,
            &missing_inside,
            data.path(),
        ] {
            let e = check(path).unwrap_err();
            assert_eq!(
                e,
                ValidationError::NotFound {
                    field: "evaluate.checkpoint".into(),
                    message: format!(
                        "no checkpoint file at {} inside the data directory {}",
                        path.display(),
                        data_dir.display()
                    ),
                },
                "{}",
                path.display()
            );
        }
        // Inside, a file that is not a checkpoint is named as such.
        let junk = data.path().join("jobs/junk.ckpt");
        std::fs::write(&junk, b"not a checkpoint").unwrap();
        let e = check(&junk).unwrap_err();
        assert!(
            matches!(&e, ValidationError::Invalid { .. })
                && e.to_string().contains("is not a checkpoint"),
            "{e}"
        );
    }

    #[test]
    fn a_missing_checkpoint_is_not_found_and_names_the_field() {
        let finetune = pb::FineTuneJob {
            checkpoint: "/nonexistent/step-3.ckpt".into(),
            task: "walker_speed".into(),
            freeze: vec!["wm".into()],
            steps: 5,
            ..Default::default()
        };
        let e = validate(Some(&spec(pb::job_spec::Kind::Finetune(finetune)))).unwrap_err();
        assert!(
            matches!(&e, ValidationError::NotFound { field, .. } if field == "finetune.checkpoint"),
            "{e}"
        );
        assert_eq!(tonic::Status::from(e).code(), tonic::Code::NotFound);
        let evaluate = pb::EvaluateJob {
            checkpoint: "/nonexistent/step-3.ckpt".into(),
            suite: "walker_speed".into(),
            episodes: 1,
            ..Default::default()
        };
        let e = validate(Some(&spec(pb::job_spec::Kind::Evaluate(evaluate)))).unwrap_err();
        assert_eq!(field_of(e), "evaluate.checkpoint");
    }

    /// Rewrites the config TOML in a checkpoint's safetensors header (`device = ...`), as if
    /// it had been written on another machine; the tensor data and its checksum stay.
    fn set_checkpoint_device(path: &std::path::Path, device: &str) {
        let bytes = std::fs::read(path).unwrap();
        let len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let mut header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + len]).unwrap();
        let config = header["__metadata__"]["config"]
            .as_str()
            .unwrap()
            .to_string();
        let config = config.replace("device = \"cpu\"", &format!("device = \"{device}\""));
        assert!(config.contains(device), "the config names its device");
        header["__metadata__"]["config"] = serde_json::Value::String(config);
        let mut text = serde_json::to_vec(&header).unwrap();
        // safetensors pads the header with spaces to a multiple of 8 bytes.
        while text.len() % 8 != 0 {
            text.push(b' ');
        }
        let mut out = (text.len() as u64).to_le_bytes().to_vec();
        out.extend_from_slice(&text);
        out.extend_from_slice(&bytes[8 + len..]);
        std::fs::write(path, out).unwrap();
    }

    #[test]
    fn a_checkpoint_trained_on_a_gpu_is_fine_tuned_on_a_cpu_machine_with_device_cpu() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("step-0.ckpt");
        let config =
            AgentConfig::preset("tiny", &["action_size=6", "proprio_size=0", "seed=2"]).unwrap();
        hrl_agent::build(config).unwrap().save(&path).unwrap();
        set_checkpoint_device(&path, "cuda:0");
        assert_eq!(
            hrl_agent::read_checkpoint_config(&path).unwrap().device,
            "cuda:0"
        );
        let cpu_only = Admission {
            data_dir: None,
            cuda_devices: Some(0),
        };
        let mut job = pb::FineTuneJob {
            checkpoint: path.display().to_string(),
            task: "walker_speed".into(),
            steps: 3,
            seed: 2,
            ..Default::default()
        };
        let e = validate_with(
            Some(&spec(pb::job_spec::Kind::Finetune(job.clone()))),
            &cpu_only,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.starts_with("finetune.checkpoint: config field 'device' = 'cuda:0' is invalid")
                && e.contains("the override device=cpu"),
            "{e}"
        );
        job.overrides = vec!["device=\"cpu\"".into()];
        let plan = train_plan(
            validate_with(Some(&spec(pb::job_spec::Kind::Finetune(job))), &cpu_only).unwrap(),
        );
        let planned = AgentConfig::preset(&plan.preset, &plan.overrides).unwrap();
        assert_eq!(planned.device, "cpu");
    }

    #[test]
    fn a_checkpoint_trained_on_a_gpu_is_evaluated_on_a_cpu_machine() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("step-0.ckpt");
        let config =
            AgentConfig::preset("tiny", &["action_size=6", "proprio_size=0", "seed=2"]).unwrap();
        hrl_agent::build(config).unwrap().save(&path).unwrap();
        let cpu_only = Admission {
            data_dir: None,
            cuda_devices: Some(0),
        };
        // A copy of the checkpoint whose header says it was written on `device`.
        let evaluate = |device: &str| {
            let checkpoint = dir.path().join(format!("{device}.ckpt"));
            std::fs::copy(&path, &checkpoint).unwrap();
            set_checkpoint_device(&checkpoint, device);
            pb::EvaluateJob {
                checkpoint: checkpoint.display().to_string(),
                suite: "walker_speed".into(),
                episodes: 1,
                ..Default::default()
            }
        };
        let plan = validate_with(
            Some(&spec(pb::job_spec::Kind::Evaluate(evaluate("cuda:0")))),
            &cpu_only,
        )
        .unwrap();
        let JobPlan::Evaluate(plan) = plan else {
            panic!("an Evaluate job plans an evaluation: {plan:?}")
        };
        // What hrl-eval then does: the checkpoint's config on the CPU, its weights loaded.
        let mut config = hrl_agent::read_checkpoint_config(&plan.checkpoint).unwrap();
        assert_eq!(config.device, "cuda:0");
        config.device = "cpu".into();
        let mut agent = hrl_agent::build(config).unwrap();
        agent.load(&plan.checkpoint).unwrap();
        assert_eq!(agent.step(), 0);
        // A device that is no device at all is still refused, naming the field.
        let e = validate_with(
            Some(&spec(pb::job_spec::Kind::Evaluate(evaluate("tpu:0")))),
            &cpu_only,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.starts_with("evaluate.checkpoint: config field 'device' = 'tpu:0' is invalid"),
            "{e}"
        );
    }

    #[test]
    fn evaluations_and_fine_tunings_act_at_their_checkpoints_action_repeat() {
        let dir = tempfile::tempdir().unwrap();
        for (overrides, repeat) in [
            (vec!["agent=\"director\""], 1),
            (vec!["agent=\"director\"", "action_repeat=3"], 3),
            (vec![], 2),
        ] {
            let path = dir.path().join(format!("step-{repeat}.ckpt"));
            let mut all = vec!["action_size=2", "proprio_size=4"];
            all.extend(overrides);
            let config = AgentConfig::preset("tiny", &all).unwrap();
            hrl_agent::build(config).unwrap().save(&path).unwrap();
            let checkpoint = path.display().to_string();
            let evaluate = pb::EvaluateJob {
                checkpoint: checkpoint.clone(),
                suite: "point_box9".into(),
                episodes: 1,
                ..Default::default()
            };
            match validate(Some(&spec(pb::job_spec::Kind::Evaluate(evaluate)))).unwrap() {
                JobPlan::Evaluate(plan) => assert_eq!(plan.action_repeat, repeat, "{all:?}"),
                other => panic!("{other:?}"),
            }
            let finetune = pb::FineTuneJob {
                checkpoint,
                task: "point_box5".into(),
                steps: 1,
                ..Default::default()
            };
            let plan =
                train_plan(validate(Some(&spec(pb::job_spec::Kind::Finetune(finetune)))).unwrap());
            assert_eq!(plan.action_repeat, repeat, "{all:?}");
        }
    }

    #[test]
    fn finetune_of_a_real_checkpoint_checks_task_and_freeze_and_keeps_its_config() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("step-0.ckpt");
        let config =
            AgentConfig::preset("tiny", &["action_size=6", "proprio_size=0", "seed=2"]).unwrap();
        hrl_agent::build(config.clone())
            .unwrap()
            .save(&path)
            .unwrap();
        let finetune = |task: &str, freeze: &[&str]| pb::FineTuneJob {
            checkpoint: path.display().to_string(),
            task: task.into(),
            freeze: freeze.iter().map(|f| f.to_string()).collect(),
            steps: 7,
            actors: 0,
            seed: 2,
            solve_return: None,
            ..Default::default()
        };
        let plan = train_plan(
            validate(Some(&spec(pb::job_spec::Kind::Finetune(finetune(
                "walker_speed",
                &["wm"],
            )))))
            .unwrap(),
        );
        assert_eq!(plan.init_checkpoint.as_deref(), Some(path.as_path()));
        assert_eq!(plan.freeze, ["wm"]);
        assert_eq!((plan.max_updates, plan.actors), (7, 1));
        assert_eq!(
            plan.solve_return, None,
            "walker_speed has no solve criterion of its own"
        );
        let mut given = finetune("walker_speed", &[]);
        given.solve_return = Some(-5.0);
        let plan =
            train_plan(validate(Some(&spec(pb::job_spec::Kind::Finetune(given.clone())))).unwrap());
        assert_eq!(plan.solve_return, Some(-5.0));
        given.solve_return = Some(f64::NAN);
        let e = validate(Some(&spec(pb::job_spec::Kind::Finetune(given)))).unwrap_err();
        assert_eq!(field_of(e), "finetune.solve_return");
        assert_eq!(
            AgentConfig::preset(&plan.preset, &plan.overrides).unwrap(),
            config
        );

        // Overrides that keep the checkpoint's networks reach the plan; others are refused
        // by field, and so are the job's own fields and a device this machine lacks.
        let mut tuned = finetune("walker_speed", &["wm"]);
        tuned.overrides = vec!["actor_opt.lr=1e-4".into(), "imagination.horizon=8".into()];
        let plan =
            train_plan(validate(Some(&spec(pb::job_spec::Kind::Finetune(tuned.clone())))).unwrap());
        let planned = AgentConfig::preset(&plan.preset, &plan.overrides).unwrap();
        assert_eq!(
            (planned.actor_opt.lr, planned.imagination.horizon),
            (1e-4, 8)
        );
        assert_eq!(
            planned
                .with_overrides(&["actor_opt.lr=3e-5", "imagination.horizon=15"])
                .unwrap(),
            config,
            "nothing else of the checkpoint's config changed"
        );
        for (overrides, expected) in [
            (
                vec!["rssm.deter=128"],
                "finetune.overrides: config field 'rssm.deter' cannot change",
            ),
            (
                vec!["seed=4"],
                "finetune.overrides: 'seed=4' sets a field the job sets itself",
            ),
            (
                vec!["action_repeat=1"],
                "finetune.overrides: config field 'action_repeat' cannot change",
            ),
            (
                vec!["device=cuda:7"],
                "finetune.overrides: config field 'device' = 'cuda:7' is invalid",
            ),
            (
                vec!["model_opt.lr=fast"],
                "finetune.overrides: config TOML does not parse",
            ),
        ] {
            tuned.overrides = overrides.iter().map(|s| s.to_string()).collect();
            let message = validate_with(
                Some(&spec(pb::job_spec::Kind::Finetune(tuned.clone()))),
                &server(dir.path()),
            )
            .unwrap_err()
            .to_string();
            assert!(message.starts_with(expected), "{overrides:?}: {message}");
        }

        let e = validate(Some(&spec(pb::job_spec::Kind::Finetune(finetune(
            "walker_speed",
            &["worker"],
        )))))
        .unwrap_err();
        assert!(
            e.to_string()
                .contains("a dreamerv3 agent has: wm, actor, critic"),
            "{e}"
        );
        assert_eq!(field_of(e), "finetune.freeze");
        let e = validate(Some(&spec(pb::job_spec::Kind::Finetune(finetune(
            "quadruped_speed",
            &[],
        )))))
        .unwrap_err();
        assert_eq!(field_of(e), "finetune.task");
        let evaluate = |suite: &str, episodes: i32| pb::EvaluateJob {
            checkpoint: path.display().to_string(),
            suite: suite.into(),
            episodes,
            seed: 3,
            ..Default::default()
        };
        let plan = validate(Some(&spec(pb::job_spec::Kind::Evaluate(evaluate(
            "walker_speed",
            2,
        )))))
        .unwrap();
        let JobPlan::Evaluate(plan) = plan else {
            panic!("{plan:?}")
        };
        assert_eq!(
            (plan.agent, plan.task.name, plan.episodes, plan.seed),
            (hrl_agent::AgentKind::Dreamerv3, "walker_speed", 2, 3)
        );
        assert_eq!(plan.checkpoint, path);
        for (suite, episodes, field) in [
            ("ant_lmaze", 1, "evaluate.suite"),
            ("walker_sped", 1, "evaluate.suite"),
            ("walker_speed", 0, "evaluate.episodes"),
            ("walker_speed", 101, "evaluate.episodes"),
        ] {
            let e = validate(Some(&spec(pb::job_spec::Kind::Evaluate(evaluate(
                suite, episodes,
            )))))
            .unwrap_err();
            assert_eq!(field_of(e), field, "{suite} {episodes}");
        }
    }

    #[test]
    fn overrides_of_a_config_rebuild_it_exactly() {
        let config =
            AgentConfig::preset("small", &["action_size=12", "seed=9", "freeze=[\"wm\"]"]).unwrap();
        let rebuilt = AgentConfig::preset(BASE_PRESET, &overrides_of(&config)).unwrap();
        assert_eq!(rebuilt, config);
    }
}
