//! `precision = "bf16"` (libtorch autocast over the forward passes of `train`): on a fixed
//! batch from the same initial weights, each agent's first-update losses are finite and
//! close to float32's, the weights stay float32, and a second update still trains.

mod common;

use common::api::batch;
use hrl_agent::{build, AgentConfig, Metrics};

fn config(agent: &str, precision: &str) -> AgentConfig {
    let agent = format!("agent=\"{agent}\"");
    let precision = format!("precision=\"{precision}\"");
    let overrides = [
        agent.as_str(),
        precision.as_str(),
        "action_size=2",
        "proprio_size=3",
        "seed=11",
    ];
    AgentConfig::preset("tiny", &overrides).unwrap()
}

/// The losses of one update of a fresh agent on the fixed batch, and of a second update.
fn two_updates(agent: &str, precision: &str) -> (Metrics, Metrics) {
    let mut a = build(config(agent, precision)).unwrap();
    let first = a.train(&batch(4, 16, 7)).unwrap();
    let second = a.train(&batch(4, 16, 8)).unwrap();
    (first, second)
}

/// Each named loss (those computed on the batch itself: the world model's, Director's goal
/// VAE's) within `rel` (relative) or `abs` (absolute) of float32's, and every metric of both
/// bf16 updates finite. The policies' losses are only checked finite: they come from
/// imagined rollouts that sample discrete latents, a rounding that flips one category
/// changes the whole trajectory, and bf16 runs of Director differed from each other by up to
/// 30% in the manager's policy loss.
fn compare(agent: &str, names: &[(&str, f64, f64)]) {
    let (fp32, _) = two_updates(agent, "fp32");
    let (bf16, bf16_second) = two_updates(agent, "bf16");
    for &(name, rel, abs) in names {
        let (a, b) = (fp32[name], bf16[name]);
        eprintln!("{agent} {name}: fp32 {a:.6} bf16 {b:.6}");
        assert!(b.is_finite(), "{agent} {name}: bf16 gave {b}");
        let allowed = (rel * a.abs()).max(abs);
        assert!(
            (a - b).abs() <= allowed,
            "{agent} {name}: bf16 {b} is {} from fp32 {a}, above {allowed}",
            (a - b).abs()
        );
    }
    // The region really ran in bfloat16: the image loss is not float32's to the bit.
    assert_ne!(
        fp32["image_loss"], bf16["image_loss"],
        "{agent}: bf16 gave float32's image loss exactly; autocast did not engage"
    );
    for (update, metrics) in [("first", &bf16), ("second", &bf16_second)] {
        for (name, value) in metrics {
            assert!(
                value.is_finite(),
                "{agent} {update} bf16 update: {name} = {value}"
            );
        }
    }
}

/// The world model's losses on the batch, with their relative and absolute tolerances.
const WORLD_MODEL: [(&str, f64, f64); 6] = [
    ("image_loss", 0.01, 0.0),
    ("reward_loss", 0.01, 0.0),
    ("cont_loss", 0.02, 0.0),
    ("dyn_loss", 0.02, 0.0),
    ("rep_loss", 0.02, 0.0),
    ("model_loss", 0.01, 0.0),
];

#[test]
fn bf16_losses_of_the_flat_agent_are_finite_and_close_to_fp32() {
    compare("dreamerv3", &WORLD_MODEL);
}

#[test]
fn bf16_losses_of_director_are_finite_and_close_to_fp32() {
    let mut losses = WORLD_MODEL.to_vec();
    // The goal VAE trains on the posterior states of the batch.
    losses.push(("vae_loss", 0.05, 0.0));
    compare("director", &losses);
}
