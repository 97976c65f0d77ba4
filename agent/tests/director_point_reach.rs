//! Learning test: Director (tiny preset) learns the 2-D point-reach task from pixels with a
//! random target, the task and training loop of the flat agent's `point_reach.rs`
//! (`common/point_reach.rs`), with the flat test's learning rates except where said below.
//!
//! `director_learns_to_reach_a_random_target_from_pixels` (in `make test`): both squares are
//! placed at random each episode, bar -4.66 (halfway from the random policy's -8.81 to the
//! oracle's -0.51; best constant action -8.03), within `RANDOM_TARGET_UPDATES` (2000)
//! updates, 4 envs, batch 16 x 16, two torch threads, seed 1. Configuration: the reference's
//! advantage normaliser (`director.normalise_advantage`), the manager's learning rate 1e-3,
//! the world model's 2e-3 (the flat test's is 1e-3), and the reference's evaluation policy
//! (a sampled skill, the worker's mode).
//!
//! Measured on the 2-core development machine (session 17, `docs/learning/director/`):
//! - this test as written: solved at update 1500 (-4.63); curve (update -> return): 500
//!   -7.45, 1000 -5.51, 1150 -4.90, 1350 -4.83, 1500 -4.63; 0.30 s per update alone, about
//!   8 minutes (the run was shared with another for its first 650 updates: 823 s);
//! - the same with the world model at 1e-3 (session 9's configuration): not solved, best
//!   -4.73 at update 2000, 639 s. Thread count changes float reductions, so two threads are
//!   in effect another seed: the session-9 runs at one thread had solved at 1750, 1600 and
//!   1950;
//! - world model at 2e-3, one thread, seeds 1, 2, 3: solved at 1500, 1550 and 1100.
//!
//! The centre-target test this one replaced (target fixed at the centre, random start;
//! solved at update 850 in session 6) is gone: reading both squares is strictly harder.

mod common;

use common::point_reach::{director, train_until_solved, Setup};
use hrl_agent::PolicyMode;

const RANDOM_TARGET_UPDATES: usize = 2000;

const REPORT: &[&str] = &[
    "image_loss",
    "reward_loss",
    "vae_rec_loss",
    "worker_reward",
    "manager_extrinsic_return",
    "manager_entropy",
];

#[test]
fn director_learns_to_reach_a_random_target_from_pixels() {
    let overrides = [
        "director.normalise_advantage=true".to_string(),
        "director.manager_opt.lr=1e-3".to_string(),
        "model_opt.lr=2e-3".to_string(),
    ];
    let mut agent = director(1, &overrides);
    let setup = Setup {
        eval_mode: PolicyMode::SampledGoalGreedyAction,
        ..Setup::random_target(RANDOM_TARGET_UPDATES, 2)
    };
    let outcome = train_until_solved(agent.as_mut(), setup, REPORT);
    assert!(
        outcome.constant_return < outcome.threshold,
        "the bar {:.2} must be out of reach of a constant action ({:.2})",
        outcome.threshold,
        outcome.constant_return
    );
    outcome.assert_solved(RANDOM_TARGET_UPDATES);
}
