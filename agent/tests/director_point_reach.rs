//! Learning tests: Director (tiny preset) learns the 2-D point-reach task from pixels, the
//! task and training loop of the flat agent's `point_reach.rs` (`common/point_reach.rs`),
//! with the flat test's learning rates for every component.
//!
//! `director_learns_point_reach_from_pixels` (in `make test`): the flat test's task and bar,
//! target at the centre and a random start, so the policy has to read its own position
//! (best constant action -6.19). Stated result: the greedy return reaches at least halfway
//! from the random policy's (-6.44) to the oracle's (-0.18), i.e. -3.31, within
//! `MAX_UPDATES` (1500) updates. Measured (2-core development machine, session 6, two torch
//! threads, 0.22 s per update alone, after sequences sampled mid-episode start as episode
//! starts): solved at update 850 (-2.92) in 185 s. The curve (update -> greedy return):
//! 50 -9.5, 200 -10.7, 250 -8.1, 350 -7.1, 450 -8.4, 600 -6.4, 700 -3.96, 750 -3.35,
//! 800 -3.33, 850 -2.92. Session 5 (before that change): solved at update 900 (-3.26).
//!
//! `director_reads_a_random_target_from_pixels` (ignored: over the ~8 minutes a `make test`
//! test may take): target random too, bar -4.66 (random -8.81, oracle -0.51), with the
//! configuration that solved the most seeds so far: the reference's advantage normaliser
//! (`director.normalise_advantage`), the manager's learning rate 1e-3 and the reference's
//! evaluation policy (sampled skill, the worker's mode). Measured (session 9, one torch
//! thread beside other runs; `docs/learning/director/`): seed 1 solved at update 1750, about
//! 11-12 minutes at the 0.39 s per update Director takes alone with two threads.
//! Older: with the default manager rate, seeds 2 and 3 solved at 2050 and 2550 and seed 1
//! not in 3000 (best -4.73); as built (greedy, no normaliser) seed 1 reached -5.32 in 3000.

mod common;

use common::point_reach::{director, train_until_solved, Setup};
use hrl_agent::PolicyMode;

const MAX_UPDATES: usize = 1500;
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
fn director_learns_point_reach_from_pixels() {
    let mut agent = director(1, &[]);
    let outcome = train_until_solved(agent.as_mut(), Setup::centre_target(MAX_UPDATES), REPORT);
    assert!(outcome.constant_return < outcome.threshold);
    outcome.assert_solved(MAX_UPDATES);
}

#[test]
#[ignore = "12 minutes or more on 2 cores: `cargo nextest run -p hrl-agent --run-ignored all --test director_point_reach director_reads`"]
fn director_reads_a_random_target_from_pixels() {
    let overrides = [
        "director.normalise_advantage=true".to_string(),
        "director.manager_opt.lr=1e-3".to_string(),
    ];
    let mut agent = director(1, &overrides);
    let setup = Setup {
        eval_mode: PolicyMode::SampledGoalGreedyAction,
        ..Setup::random_target(RANDOM_TARGET_UPDATES, 2)
    };
    let outcome = train_until_solved(agent.as_mut(), setup, REPORT);
    outcome.assert_solved(RANDOM_TARGET_UPDATES);
}
