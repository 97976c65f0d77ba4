//! The world model learns real pixels: on a fixed batch of `walker_speed` frames collected
//! through the `EnvVec`, the tiny world model's image loss falls by at least 80% (overfit).
//!
//! It lives here, not in `agent/`, because it needs the env bridge; the agent crate never
//! steps environments.

use hrl_actor::{EnvSpec, EnvVec, IMAGE_BYTES};
use hrl_agent::{build, AgentConfig, Batch};

/// B envs x T steps of random-ish actions, as a `Batch` (row b = env b).
fn walker_batch(b: usize, t: usize) -> Batch {
    let mut spec = EnvSpec::train("walker_speed", 21);
    spec.action_repeat = 2;
    let mut envs = EnvVec::new(&spec, b).unwrap();
    let a = envs.action_size();
    let mut batch = Batch::zeros(b, t, 0, a);
    let mut actions = vec![0.0f32; b * a];
    for step in 0..t {
        let out = if step == 0 {
            envs.reset().unwrap()
        } else {
            for (k, x) in actions.iter_mut().enumerate() {
                *x = (((step * 13 + k * 7) % 17) as f32 / 8.0) - 1.0;
            }
            envs.step(&actions).unwrap()
        };
        for row in 0..b {
            let at = row * t + step;
            batch.image[at * IMAGE_BYTES..(at + 1) * IMAGE_BYTES]
                .copy_from_slice(out.image_of(row));
            batch.reward[at] = out.reward[row];
            batch.is_first[at] = out.is_first[row];
            batch.is_last[at] = out.is_last[row];
            batch.is_terminal[at] = out.is_terminal[row];
            if step > 0 {
                batch.action[at * a..(at + 1) * a]
                    .copy_from_slice(&actions[row * a..(row + 1) * a]);
            }
        }
    }
    batch.validate().unwrap();
    batch
}

#[test]
fn world_model_image_loss_on_fixed_walker_frames_falls_by_80_percent() {
    let batch = walker_batch(4, 32);
    // A larger model learning rate than DreamerV3's 1e-4: this test overfits one batch.
    let config = AgentConfig::preset(
        "tiny",
        &[
            "action_size=6",
            "model_opt.lr=1e-3",
            "freeze=[\"actor\", \"critic\"]",
        ],
    )
    .unwrap();
    let mut agent = build(config).unwrap();
    let mut curve = Vec::new();
    for _ in 0..60 {
        let metrics = agent.train(&batch).unwrap();
        curve.push(metrics["image_loss"]);
    }
    let first = curve[0];
    let last = curve[curve.len() - 10..].iter().sum::<f64>() / 10.0;
    let every_25: Vec<String> = curve
        .iter()
        .step_by(10)
        .map(|l| format!("{l:.1}"))
        .collect();
    println!(
        "image_loss every 10 updates: {}; last 10 mean {last:.1}",
        every_25.join(", ")
    );
    assert!(first.is_finite() && first > 0.0);
    assert!(
        last <= 0.2 * first,
        "image loss fell from {first:.2} to {last:.2} only (< 80%)"
    );
}
