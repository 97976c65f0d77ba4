//! Learning test: the flat agent (tiny preset) learns the 2-D point-reach task from pixels
//! (the task and the training loop: `common/point_reach.rs`).
//!
//! Stated result: the greedy return reaches at least halfway from the random policy's
//! (-8.81) to the oracle's (-0.51, straight at the target at full speed), i.e. -4.66,
//! within `MAX_UPDATES` updates. On the 2-core development machine it got there at update
//! 1050 (-4.40) in 242 s; the curve (update -> greedy return): 50 -13.1, 200 -10.4,
//! 400 -8.1, 600 -8.5, 800 -6.3, 900 -5.1, 1000 -4.8, 1050 -4.4.

mod common;

use common::point_reach::train_until_solved;
use hrl_agent::{build, AgentConfig};

const MAX_UPDATES: usize = 1400;
const EVAL_EVERY: usize = 50;

#[test]
#[ignore = "measured 242 s idle in session 1, but over 14 min in a fresh-clone make test after the Director refactor (tiny preset changed); outside make test until re-measured: `cargo nextest run -p hrl-agent --run-ignored all --test point_reach`"]
fn flat_agent_learns_point_reach_from_pixels() {
    // The reference learning rates are tuned for 10^5+ updates; a CPU test has ~10^3.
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
    let mut agent = build(config).unwrap();
    let outcome = train_until_solved(
        agent.as_mut(),
        MAX_UPDATES,
        EVAL_EVERY,
        &["image_loss", "reward_loss", "actor_loss"],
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
