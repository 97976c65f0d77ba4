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
//! `director_reads_a_random_target_from_pixels` (ignored, an hour or more): target random
//! too, bar -4.66 (random -8.81, oracle -0.51). NOT solved yet (session 2, one thread,
//! ~1.05 s per update): 50 -13.1, 300 -8.7, 1000 -7.9, 1500 -6.4, 2100 -5.8, 2400 -5.6
//! (best), 2500 -6.0, still rising slowly when stopped at update 2500; the flat agent passed
//! -4.66 at update 1050 (session 1).

mod common;

use common::point_reach::{director, train_until_solved, Setup};

const MAX_UPDATES: usize = 1500;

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
#[ignore = "an hour or more on 2 cores: `cargo nextest run -p hrl-agent --run-ignored all --test director_point_reach director_reads`"]
fn director_reads_a_random_target_from_pixels() {
    let mut agent = director(1, &[]);
    let outcome = train_until_solved(agent.as_mut(), Setup::random_target(3000, 2), REPORT);
    outcome.assert_solved(3000);
}
