//! Learning test: Director (tiny preset) learns the 2-D point-reach task from pixels, the
//! task and training loop of the flat agent's `point_reach.rs` (`common/point_reach.rs`).
//!
//! The bar is the flat test's: the greedy return reaches at least halfway from the random
//! policy's (-8.81) to the oracle's (-0.51), i.e. -4.66, within `MAX_UPDATES` (3000)
//! updates, with the flat test's learning rates.
//!
//! Measured (2-core development machine, loaded by other builds, `OMP_NUM_THREADS=1`,
//! about 1.05 s per update): NOT solved yet. The curve (update -> greedy return):
//! 50 -13.1, 200 -11.0, 300 -8.7, 350 -7.8, 500 -9.7, 800 -9.3, 1000 -7.9, 1050 -7.1,
//! 1300 -6.7, 1500 -6.4, 1800 -6.2, 1900 -6.0, 2100 -5.8, 2400 -5.6 (best), 2500 -6.0;
//! still rising slowly when the run was stopped at update 2500 (57 min); the flat agent
//! passed -4.66 at update 1050.

mod common;

use common::point_reach::{train_until_solved, Setup};
use hrl_agent::{build, AgentConfig};

const MAX_UPDATES: usize = 3000;

#[test]
#[ignore = "an hour or more on 2 cores, past nextest's 15 min limit for learning tests: run with `OMP_NUM_THREADS=1 cargo test -p hrl-agent --test director_point_reach -- --ignored --nocapture`"]
fn director_learns_point_reach_from_pixels() {
    // The flat test's learning rates (tuned for ~10^3 CPU updates), for every component.
    let config = AgentConfig::preset(
        "tiny",
        &[
            "agent=\"director\"",
            "action_size=2",
            "seed=1",
            "model_opt.lr=1e-3",
            "actor_opt.lr=3e-4",
            "critic_opt.lr=3e-4",
            "director.manager_opt.lr=3e-4",
            "director.vae_opt.lr=1e-3",
        ],
    )
    .unwrap();
    let mut agent = build(config).unwrap();
    let outcome = train_until_solved(
        agent.as_mut(),
        Setup::random_target(MAX_UPDATES, 1),
        &[
            "image_loss",
            "reward_loss",
            "vae_rec_loss",
            "worker_reward",
            "manager_extrinsic_return",
            "manager_entropy",
        ],
    );
    let best = outcome.best();
    assert!(
        best >= outcome.threshold,
        "not solved in {MAX_UPDATES} updates: best greedy return {best:.2} < {:.2} (random {:.2}, oracle {:.2})",
        outcome.threshold,
        outcome.random_return,
        outcome.oracle_return
    );
}
