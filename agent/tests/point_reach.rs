//! Learning tests: the flat agent (tiny preset) learns the 2-D point-reach task from pixels
//! (the task and the training loop: `common/point_reach.rs`).
//!
//! `flat_agent_learns_point_reach_from_pixels` (in `make test`): the target is always at
//! the centre, the start is random, so the policy has to read its own position from the
//! pixels: no constant action comes near the bar (best -6.19). Stated result: the greedy
//! return reaches at least halfway from the random policy's (-6.44) to the oracle's (-0.18,
//! straight at the target at full speed), i.e. -3.31, within `MAX_UPDATES` (700) updates.
//! Measured on the 2-core development machine (session 5, a slow day: 124 GFLOP/s matmul
//! peak; two torch threads while a Director run used one core): solved at update 350
//! (-2.15) in 150 s; curve (update -> greedy return): 50 -10.2, 100 -10.6, 150 -10.4,
//! 200 -10.7, 250 -10.2, 300 -6.7, 350 -2.15.
//!
//! `flat_agent_reads_a_random_target_from_pixels` (ignored, ~10^3 updates): the target is
//! random too, so the policy has to read both squares. Bar -4.66 (random -8.81, oracle
//! -0.51). Session 1 (batch 16 x 16, 4 envs): solved at update 1050 (-4.40) in 242 s; curve
//! 50 -13.1, 200 -10.4, 400 -8.1, 600 -8.5, 800 -6.3, 900 -5.1, 1000 -4.8, 1050 -4.4. With
//! 16 envs (batch 8 x 16, 4 x 16 or 16 x 16) every run measured in session 5 settled at the
//! target-blind optimum, going to the centre (-6.35 to -6.45, image loss ~150: the world
//! model had not learnt the target square) up to update 900-1200.

mod common;

use common::point_reach::{train_until_solved, Setup};
use hrl_agent::{build, AgentConfig};

const MAX_UPDATES: usize = 700;

/// The tiny preset with the learning rates of these tests: the reference's are tuned for
/// 10^5+ updates; a CPU test has ~10^3.
fn flat_agent() -> Box<dyn hrl_agent::Agent> {
    let config = AgentConfig::preset(
        "tiny",
        &[
            "action_size=2",
            "seed=1",
            "model_opt.lr=1e-3",
            "actor_opt.lr=3e-4",
            "critic_opt.lr=3e-4",
        ],
    )
    .unwrap();
    build(config).unwrap()
}

#[test]
fn flat_agent_learns_point_reach_from_pixels() {
    let mut agent = flat_agent();
    let outcome = train_until_solved(
        agent.as_mut(),
        Setup::centre_target(MAX_UPDATES),
        &["image_loss", "reward_loss", "actor_loss"],
    );
    assert!(
        outcome.constant_return < outcome.threshold,
        "the bar {:.2} must be out of reach of a constant action ({:.2})",
        outcome.threshold,
        outcome.constant_return
    );
    outcome.assert_solved(MAX_UPDATES);
}

#[test]
#[ignore = "~10^3 updates, 4 min on a fast day, 15 on a slow one: `cargo nextest run -p hrl-agent --run-ignored all --test point_reach`"]
fn flat_agent_reads_a_random_target_from_pixels() {
    let mut agent = flat_agent();
    let outcome = train_until_solved(
        agent.as_mut(),
        Setup::random_target(1400, 2),
        &["image_loss", "reward_loss", "actor_loss"],
    );
    outcome.assert_solved(1400);
}
