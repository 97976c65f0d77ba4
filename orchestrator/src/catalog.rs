//! What a job may name: the tasks of `hrl_envs` and the agents of `hrl-agent`.
//!
//! The task table mirrors `hrl_envs.describe(name)` (envs/hrl_envs/specs.py) so that the
//! orchestrator validates a request without starting Python; a test of `hrl_envs` is the
//! source of truth, and a task added there must be added here too.

/// One task of the suite, with the sizes an agent for it needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TaskInfo {
    pub name: &'static str,
    pub action_size: usize,
    pub proprio_size: usize,
    /// Whether the task has a training distribution (`mode = "train"`).
    pub trainable: bool,
    /// Fine-tuning's solve criterion: an episode return above this (DESIGN.md section 6).
    pub solve_return: Option<f64>,
}

/// Ant proprioception: `hrl_envs.specs.ANT_PROPRIO_SIZE`.
const ANT_PROPRIO_SIZE: usize = 153;

pub const TASKS: &[TaskInfo] = &[
    TaskInfo {
        name: "walker_speed",
        action_size: 6,
        proprio_size: 0,
        trainable: true,
        solve_return: None,
    },
    TaskInfo {
        name: "quadruped_speed",
        action_size: 12,
        proprio_size: 0,
        trainable: true,
        solve_return: None,
    },
    TaskInfo {
        name: "ant_box5",
        action_size: 8,
        proprio_size: ANT_PROPRIO_SIZE,
        trainable: true,
        solve_return: None,
    },
    TaskInfo {
        name: "ant_box9",
        action_size: 8,
        proprio_size: ANT_PROPRIO_SIZE,
        trainable: false,
        solve_return: None,
    },
    TaskInfo {
        name: "ant_lmaze",
        action_size: 8,
        proprio_size: ANT_PROPRIO_SIZE,
        trainable: false,
        solve_return: None,
    },
    TaskInfo {
        name: "ant_smaze",
        action_size: 8,
        proprio_size: ANT_PROPRIO_SIZE,
        trainable: true,
        solve_return: Some(-10000.0),
    },
];

pub fn task(name: &str) -> Option<&'static TaskInfo> {
    TASKS.iter().find(|t| t.name == name)
}

pub fn task_names() -> String {
    TASKS.iter().map(|t| t.name).collect::<Vec<_>>().join(", ")
}

pub fn trainable_task_names() -> String {
    TASKS
        .iter()
        .filter(|t| t.trainable)
        .map(|t| t.name)
        .collect::<Vec<_>>()
        .join(", ")
}

/// `hrl_agent::AgentKind` by its config name.
pub fn agent_kind(name: &str) -> Option<hrl_agent::AgentKind> {
    [
        hrl_agent::AgentKind::Dreamerv3,
        hrl_agent::AgentKind::Director,
    ]
    .into_iter()
    .find(|kind| kind.name() == name)
}

/// Env steps per agent step on DMC: DreamerV3 uses 2, Director 1 (DESIGN.md section 5).
pub fn action_repeat(kind: hrl_agent::AgentKind) -> u32 {
    match kind {
        hrl_agent::AgentKind::Dreamerv3 => 2,
        hrl_agent::AgentKind::Director => 1,
    }
}
