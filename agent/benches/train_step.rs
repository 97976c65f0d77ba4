//! Milliseconds per training update at batch 16 x 64: the flat agent split into world model
//! and actor-critic, with FLOPs per update counted from the layer shapes and the achieved
//! rate as a fraction of an fp32 matmul peak measured in the same run; then Director split
//! into world model, goal VAE, imagination (the hierarchy's rollout, shared by worker and
//! manager), worker and manager updates.
//!
//! `cargo bench -p hrl-agent --bench train_step [-- PRESET... [--updates N] [--batch BxT]
//! [--agent dreamerv3|director]]` (presets default to `tiny small`, both agents;
//! `HRL_BENCH_DEVICE=cuda:0` for a GPU; `HRL_BENCH_SET="noise_on_device=true
//! precision=\"bf16\""`: config overrides, separated by spaces, for every agent timed).
//!
//! FLOPs count matmuls and convolutions only (2 per multiply-add); norms, activations and
//! losses are left out. A trained layer's backward pass is counted as twice its forward
//! (input and weight gradients); layers the actor loss only backpropagates through (the
//! dynamics, reward, continue and critic heads in imagination) as once.

use std::time::Instant;

use hrl_agent::{build, AgentConfig, Batch};
use tch::{Device, Kind, Tensor};

/// Multiply-adds of an MLP of `layers` x `units` from `inputs` plus an output layer.
fn mlp_macs(inputs: usize, layers: usize, units: usize, outputs: usize) -> f64 {
    let mut macs = 0.0;
    let mut width = inputs;
    for _ in 0..layers {
        macs += (width * units) as f64;
        width = units;
    }
    macs + (width * outputs) as f64
}

/// Forward multiply-adds per sample of the pieces of one update.
struct Macs {
    encoder: f64,
    decoder: f64,
    /// One posterior step (loop part plus the batched prior logits).
    observe_step: f64,
    heads: f64,
    /// One prior step in imagination.
    img_step: f64,
    actor: f64,
    reward_cont: f64,
    critic: f64,
}

fn macs(c: &AgentConfig) -> Macs {
    let (d, u) = (c.rssm.deter, c.rssm.units);
    let sc = c.rssm.stoch * c.rssm.classes;
    let a = c.action_size;
    let p = c.proprio_size;
    let feat = d + sc;
    let mut encoder = 0.0;
    let (mut size, mut channels) = (64usize, 3usize);
    for i in 0..4 {
        let out = c.encoder.cnn_depth << i;
        size /= 2;
        encoder += (size * size * out * channels * 16) as f64;
        channels = out;
    }
    let mut embed = channels * 16;
    if p > 0 {
        encoder += mlp_macs(
            p,
            c.encoder.mlp_layers - 1,
            c.encoder.mlp_units,
            c.encoder.mlp_units,
        );
        embed += c.encoder.mlp_units;
    }
    embed += c.encoder.reward_repeats;
    let base = c.decoder.cnn_depth * 8;
    let mut decoder = (feat * 16 * base) as f64;
    let (mut size, mut channels) = (4usize, base);
    for i in 0..4 {
        let out = if i == 3 { 3 } else { channels / 2 };
        decoder += (size * size * channels * out * 16) as f64;
        size *= 2;
        channels = out;
    }
    if p > 0 {
        decoder += mlp_macs(feat, c.decoder.mlp_layers, c.decoder.mlp_units, p);
    }
    let core = ((sc + a) * u + (d + u) * 3 * d) as f64;
    let prior = (d * u + u * sc) as f64;
    let reward = mlp_macs(
        feat,
        c.reward_head.layers,
        c.reward_head.units,
        c.reward_head.bins,
    );
    let cont = mlp_macs(feat, c.cont_head.layers, c.cont_head.units, 1);
    Macs {
        encoder,
        decoder,
        observe_step: core + ((d + embed) * u + u * sc) as f64 + prior,
        heads: reward + cont,
        img_step: core + prior,
        actor: mlp_macs(feat, c.actor.layers, c.actor.units, 2 * a),
        reward_cont: reward + cont,
        critic: mlp_macs(feat, c.critic.layers, c.critic.units, c.critic.bins),
    }
}

/// `(world model, actor-critic)` FLOPs of one update on a `b x t` batch.
fn flops_per_update(c: &AgentConfig, b: usize, t: usize) -> (f64, f64) {
    let m = macs(c);
    let n = (b * t) as f64;
    let h = c.imagination.horizon as f64;
    let wm_forward = n * (m.encoder + m.decoder + m.observe_step + m.heads);
    let wm = 3.0 * wm_forward;
    // Imagination: H prior steps, H+1 actor calls, reward/cont on H states, critic on H+1.
    let dynamics = n * (h * m.img_step + h * m.reward_cont + (h + 1.0) * m.critic);
    let actor = n * (h + 1.0) * m.actor;
    let actor_update = (dynamics + actor) + (dynamics + 2.0 * actor);
    // Critic: its forward is shared with the returns above; backward on H states plus the
    // slow critic's forward.
    let critic_update = n * h * m.critic * 3.0;
    (2.0 * wm, 2.0 * (actor_update + critic_update))
}

/// fp32 matmul rate in GFLOP/s: a loop of 1024 x 1024 x 1024 products.
fn matmul_peak(device: Device) -> f64 {
    let a = Tensor::randn([1024, 1024], (Kind::Float, device));
    let b = Tensor::randn([1024, 1024], (Kind::Float, device));
    let mut c = a.matmul(&b);
    let reps = if device == Device::Cpu { 20 } else { 200 };
    let start = Instant::now();
    for _ in 0..reps {
        c = a.matmul(&b);
    }
    let _ = c.sum(Kind::Float).double_value(&[]);
    2.0 * 1024f64.powi(3) * reps as f64 / start.elapsed().as_secs_f64() / 1e9
}

fn varied_batch(b: usize, t: usize, action_size: usize) -> Batch {
    let mut batch = Batch::zeros(b, t, 0, action_size);
    for (i, px) in batch.image.iter_mut().enumerate() {
        *px = ((i as u32).wrapping_mul(2654435761) >> 24) as u8;
    }
    for (i, v) in batch.action.iter_mut().enumerate() {
        *v = ((i as f32) * 0.37).sin();
    }
    for (i, v) in batch.reward.iter_mut().enumerate() {
        *v = (i % 7) as f32 * 0.1;
    }
    for row in 0..b {
        for a in 0..action_size {
            batch.action[row * t * action_size + a] = 0.0;
        }
    }
    batch
}

fn main() {
    let mut presets = Vec::new();
    let mut updates = 3usize;
    let mut agents = vec!["dreamerv3".to_string(), "director".to_string()];
    let (mut b, mut t) = (16usize, 64usize);
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        match arg.as_str() {
            "--bench" => {}
            "--updates" => {
                updates = args
                    .next()
                    .and_then(|v| v.parse().ok())
                    .expect("--updates N")
            }
            "--batch" => {
                let v = args.next().expect("--batch BxT");
                let (x, y) = v.split_once('x').expect("--batch BxT");
                (b, t) = (x.parse().expect("B"), y.parse().expect("T"));
            }
            "--agent" => agents = vec![args.next().expect("--agent dreamerv3|director")],
            other => presets.push(other.to_string()),
        }
    }
    if presets.is_empty() {
        presets = vec!["tiny".into(), "small".into()];
    }
    let device = std::env::var("HRL_BENCH_DEVICE").unwrap_or_else(|_| "cpu".into());
    let tch_device = AgentConfig::preset("tiny", &[format!("device={device}")])
        .unwrap()
        .tch_device()
        .unwrap();
    println!(
        "train_step: device {device}, torch threads {}, batch {b} x {t}, {updates} timed updates after 1 warm-up",
        tch::get_num_threads()
    );
    let peak = matmul_peak(tch_device);
    println!("fp32 matmul peak (1024^3 loop): {peak:.1} GFLOP/s\n");
    if agents.iter().any(|a| a == "dreamerv3") {
        flat_table(&presets, &device, updates, b, t, peak);
    }
    if agents.iter().any(|a| a == "director") {
        director_table(&presets, &device, updates, b, t);
    }
}

/// The overrides of `HRL_BENCH_SET` (space-separated `key=value`), after the bench's own.
fn bench_set() -> Vec<String> {
    std::env::var("HRL_BENCH_SET")
        .unwrap_or_default()
        .split_whitespace()
        .map(str::to_string)
        .collect()
}

fn flat_table(presets: &[String], device: &str, updates: usize, b: usize, t: usize, peak: f64) {
    println!(
        "| preset | world model ms | actor-critic ms | update ms | GFLOP/update (wm + ac) | GFLOP/s | of matmul peak |"
    );
    println!("|---|---|---|---|---|---|---|");
    for preset in presets {
        let config = AgentConfig::preset(
            preset,
            &[
                "action_size=6".to_string(),
                format!("device={device}"),
                "sync_timings=true".to_string(),
            ]
            .into_iter()
            .chain(bench_set())
            .collect::<Vec<_>>(),
        )
        .unwrap();
        let (wm_flops, ac_flops) = flops_per_update(&config, b, t);
        let mut agent = build(config).unwrap();
        let batch = varied_batch(b, t, 6);
        agent.train(&batch).unwrap();
        let (mut wm_ms, mut ac_ms, mut total_ms) = (0.0, 0.0, 0.0);
        for _ in 0..updates {
            let start = Instant::now();
            let metrics = agent.train(&batch).unwrap();
            total_ms += start.elapsed().as_secs_f64() * 1e3;
            wm_ms += metrics["time_world_model_ms"];
            ac_ms += metrics["time_actor_critic_ms"];
        }
        let k = updates as f64;
        let (wm_ms, ac_ms, total_ms) = (wm_ms / k, ac_ms / k, total_ms / k);
        let gflop = (wm_flops + ac_flops) / 1e9;
        let rate = gflop / (total_ms / 1e3);
        println!(
            "| {preset} | {wm_ms:.0} ({:.1} GFLOP/s) | {ac_ms:.0} ({:.1} GFLOP/s) | {total_ms:.0} | {gflop:.2} ({:.2} + {:.2}) | {rate:.1} | {:.0}% |",
            wm_flops / 1e9 / (wm_ms / 1e3),
            ac_flops / 1e9 / (ac_ms / 1e3),
            wm_flops / 1e9,
            ac_flops / 1e9,
            100.0 * rate / peak
        );
    }
}

/// Mean milliseconds of each phase over `updates` timed updates (after one warm-up).
fn director_table(presets: &[String], device: &str, updates: usize, b: usize, t: usize) {
    const PHASES: [&str; 5] = [
        "time_world_model_ms",
        "time_goal_vae_ms",
        "time_imagination_ms",
        "time_worker_ms",
        "time_manager_ms",
    ];
    println!("\nDirector (goal horizon 8, imagination horizon 16):\n");
    println!(
        "| preset | world model ms | goal VAE ms | imagination ms | worker ms | manager ms | update ms |"
    );
    println!("|---|---|---|---|---|---|---|");
    for preset in presets {
        let config = AgentConfig::preset(
            preset,
            &[
                "agent=\"director\"".to_string(),
                "action_size=6".to_string(),
                format!("device={device}"),
                "sync_timings=true".to_string(),
            ]
            .into_iter()
            .chain(bench_set())
            .collect::<Vec<_>>(),
        )
        .unwrap();
        let mut agent = build(config).unwrap();
        let batch = varied_batch(b, t, 6);
        agent.train(&batch).unwrap();
        let mut sums = [0.0; PHASES.len()];
        let mut total_ms = 0.0;
        for _ in 0..updates {
            let start = Instant::now();
            let metrics = agent.train(&batch).unwrap();
            total_ms += start.elapsed().as_secs_f64() * 1e3;
            for (sum, phase) in sums.iter_mut().zip(PHASES) {
                *sum += metrics[phase];
            }
        }
        let k = updates as f64;
        let cells: Vec<String> = sums.iter().map(|s| format!("{:.0}", s / k)).collect();
        println!("| {preset} | {} | {:.0} |", cells.join(" | "), total_ms / k);
    }
}
