//! Env steps per second through the Rust `EnvVec` against a bare Python loop over the same
//! `hrl_envs` env (same task, seed and render settings), measured in one run, interleaved
//! round by round so that machine noise hits both alike. Prints the ratio (goal >= 0.95: the
//! bridge costs under 5%).
//!
//! Run: `make bench-envvec` (or `cargo bench -p hrl-actor --bench envvec`).
//! Optional args: `-- <steps per round> <rounds>`.

use std::ffi::CString;
use std::time::Instant;

use hrl_actor::{import_hrl_envs, EnvSpec, EnvVec};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyDictMethods};

const BARE_LOOP: &str = r#"
import time
import numpy as np
import hrl_envs

def bare_loop(name, seed, steps):
    env = hrl_envs.make(name, mode="train", seed=seed)
    rng = np.random.default_rng(seed)
    env.reset()
    for _ in range(10):  # warm-up: first renders allocate the GL context
        env.step(rng.uniform(-1, 1, env.action_size).astype(np.float32))
    start = time.perf_counter()
    for _ in range(steps):
        obs = env.step(rng.uniform(-1, 1, env.action_size).astype(np.float32))
        if obs["is_last"]:
            env.reset()
    return steps / (time.perf_counter() - start)
"#;

/// A cheap deterministic action source for the Rust side (xorshift64*).
struct Actions(u64);
impl Actions {
    fn fill(&mut self, out: &mut [f32]) {
        for x in out {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            let r = self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 40;
            *x = (r as f32 / (1u64 << 24) as f32) * 2.0 - 1.0;
        }
    }
}

/// Agent steps per second of one `EnvVec` of `num_envs` envs (counting every env's step).
fn envvec_rate(name: &str, seed: u64, num_envs: usize, steps: usize) -> f64 {
    let mut envs = EnvVec::new(&EnvSpec::train(name, seed), num_envs).expect("EnvVec::new");
    let mut actions = vec![0.0; num_envs * envs.action_size()];
    let mut source = Actions(seed + 1);
    envs.reset().expect("reset");
    for _ in 0..10 {
        source.fill(&mut actions);
        envs.step(&actions).expect("step");
    }
    let calls = steps.div_ceil(num_envs);
    let start = Instant::now();
    for _ in 0..calls {
        source.fill(&mut actions);
        envs.step(&actions).expect("step");
    }
    (calls * num_envs) as f64 / start.elapsed().as_secs_f64()
}

fn python_rate(name: &str, seed: u64, steps: usize) -> f64 {
    Python::attach(|py| {
        import_hrl_envs(py).expect("import hrl_envs");
        let globals = PyDict::new(py);
        let code = CString::new(BARE_LOOP).unwrap();
        py.run(&code, Some(&globals), None)
            .expect("define bare_loop");
        globals
            .get_item("bare_loop")
            .expect("read bare_loop")
            .expect("bare_loop defined")
            .call1((name, seed, steps))
            .and_then(|r| r.extract::<f64>())
            .expect("bare_loop")
    })
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

fn main() {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let steps = args.first().copied().unwrap_or(400);
    let rounds = args.get(1).copied().unwrap_or(3);
    println!("EnvVec vs bare Python loop: {steps} steps per round, {rounds} rounds, median rate");
    println!(
        "{:<16} {:>14} {:>14} {:>8} {:>16}",
        "task", "python step/s", "EnvVec step/s", "ratio", "EnvVec x4 step/s"
    );
    for name in ["walker_speed", "ant_box5"] {
        let (mut py, mut rs) = (Vec::new(), Vec::new());
        for round in 0..rounds {
            let seed = 100 + round as u64;
            py.push(python_rate(name, seed, steps));
            rs.push(envvec_rate(name, seed, 1, steps));
        }
        let vec4 = envvec_rate(name, 200, 4, steps);
        let (py, rs) = (median(py), median(rs));
        println!(
            "{name:<16} {py:>14.1} {rs:>14.1} {:>8.3} {vec4:>16.1}",
            rs / py
        );
    }
}
