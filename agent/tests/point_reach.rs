//! Learning test: the flat agent (tiny preset) learns the 2-D point-reach task from pixels
//! with a random target (the task and the training loop: `common/point_reach.rs`).
//!
//! `flat_agent_learns_to_reach_a_random_target_from_pixels` (in `make test`): both squares
//! are placed at random each episode, so the policy has to read both from the pixels; no
//! constant action comes near the bar (best -8.03). Stated result: the greedy return
//! reaches at least halfway from the random policy's (-8.81) to the oracle's (-0.51,
//! straight at the target at full speed), i.e. -4.66, within `MAX_UPDATES` (1400) updates,
//! with 4 envs stepped once per update and batch 16 x 16 (a replay ratio of 64), seed 1.
//! Measured on the 2-core development machine (session 6, two torch threads, alone:
//! 0.31 s per update): solved at update 1150 (-4.64) in about 6 min; curve (update ->
//! greedy return): 50 -13.1, 200 -10.4, 400 -7.5, 600 -7.0, 750 -5.75, 850 -5.5,
//! 950 -5.2, 1050 -4.80, 1100 -5.04, 1150 -4.64. Session 1 (before sequences sampled
//! mid-episode started as episode starts): solved at 1050 (-4.40).
//!
//! With 16 envs (batch 8 x 16, 4 x 16 or 16 x 16: replay ratios 8-16) every run measured
//! in session 5 settled at the target-blind optimum, going to the centre (-6.35 to -6.45,
//! image loss ~150: the world model had not learnt the target square) up to update
//! 900-1200; `agent/README.md` ("Diagnosing the random-target point reach") has the
//! world-model probe's account of why.
//!
//! The centre-target variant this test replaced (target fixed at the centre, random start;
//! solved at update 350 in session 5) is gone: reading both squares is strictly harder.

mod common;

use common::point_reach::{flat_agent, train_until_solved, Setup};

const MAX_UPDATES: usize = 1400;

#[test]
fn flat_agent_learns_to_reach_a_random_target_from_pixels() {
    let mut agent = flat_agent(1, &[]);
    let outcome = train_until_solved(
        agent.as_mut(),
        Setup::random_target(MAX_UPDATES, 2),
        &[
            "image_loss",
            "post_classes_used",
            "reward_loss",
            "actor_loss",
        ],
    );
    assert!(
        outcome.constant_return < outcome.threshold,
        "the bar {:.2} must be out of reach of a constant action ({:.2})",
        outcome.threshold,
        outcome.constant_return
    );
    outcome.assert_solved(MAX_UPDATES);
}
