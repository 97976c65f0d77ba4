//! End-to-end environment throughput: `hrl-actor` processes (walker_speed, tiny policy on
//! the CPU, chunks over iceoryx2 into a real `hrl-replay` with its durable log) with one and
//! with two actors, against a bare Python loop over the same env with random actions,
//! measured in the same run. Replay's rate limiter is opened wide (no learner), so this is
//! what acting and inserting cost.
//!
//! Run: `cargo bench -p hrl-e2e --bench actors` (optional argument: env steps per actor,
//! default 600).

use std::process::Command;
use std::time::Duration;

use hrl_e2e::{Proc, Run, TableSpec};

fn rate(line: &str) -> f64 {
    let words: Vec<&str> = line.split_whitespace().collect();
    words
        .windows(2)
        .find(|w| w[0] == "steps_per_second")
        .and_then(|w| w[1].parse().ok())
        .expect("steps_per_second in the actor's summary")
}

fn python_baseline(steps: u64) -> f64 {
    let python = std::env::var("PYO3_PYTHON").expect("PYO3_PYTHON (set by make setup)");
    let envs = std::env::var("HRL_ENVS_PATH").expect("HRL_ENVS_PATH (set by make setup)");
    let script = format!(
        r#"
import time, numpy as np, hrl_envs
env = hrl_envs.make("walker_speed", mode="train", seed=11, action_repeat=2)
rng = np.random.default_rng(0)
env.reset()
start = time.perf_counter()
for _ in range({steps}):
    step = env.step(rng.uniform(-1, 1, 6).astype(np.float32))
    if step["is_last"]:
        env.reset()
print(f"{{{steps} / (time.perf_counter() - start):.1f}}")
"#
    );
    let out = Command::new(python)
        .arg("-c")
        .arg(script)
        .env("PYTHONPATH", envs)
        .output()
        .expect("run the python baseline");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).trim().parse().unwrap()
}

fn actors(count: u64, steps: u64) -> Vec<f64> {
    let tmp = tempfile::tempdir().unwrap();
    let mut run = Run::new(tmp.path(), &format!("bench-{count}"));
    run.table = TableSpec {
        samples_per_insert: 1.0,
        tolerance: 1e12,
        min_size: 0,
        chunk_steps: 64,
        ..TableSpec::default()
    };
    let mut replay = Proc::spawn("hrl-replay", "replay", &run.replay_config(), tmp.path());
    replay.address("hrl-replay");
    let mut procs: Vec<Proc> = (1..=count)
        .map(|id| {
            let path = run.actor_config(id, false, "127.0.0.1:1");
            let text = std::fs::read_to_string(&path).unwrap();
            std::fs::write(&path, format!("max_env_steps = {steps}\n{text}")).unwrap();
            Proc::spawn("hrl-actor", &format!("actor-{id}"), &path, tmp.path())
        })
        .collect();
    let rates = procs
        .iter_mut()
        .map(|p| rate(&p.wait_line("hrl-actor done:", Duration::from_secs(600))))
        .collect();
    replay.terminate(Duration::from_secs(60));
    rates
}

fn main() {
    let steps: u64 = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(600);
    println!("walker_speed, action repeat 2, {steps} env steps per actor, tiny policy, shm replay");
    let python = python_baseline(steps);
    let one = actors(1, steps);
    let two = actors(2, steps);
    let two_total: f64 = two.iter().sum();
    println!("  bare python loop (random actions)   {python:7.1} steps/s");
    println!(
        "  1 actor                             {:7.1} steps/s  | ratio to python {:4.2}",
        one[0],
        one[0] / python
    );
    println!(
        "  2 actors (sum)                      {two_total:7.1} steps/s  | ratio to python {:4.2}  | scaling 2 vs 1: {:4.2}",
        two_total / python,
        two_total / one[0]
    );
}
