//! The world-model probe of the point-reach task (issue 12): train only the world model on a
//! fixed buffer of random-action episodes, and report its image loss on held-out episodes
//! split by object: the target square's pixels, the agent square's pixels and the rest.
//!
//! A model that holds no information about the target scores about the "blind" target loss
//! (painting background where the target is); one that has learnt it scores near 0. The
//! loss is split by the step of the episode too: step 0 (the posterior has seen one frame),
//! steps 1-4, and steps 5-16 (the target has been in view for 5+ frames).
//!
//! `cargo run -p hrl-agent --example point_wm_probe -- [--updates N] [--episodes N]
//! [--batch BxT] [--eval-every N] [--threads N] [--seed N] [--reset-sequence-starts]
//! [OVERRIDE ...]`, overrides as `AgentConfig::preset` takes them (`rssm.stoch=32`).
//! Defaults: tiny preset, the learning tests' model learning rate (1e-3), 1000 episodes,
//! batch 16 x 16, 600 updates. `--reset-sequence-starts` marks the first step of every
//! sampled sequence `is_first` (as the reference's replay does).

#[path = "../tests/common/point_reach.rs"]
#[allow(dead_code)]
mod point_reach;

use hrl_agent::noise::Noise;
use hrl_agent::optim::Adam;
use hrl_agent::{AgentConfig, Metrics, WorldModel};
use tch::{Device, Kind, Tensor};

const HELD_OUT: usize = 64;
const STEPS: usize = 17;

struct Args {
    updates: usize,
    episodes: usize,
    batch: (usize, usize),
    eval_every: usize,
    threads: i32,
    seed: u64,
    reset_sequence_starts: bool,
    overrides: Vec<String>,
}

fn parse_args() -> Result<Args, String> {
    let mut args = Args {
        updates: 600,
        episodes: 1000,
        batch: (16, 16),
        eval_every: 100,
        threads: 2,
        seed: 1,
        reset_sequence_starts: false,
        overrides: Vec::new(),
    };
    let mut it = std::env::args().skip(1);
    let number = |name: &str, v: Option<String>| -> Result<u64, String> {
        v.ok_or(format!("{name} needs a value"))?
            .parse()
            .map_err(|e| format!("{name}: {e}"))
    };
    while let Some(a) = it.next() {
        match a.as_str() {
            "--updates" => args.updates = number(&a, it.next())? as usize,
            "--episodes" => args.episodes = number(&a, it.next())? as usize,
            "--eval-every" => args.eval_every = number(&a, it.next())? as usize,
            "--threads" => args.threads = number(&a, it.next())? as i32,
            "--seed" => args.seed = number(&a, it.next())?,
            "--reset-sequence-starts" => args.reset_sequence_starts = true,
            "--batch" => {
                let v = it.next().ok_or("--batch needs BxT")?;
                let (b, t) = v.split_once('x').ok_or("--batch is BxT, e.g. 16x16")?;
                args.batch = (
                    b.parse().map_err(|e| format!("--batch B: {e}"))?,
                    t.parse().map_err(|e| format!("--batch T: {e}"))?,
                );
            }
            other if other.starts_with("--") => return Err(format!("unknown flag {other}")),
            _ => args.overrides.push(a),
        }
    }
    Ok(args)
}

/// Held-out image losses: the target's, the agent's and the other pixels' (summed over
/// pixels, mean over episodes) per step group.
struct Split {
    target: [f64; 3],
    agent: f64,
    rest: f64,
}

fn held_out_split(wm: &WorldModel, held: &HeldOut) -> Split {
    tch::no_grad(|| {
        let data = &held.tensors;
        let embed = wm.embed(&data.image, &data.proprio, &data.reward);
        let mut noise = Noise::for_update(12345, 0);
        let (post, _) = wm.observe(
            &embed,
            &data.action,
            &data.is_first,
            Some(&data.starts),
            None,
            &mut noise,
        );
        let image = data.image.to_kind(Kind::Float) / 255.0;
        let err = (wm.decode_image(&post.feat()) - image)
            .square()
            .sum_dim_intlist(-1, false, Kind::Float);
        let by_step =
            |mask: &Tensor| (&err * mask).sum_dim_intlist([-2, -1].as_slice(), false, Kind::Float);
        let target = by_step(&held.target_mask).mean_dim(0, false, Kind::Float);
        let agent = by_step(&held.agent_mask).mean(Kind::Float);
        let rest = by_step(&(1.0 - &held.target_mask - &held.agent_mask)).mean(Kind::Float);
        let group = |from: i64, len: i64| {
            target
                .narrow(0, from, len)
                .mean(Kind::Float)
                .double_value(&[])
        };
        Split {
            target: [group(0, 1), group(1, 4), group(5, STEPS as i64 - 5)],
            agent: agent.double_value(&[]),
            rest: rest.double_value(&[]),
        }
    })
}

struct HeldOut {
    tensors: hrl_agent::BatchTensors,
    target_mask: Tensor,
    agent_mask: Tensor,
    /// The target loss of a model that paints background where the target is.
    blind_target: f64,
}

fn held_out() -> HeldOut {
    let episodes = point_reach::random_episodes(HELD_OUT, 777, None);
    let (batch, target_mask, agent_mask) = point_reach::episode_batch(&episodes, STEPS);
    let mask = |m: Vec<f32>| Tensor::from_slice(&m).view([HELD_OUT as i64, STEPS as i64, 64, 64]);
    let tensors = batch.to_tensors(Device::Cpu);
    let target_mask = mask(target_mask);
    let image = tensors.image.to_kind(Kind::Float) / 255.0;
    let background = 24.0 / 255.0;
    let blind = ((image - background)
        .square()
        .sum_dim_intlist(-1, false, Kind::Float)
        * &target_mask)
        .sum_dim_intlist([-2, -1].as_slice(), false, Kind::Float)
        .mean(Kind::Float)
        .double_value(&[]);
    HeldOut {
        tensors,
        target_mask,
        agent_mask: mask(agent_mask),
        blind_target: blind,
    }
}

fn main() {
    let args = match parse_args() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("point_wm_probe: {e}");
            std::process::exit(2);
        }
    };
    tch::set_num_threads(args.threads);
    let mut overrides = vec![
        "action_size=2".to_string(),
        format!("seed={}", args.seed),
        "model_opt.lr=1e-3".to_string(),
    ];
    overrides.extend(args.overrides.iter().cloned());
    let config = match AgentConfig::preset("tiny", &overrides) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("point_wm_probe: {e}");
            std::process::exit(2);
        }
    };
    let wm = WorldModel::new(&config, &mut Noise::for_init(config.seed));
    let mut opt = Adam::new(&config.model_opt, &wm.params);
    let train = point_reach::random_episodes(args.episodes, args.seed, None);
    let held = held_out();
    let mut rng = point_reach::batch_rng(args.seed);
    println!(
        "probe: overrides {:?}, {} episodes, batch {:?}, reset sequence starts {}; blind target loss {:.1}",
        args.overrides, args.episodes, args.batch, args.reset_sequence_starts, held.blind_target
    );
    let started = std::time::Instant::now();
    let mut last = Split {
        target: [f64::NAN; 3],
        agent: f64::NAN,
        rest: f64::NAN,
    };
    for update in 1..=args.updates {
        let mut batch = point_reach::sample_batch(&train, args.batch, &mut rng);
        if args.reset_sequence_starts {
            for row in 0..batch.b {
                batch.is_first[row * batch.t] = 1;
            }
        }
        let data = batch.to_tensors(Device::Cpu);
        let out = wm.loss(&data, &mut Noise::for_update(config.seed, update as u64));
        let step = opt.minimize(&out.loss, false);
        if update % args.eval_every == 0 || update == args.updates {
            let mut metrics = Metrics::new();
            out.metrics.write_into(&mut metrics);
            last = held_out_split(&wm, &held);
            println!(
                "update {update:5} ({:6.1}s): held-out target {:6.1} / {:6.1} / {:6.1} (step 0 / 1-4 / 5-16), agent {:6.1}, rest {:6.1}; train image {:6.1}, reward {:.3}, dyn {:.2}, rep {:.2}, post entropy {:.2}, grad norm {:.1}",
                started.elapsed().as_secs_f64(),
                last.target[0],
                last.target[1],
                last.target[2],
                last.agent,
                last.rest,
                metrics["image_loss"],
                metrics["reward_loss"],
                metrics["dyn_loss"],
                metrics["rep_loss"],
                metrics["post_entropy"],
                step.grad_norm,
            );
        }
    }
    println!(
        "| {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} |",
        if args.overrides.is_empty() {
            "tiny".to_string()
        } else {
            args.overrides.join(" ")
        },
        last.target[0],
        last.target[1],
        last.target[2],
        last.agent,
        last.rest
    );
}
