//! The Rust `EnvVec` against the Python `hrl_envs` env it wraps.

use hrl_actor::{import_hrl_envs, EnvError, EnvSpec, EnvVec, IMAGE_BYTES};
use numpy::PyArray1;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyDictMethods};

/// A fixed, varied action sequence (no RNG needed): step `t`, env `i`, component `j`.
fn action(t: usize, i: usize, j: usize) -> f32 {
    (((t * 7 + i * 3 + j * 5) % 11) as f32 / 5.0) - 1.0
}

fn actions(t: usize, n: usize, a: usize) -> Vec<f32> {
    (0..n * a).map(|k| action(t, k / a, k % a)).collect()
}

/// Runs `steps` steps of a Python env built directly with `hrl_envs.make(name, seed=seed)`,
/// returning the image bytes, proprio and reward after reset and after each step.
fn python_rollout(
    name: &str,
    seed: u64,
    env_index: usize,
    steps: usize,
) -> Vec<(Vec<u8>, Vec<f32>, f32)> {
    Python::attach(|py| {
        let module = import_hrl_envs(py).unwrap();
        let kwargs = PyDict::new(py);
        kwargs.set_item("mode", "train").unwrap();
        kwargs.set_item("seed", seed).unwrap();
        let env = module
            .getattr("make")
            .unwrap()
            .call((name,), Some(&kwargs))
            .unwrap();
        let a: usize = env.getattr("action_size").unwrap().extract().unwrap();
        let grab = |obs: Bound<'_, PyAny>| {
            let image: Vec<u8> = obs
                .get_item("image")
                .unwrap()
                .call_method0("tobytes")
                .unwrap()
                .extract()
                .unwrap();
            let proprio: Vec<f32> = obs
                .get_item("proprio")
                .unwrap()
                .call_method0("tolist")
                .unwrap()
                .extract()
                .unwrap();
            let reward: f32 = obs.get_item("reward").unwrap().extract().unwrap();
            (image, proprio, reward)
        };
        let mut out = vec![grab(env.call_method0("reset").unwrap())];
        for t in 0..steps {
            let act: Vec<f32> = (0..a).map(|j| action(t, env_index, j)).collect();
            let act = PyArray1::from_slice(py, &act);
            out.push(grab(env.call_method1("step", (act,)).unwrap()));
        }
        out
    })
}

fn assert_envvec_matches_python(name: &str, num_envs: usize, steps: usize) {
    let seed = 7;
    let mut envs = EnvVec::new(&EnvSpec::train(name, seed), num_envs).unwrap();
    let (n, a, p) = (envs.num_envs(), envs.action_size(), envs.proprio_size());
    let mut rust: Vec<Vec<(Vec<u8>, Vec<f32>, f32)>> = vec![Vec::new(); n];
    let mut record = |b: &hrl_actor::StepBuffers| {
        for (i, r) in rust.iter_mut().enumerate() {
            r.push((
                b.image_of(i).to_vec(),
                b.proprio[i * p..(i + 1) * p].to_vec(),
                b.reward[i],
            ));
        }
    };
    record(envs.reset().unwrap());
    for t in 0..steps {
        record(envs.step(&actions(t, n, a)).unwrap());
    }
    for (i, rust_env) in rust.iter().enumerate() {
        let python = python_rollout(name, seed + i as u64, i, steps);
        assert_eq!(python.len(), rust_env.len());
        for (t, (py_step, rs_step)) in python.iter().zip(rust_env).enumerate() {
            assert_eq!(py_step.0.len(), IMAGE_BYTES);
            assert!(
                py_step.0 == rs_step.0,
                "{name} env {i} step {t}: pixels differ"
            );
            assert_eq!(
                py_step.1, rs_step.1,
                "{name} env {i} step {t}: proprio differs"
            );
            assert_eq!(
                py_step.2, rs_step.2,
                "{name} env {i} step {t}: reward differs"
            );
        }
    }
    // The envs are really distinct: different seeds, different first frames.
    if n > 1 {
        assert!(rust[0][0].0 != rust[1][0].0 || rust[0][3].0 != rust[1][3].0);
    }
}

#[test]
fn envvec_walker_pixels_and_rewards_match_python_env_with_same_seed() {
    assert_envvec_matches_python("walker_speed", 2, 6);
}

#[test]
fn envvec_ant_pixels_and_proprio_match_python_env_with_same_seed() {
    assert_envvec_matches_python("ant_box5", 1, 4);
}

#[test]
fn unknown_task_is_a_python_value_error_naming_the_known_tasks() {
    let err = EnvVec::new(&EnvSpec::train("walker_sped", 0), 1)
        .err()
        .expect("must fail");
    match err {
        EnvError::Python {
            call,
            kind,
            message,
        } => {
            assert_eq!(call, "hrl_envs.make");
            assert_eq!(kind, "ValueError");
            assert!(message.contains("walker_sped"), "{message}");
            assert!(message.contains("walker_speed"), "{message}");
        }
        other => panic!("expected a Python error, got {other:?}"),
    }
}

#[test]
fn out_of_range_parameter_is_a_python_value_error() {
    let mut spec = EnvSpec::train("walker_speed", 0);
    spec.params.insert("v_target".into(), 9.5);
    let err = EnvVec::new(&spec, 1).err().expect("must fail");
    assert!(
        matches!(&err, EnvError::Python { kind, .. } if kind == "ValueError"),
        "{err}"
    );
}

#[test]
fn wrong_action_length_is_rejected_and_changes_nothing() {
    let mut envs = EnvVec::new(&EnvSpec::train("walker_speed", 3), 2).unwrap();
    assert_eq!(
        envs.step(&actions(0, 2, envs.action_size()))
            .err()
            .map(|e| e.to_string()),
        Some("EnvVec::step called before EnvVec::reset".to_string())
    );
    let before = envs.reset().unwrap().image.clone();
    let err = envs.step(&[0.0; 3]).err().expect("must fail");
    assert!(
        matches!(
            err,
            EnvError::ActionShape {
                got: 3,
                num_envs: 2,
                ..
            }
        ),
        "{err}"
    );
    assert_eq!(envs.buffers().image, before);
    assert_eq!(envs.buffers().is_first, vec![1, 1]);
}

#[test]
fn finished_episode_is_reset_by_the_next_step_with_metrics_kept() {
    let mut spec = EnvSpec::train("walker_speed", 11);
    spec.action_repeat = 10;
    let mut envs = EnvVec::new(&spec, 1).unwrap();
    let length = envs.episode_length();
    assert_eq!(length, 100, "1000 env steps at action repeat 10");
    let first = envs.reset().unwrap();
    let v_target = first.task_params[0]["v_target"];
    assert!((1.0..=3.0).contains(&v_target));
    let a = envs.action_size();
    let mut total = 0.0f64;
    for t in 0..length {
        let b = envs.step(&actions(t, 1, a)).unwrap();
        total += b.reward[0] as f64;
        assert_eq!(b.is_first[0], 0);
        assert_eq!(b.is_last[0], u8::from(t + 1 == length), "step {t}");
        assert_eq!(b.is_terminal[0], 0, "time limits are not terminal");
    }
    let metrics = envs.buffers().metrics[0].clone();
    assert!(
        (metrics["return"] - total).abs() < 1e-3 * total.abs().max(1.0),
        "{metrics:?} vs {total}"
    );
    let b = envs.step(&actions(0, 1, a)).unwrap();
    assert_eq!((b.is_first[0], b.is_last[0], b.reward[0]), (1, 0, 0.0));
    assert!((1.0..=3.0).contains(&b.task_params[0]["v_target"]));
}

#[test]
fn navigation_episodes_end_with_their_top_down_path_and_locomotion_has_none() {
    let mut spec = EnvSpec::train("ant_box5", 3);
    spec.action_repeat = 100;
    let mut envs = EnvVec::new(&spec, 2).unwrap();
    let length = envs.episode_length();
    assert_eq!(length, 10, "1000 env steps at action repeat 100");
    let first = envs.reset().unwrap();
    let targets: Vec<[f32; 2]> = (0..2)
        .map(|i| {
            let p = &first.task_params[i];
            [p["target_x"] as f32, p["target_y"] as f32]
        })
        .collect();
    assert_eq!(first.top_down, vec![None, None]);
    let a = envs.action_size();
    for t in 0..length {
        let b = envs.step(&actions(t, 2, a)).unwrap();
        if t + 1 < length {
            assert!(b.top_down.iter().all(Option::is_none), "step {t}");
        }
    }
    let b = envs.buffers();
    for (i, target) in targets.iter().enumerate() {
        let top = b.top_down[i]
            .as_ref()
            .expect("a navigation episode has a top-down view");
        assert_eq!(
            top.path.len(),
            1 + 1000,
            "after reset and after every env step"
        );
        assert_eq!(&top.targets[0], target, "env {i}");
        assert!(top.walls.len() >= 4 && top.walls.iter().all(|w| w[2] > 0.0 && w[3] > 0.0));
        // The ant moved under the actions, a little at a time.
        let moved =
            |p: [f32; 2], q: [f32; 2]| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt();
        assert!(moved(top.path[0], top.path[1000]) > 1e-3);
        assert!(top.path.windows(2).all(|w| moved(w[0], w[1]) < 0.5));
    }
    assert_ne!(
        b.top_down[0], b.top_down[1],
        "different seeds, different paths"
    );

    let mut spec = EnvSpec::train("walker_speed", 3);
    spec.action_repeat = 100;
    let mut walker = EnvVec::new(&spec, 1).unwrap();
    walker.reset().unwrap();
    for t in 0..walker.episode_length() {
        walker.step(&actions(t, 1, walker.action_size())).unwrap();
    }
    assert_eq!(walker.buffers().is_last[0], 1);
    assert_eq!(walker.buffers().top_down, vec![None]);
}

#[test]
fn a_custom_layout_reaches_the_env_and_a_bad_one_is_the_task_suites_error() {
    // A corridor with the goal two cells from the start: the fixed goal is where the maze
    // says, so the first frame differs from the committed S-maze's.
    let corridor = "1111111\n1.....1\n1P..G.1\n1.....1\n1111111\n";
    let mut spec = EnvSpec::train("point_smaze", 5);
    let mut default = EnvVec::new(&spec, 1).unwrap();
    let before = default.reset().unwrap().image.clone();
    spec.layout = Some(corridor.into());
    let mut custom = EnvVec::new(&spec, 1).unwrap();
    let after = custom.reset().unwrap().image.clone();
    assert_ne!(before, after, "the layout changed nothing the agent sees");
    // An open outer wall: Python's ValueError, with the place.
    spec.layout = Some(corridor.replacen("1.....1\n1P", "1......\n1P", 1));
    let err = EnvVec::new(&spec, 1).err().expect("must fail");
    match err {
        EnvError::Python { kind, message, .. } => {
            assert_eq!(kind, "ValueError");
            assert!(message.contains("row 1, column 6"), "{message}");
        }
        other => panic!("expected a Python error, got {other:?}"),
    }
}
