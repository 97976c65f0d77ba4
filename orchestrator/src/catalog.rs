//! What a job may name: the tasks of `hrl_envs` and the agents of `hrl-agent`.
//!
//! The task table mirrors `hrl_envs.describe(name)` (envs/hrl_envs/specs.py) so that the
//! orchestrator validates a request without starting Python. `hrl_envs` is the source of
//! truth: the test `the_catalog_matches_hrl_envs_describe` asks the project venv's Python
//! for every task and fails when a task, a size, a mode or a training range differs.

/// What a task's evaluation reports (DESIGN.md sections 6 and 7).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TaskKind {
    /// Locomotion at a target speed: return and `mean_abs_speed_error` per suite entry.
    Speed,
    /// An open box whose target re-spawns: targets reached per episode.
    Box,
    /// A maze with one fixed target: success rate (with its count) and steps to first reach
    /// over the successful episodes only.
    Maze,
}

/// The range a task parameter is drawn from in training (`hrl_envs` train mode).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrainRange {
    pub param: &'static str,
    pub low: f64,
    pub high: f64,
}

/// One task of the suite, with the sizes an agent for it needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TaskInfo {
    pub name: &'static str,
    pub kind: TaskKind,
    pub action_size: usize,
    pub proprio_size: usize,
    /// Whether the task has a training distribution (`mode = "train"`).
    pub trainable: bool,
    /// The training distribution of the task's parameter, where it has one (the speed
    /// tasks' `v_target`); zero-shot plots shade it.
    pub train_range: Option<TrainRange>,
    /// The solve criterion: an episode return above this (DESIGN.md section 6). FineTune
    /// jobs record the step of the first such episode; `hrl results` and the experiment
    /// reports give the env steps until the moving mean of the training return crosses it.
    pub solve_return: Option<f64>,
}

/// The sizes a body gives a navigation task's agent.
#[derive(Clone, Copy)]
struct Body {
    action_size: usize,
    proprio_size: usize,
}

/// The locomotion Ant: 8 actuators; proprio `hrl_envs.specs.ANT_PROPRIO_SIZE`.
const ANT: Body = Body {
    action_size: 8,
    proprio_size: 153,
};

/// The point body of the proxy tasks: 2 actions; proprio `hrl_envs.specs.POINT_PROPRIO_SIZE`.
const POINT: Body = Body {
    action_size: 2,
    proprio_size: POINT_PROPRIO_SIZE,
};

/// `hrl_envs.specs.POINT_PROPRIO_LAYOUT`: forward and sideways velocity, yaw rate, wall
/// touch.
const POINT_PROPRIO_SIZE: usize = 4;

/// ant_smaze's solve criterion (DESIGN.md section 6): -10000 over its 3000-step episodes.
/// With the eval reward (-8 per env step, -0.5 while touching the target) an episode beats
/// it only by touching the target for more than 62% of its steps (14000 of the 22500
/// reward units between never and always touching).
const ANT_SMAZE_SOLVE_RETURN: f64 = -10000.0;
const ANT_NAV_EPISODE_ENV_STEPS: f64 = 3000.0;

/// Env steps of a point maze episode (eval mode, and train mode, which fine-tunes with the
/// eval reward): `hrl_envs.specs._POINT_BODY.eval_steps`, 500 at 10 Hz. point_smaze's solve
/// return is so -10000 x 500 / 3000 = -1666.67.
const POINT_NAV_EPISODE_ENV_STEPS: f64 = 500.0;

/// A navigation task of `body`; a maze with `solve` gets the solve criterion that asks for
/// the same fraction of its episode on the target as ant_smaze's -10000 does.
const fn nav(
    name: &'static str,
    kind: TaskKind,
    body: Body,
    trainable: bool,
    solve_episode_env_steps: Option<f64>,
) -> TaskInfo {
    TaskInfo {
        name,
        kind,
        action_size: body.action_size,
        proprio_size: body.proprio_size,
        trainable,
        train_range: None,
        solve_return: match solve_episode_env_steps {
            Some(steps) => Some(ANT_SMAZE_SOLVE_RETURN * (steps / ANT_NAV_EPISODE_ENV_STEPS)),
            None => None,
        },
    }
}

pub const TASKS: &[TaskInfo] = &[
    TaskInfo {
        name: "walker_speed",
        kind: TaskKind::Speed,
        action_size: 6,
        proprio_size: 0,
        trainable: true,
        train_range: Some(TrainRange {
            param: "v_target",
            low: 1.0,
            high: 3.0,
        }),
        solve_return: None,
    },
    TaskInfo {
        name: "quadruped_speed",
        kind: TaskKind::Speed,
        action_size: 12,
        proprio_size: 0,
        trainable: true,
        train_range: Some(TrainRange {
            param: "v_target",
            low: 0.5,
            high: 1.5,
        }),
        solve_return: None,
    },
    nav("ant_box5", TaskKind::Box, ANT, true, None),
    nav("ant_box9", TaskKind::Box, ANT, false, None),
    nav("ant_lmaze", TaskKind::Maze, ANT, false, None),
    nav(
        "ant_smaze",
        TaskKind::Maze,
        ANT,
        true,
        Some(ANT_NAV_EPISODE_ENV_STEPS),
    ),
    nav("point_box5", TaskKind::Box, POINT, true, None),
    nav("point_box9", TaskKind::Box, POINT, false, None),
    nav("point_lmaze", TaskKind::Maze, POINT, false, None),
    nav(
        "point_smaze",
        TaskKind::Maze,
        POINT,
        true,
        Some(POINT_NAV_EPISODE_ENV_STEPS),
    ),
    // box5 whose training reward also pays `hrl_envs.specs.NAV_TOUCH_BONUS` per touch
    // (docs/learning/point_box5_oracle/: the plain reward punishes touching).
    nav("ant_box5_touch", TaskKind::Box, ANT, true, None),
    nav("point_box5_touch", TaskKind::Box, POINT, true, None),
];

pub fn task(name: &str) -> Option<&'static TaskInfo> {
    TASKS.iter().find(|t| t.name == name)
}

/// The names of the tasks that `keep` keeps, comma-separated (for messages).
fn names_where(keep: impl Fn(&TaskInfo) -> bool) -> String {
    TASKS
        .iter()
        .filter(|t| keep(t))
        .map(|t| t.name)
        .collect::<Vec<_>>()
        .join(", ")
}

pub fn task_names() -> String {
    names_where(|_| true)
}

pub fn trainable_task_names() -> String {
    names_where(|t| t.trainable)
}

/// The tasks that take a `layout` (box and maze navigation).
pub fn navigation_task_names() -> String {
    names_where(|t| t.kind != TaskKind::Speed)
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

/// Env steps per agent step of a Train job of `agent` with `preset` and `overrides`: its
/// config's `action_repeat`, else the agent's default (DreamerV3 2, Director 1, DESIGN.md
/// section 5); also the default where they make no config (submission reports that).
pub fn action_repeat(agent: hrl_agent::AgentKind, preset: &str, overrides: &[String]) -> u32 {
    let mut all = vec![format!("agent=\"{}\"", agent.name())];
    all.extend(overrides.iter().cloned());
    hrl_agent::AgentConfig::preset(preset, &all)
        .map_or(agent.default_action_repeat(), |c| c.env_action_repeat())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `{name: describe(name)}` for every task of `hrl_envs`, from the venv's Python
    /// (`PYO3_PYTHON` and `HRL_ENVS_PATH`, written by `make setup` into .cargo/config.toml).
    fn described() -> serde_json::Map<String, serde_json::Value> {
        let python = std::env::var("PYO3_PYTHON")
            .expect("PYO3_PYTHON names the venv's python: run `make setup`");
        let envs =
            std::env::var("HRL_ENVS_PATH").expect("HRL_ENVS_PATH names envs/: run `make setup`");
        let output = std::process::Command::new(&python)
            .env("PYTHONPATH", &envs)
            .args([
                "-c",
                "import json, hrl_envs; print(json.dumps({n: hrl_envs.describe(n) for n in hrl_envs.TASK_NAMES}))",
            ])
            .output()
            .unwrap_or_else(|e| panic!("cannot run {python}: {e}"));
        assert!(
            output.status.success(),
            "{python}: {}",
            String::from_utf8_lossy(&output.stderr)
        );
        serde_json::from_slice(&output.stdout).expect("describe() is JSON")
    }

    #[test]
    fn the_catalog_matches_hrl_envs_describe() {
        let described = described();
        let mut python_names: Vec<&str> = described.keys().map(String::as_str).collect();
        let mut catalog_names: Vec<&str> = TASKS.iter().map(|t| t.name).collect();
        python_names.sort();
        catalog_names.sort();
        assert_eq!(catalog_names, python_names, "task names");
        for task in TASKS {
            let d = &described[task.name];
            let modes: Vec<&str> = d["modes"]
                .as_array()
                .unwrap()
                .iter()
                .map(|m| m.as_str().unwrap())
                .collect();
            let seen = (
                d["action_size"].as_u64().unwrap() as usize,
                d["proprio_size"].as_u64().unwrap() as usize,
                modes.contains(&"train"),
            );
            assert_eq!(
                (task.action_size, task.proprio_size, task.trainable),
                seen,
                "{}: (action_size, proprio_size, trainable)",
                task.name
            );
            let kind = match d.get("target_respawns").and_then(|r| r.as_bool()) {
                None => TaskKind::Speed,
                Some(true) => TaskKind::Box,
                Some(false) => TaskKind::Maze,
            };
            assert_eq!(task.kind, kind, "{}", task.name);
            let range = d["params"].get("train").and_then(|train| {
                let (param, spec) = train.as_object()?.iter().next()?;
                let range = spec["range"].as_array()?;
                Some((param.clone(), range[0].as_f64()?, range[1].as_f64()?))
            });
            assert_eq!(
                task.train_range
                    .map(|r| (r.param.to_string(), r.low, r.high)),
                range,
                "{}: training range",
                task.name
            );
            if kind != TaskKind::Speed {
                let steps = d["episode_env_steps"]["eval"].as_f64().unwrap();
                let expected = if task.proprio_size == ANT.proprio_size {
                    ANT_NAV_EPISODE_ENV_STEPS
                } else {
                    POINT_NAV_EPISODE_ENV_STEPS
                };
                assert_eq!(steps, expected, "{}: eval episode env steps", task.name);
            }
        }
    }

    #[test]
    fn the_mazes_that_fine_tune_have_a_solve_return_scaled_by_episode_length() {
        assert_eq!(task("ant_smaze").unwrap().solve_return, Some(-10000.0));
        let point = task("point_smaze").unwrap().solve_return.unwrap();
        assert!((point - -5000.0 / 3.0).abs() < 1e-9, "{point}");
        for name in ["ant_box5", "ant_lmaze", "point_box5", "walker_speed"] {
            assert_eq!(task(name).unwrap().solve_return, None, "{name}");
        }
        let walker = task("walker_speed").unwrap().train_range.unwrap();
        assert_eq!(
            (walker.param, walker.low, walker.high),
            ("v_target", 1.0, 3.0)
        );
    }
}
