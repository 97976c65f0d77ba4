//! The pixel 2-D point-reach task of the learning tests, and the loop that trains an agent on
//! it until it is solved (shared by `point_reach.rs` and `director_point_reach.rs`).
//!
//! The task: a red square (the agent) and a green square (the target) on a 64x64 frame.
//! The 2-D action in [-1, 1] moves the agent by `SPEED * action`; the reward on arriving at
//! a step is `-distance(agent, target)`; episodes last `EPISODE` steps from random start and
//! target positions, so the policy has to read both positions from the pixels.
//!
//! The loop fills an in-memory buffer of whole episodes itself (replay comes with the data
//! plane): `Setup::envs` envs step once per update, each update trains on a `Setup::batch`
//! of sequences, and every `eval_every` updates the policy is evaluated on `EVAL_EPISODES`
//! episodes, picking as `Setup::eval_mode` says (greedy, or Director's sampled goal with
//! the worker's mode).
//! Solved: the greedy return reaches at least halfway from the random policy's return to
//! the oracle's (straight at the target at full speed). The target is random each episode
//! or fixed (`Setup::target`); the best constant action's return is measured too, so that
//! a test can check that its bar needs the pixels.

use hrl_agent::{build, Agent, AgentConfig, Batch, Obs, PolicyMode};

const SIZE: usize = 64;
const SQUARE: usize = 16;
const SPEED: f32 = 0.2;
const EPISODE: usize = 16;
const EVAL_EPISODES: usize = 32;

/// The learning tests' flat agent: the tiny preset with these tests' learning rates (the
/// reference's are tuned for 10^5+ updates; a CPU test has ~10^3), then `extra` overrides.
pub fn flat_agent(seed: u64, extra: &[String]) -> Box<dyn Agent> {
    let mut overrides: Vec<String> = [
        "action_size=2",
        "model_opt.lr=1e-3",
        "actor_opt.lr=3e-4",
        "critic_opt.lr=3e-4",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    overrides.push(format!("seed={seed}"));
    overrides.extend_from_slice(extra);
    build(AgentConfig::preset("tiny", &overrides).unwrap()).unwrap()
}

/// The learning tests' Director: the flat agent's learning rates for every component.
pub fn director(seed: u64, extra: &[String]) -> Box<dyn Agent> {
    let mut overrides: Vec<String> = [
        "agent=\"director\"",
        "director.manager_opt.lr=3e-4",
        "director.vae_opt.lr=1e-3",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    overrides.extend_from_slice(extra);
    flat_agent(seed, &overrides)
}

/// Tiny deterministic generator for the task (independent of the agent's).
pub struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> f32 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 40) as f32) / (1u64 << 24) as f32
    }
}

struct PointReach {
    rng: Lcg,
    /// Where every episode's target is (None: a random place each episode).
    fixed_target: Option<[f32; 2]>,
    agent: [f32; 2],
    target: [f32; 2],
    t: usize,
}

impl PointReach {
    fn new(seed: u64, fixed_target: Option<[f32; 2]>) -> PointReach {
        PointReach {
            rng: Lcg(seed.wrapping_mul(0x9E3779B97F4A7C15) | 1),
            fixed_target,
            agent: [0.5; 2],
            target: [0.5; 2],
            t: 0,
        }
    }

    fn distance(&self) -> f32 {
        ((self.agent[0] - self.target[0]).powi(2) + (self.agent[1] - self.target[1]).powi(2)).sqrt()
    }

    fn reset(&mut self) {
        self.agent = [self.rng.next(), self.rng.next()];
        let random = [self.rng.next(), self.rng.next()];
        self.target = self.fixed_target.unwrap_or(random);
        self.t = 0;
    }

    /// Moves, returns `(reward, done)`.
    fn step(&mut self, action: &[f32]) -> (f32, bool) {
        for (p, a) in self.agent.iter_mut().zip(action) {
            *p = (*p + SPEED * a.clamp(-1.0, 1.0)).clamp(0.0, 1.0);
        }
        self.t += 1;
        (-self.distance(), self.t >= EPISODE)
    }

    fn render(&self, frame: &mut [u8]) {
        for px in frame.chunks_exact_mut(3) {
            px.copy_from_slice(&[24, 24, 24]);
        }
        let mut draw = |pos: [f32; 2], colour: [u8; 3]| {
            let (x0, y0) = square_origin(pos);
            for y in y0..y0 + SQUARE {
                for x in x0..x0 + SQUARE {
                    let i = (y * SIZE + x) * 3;
                    frame[i..i + 3].copy_from_slice(&colour);
                }
            }
        };
        draw(self.target, [40, 220, 40]);
        draw(self.agent, [230, 40, 40]);
    }

    /// The return of moving straight at the target at full speed (an upper reference).
    fn oracle_action(&self) -> [f32; 2] {
        let d = [
            self.target[0] - self.agent[0],
            self.target[1] - self.agent[1],
        ];
        let scale = |v: f32| (v / SPEED).clamp(-1.0, 1.0);
        [scale(d[0]), scale(d[1])]
    }
}

/// One stored episode: `EPISODE + 1` steps (the reset step first).
#[derive(Default)]
pub struct Episode {
    image: Vec<u8>,
    action: Vec<f32>,
    reward: Vec<f32>,
    /// The agent's and the target's positions at each step (for the world-model probe).
    positions: Vec<([f32; 2], [f32; 2])>,
}

impl Episode {
    fn push(&mut self, env: &PointReach, action_that_led_here: [f32; 2], reward: f32) {
        let start = self.image.len();
        self.image.resize(start + SIZE * SIZE * 3, 0);
        env.render(&mut self.image[start..]);
        self.action.extend(action_that_led_here);
        self.reward.push(reward);
        self.positions.push((env.agent, env.target));
    }

    fn len(&self) -> usize {
        self.reward.len()
    }
}

/// The top-left pixel `(x, y)` of a square drawn at `pos`.
fn square_origin(pos: [f32; 2]) -> (usize, usize) {
    let x0 = (pos[0] * (SIZE - SQUARE) as f32).round() as usize;
    let y0 = (pos[1] * (SIZE - SQUARE) as f32).round() as usize;
    (x0, y0)
}

fn in_square(pos: [f32; 2], x: usize, y: usize) -> bool {
    let (x0, y0) = square_origin(pos);
    (x0..x0 + SQUARE).contains(&x) && (y0..y0 + SQUARE).contains(&y)
}

/// `count` episodes of uniformly random actions (the world-model probe's data).
pub fn random_episodes(count: usize, seed: u64, target: Option<[f32; 2]>) -> Vec<Episode> {
    let envs = 16;
    let mut rng = Lcg(seed.wrapping_mul(0x2545F4914F6CDD1D) | 1);
    let mut collector = Collector::new(envs, seed, target);
    let mut episodes = Vec::new();
    while episodes.len() < count {
        let actions: Vec<[f32; 2]> = (0..envs)
            .map(|_| [rng.next() * 2.0 - 1.0, rng.next() * 2.0 - 1.0])
            .collect();
        episodes.extend(collector.step(&actions).into_iter().map(|(e, _)| e));
    }
    episodes.truncate(count);
    episodes
}

/// A batch of `t` steps of each of `episodes` from its start, and per step (row-major
/// `[B, T]`) which pixels show the target and which the agent: masks `[B, T, 64, 64]` with 1
/// on the target's pixels (not covered by the agent) and on the agent's, for splitting the
/// image loss by object.
pub fn episode_batch(episodes: &[Episode], t: usize) -> (Batch, Vec<f32>, Vec<f32>) {
    let b = episodes.len();
    let mut batch = Batch::zeros(b, t, 0, 2);
    let frame = SIZE * SIZE * 3;
    let mut target_mask = vec![0f32; b * t * SIZE * SIZE];
    let mut agent_mask = vec![0f32; b * t * SIZE * SIZE];
    for (row, ep) in episodes.iter().enumerate() {
        let base = row * t;
        batch.image[base * frame..(base + t) * frame].copy_from_slice(&ep.image[..t * frame]);
        batch.action[base * 2..(base + t) * 2].copy_from_slice(&ep.action[..t * 2]);
        batch.reward[base..base + t].copy_from_slice(&ep.reward[..t]);
        for step in 0..t {
            batch.is_first[base + step] = (step == 0) as u8;
            batch.is_last[base + step] = (step == EPISODE) as u8;
            let (agent, target) = ep.positions[step];
            let masks = (base + step) * SIZE * SIZE;
            for y in 0..SIZE {
                for x in 0..SIZE {
                    let on_agent = in_square(agent, x, y);
                    agent_mask[masks + y * SIZE + x] = on_agent as u8 as f32;
                    target_mask[masks + y * SIZE + x] =
                        (!on_agent && in_square(target, x, y)) as u8 as f32;
                }
            }
        }
    }
    (batch, target_mask, agent_mask)
}

/// A generator for `sample_batch` seeded with `seed`.
pub fn batch_rng(seed: u64) -> Lcg {
    Lcg(seed.wrapping_mul(0x9E3779B97F4A7C15) | 1)
}

/// `b` sequences of `t` steps from uniformly drawn episodes and start steps. A sequence
/// that starts after an episode's first step has `is_first = 0` at its start.
pub fn sample_batch(episodes: &[Episode], (b, t): (usize, usize), rng: &mut Lcg) -> Batch {
    let mut batch = Batch::zeros(b, t, 0, 2);
    let frame = SIZE * SIZE * 3;
    for row in 0..b {
        let ep = &episodes[((rng.next() * episodes.len() as f32) as usize).min(episodes.len() - 1)];
        let start = ((rng.next() * (ep.len() - t + 1) as f32) as usize).min(ep.len() - t);
        let base = row * t;
        batch.image[base * frame..(base + t) * frame]
            .copy_from_slice(&ep.image[start * frame..(start + t) * frame]);
        batch.action[base * 2..(base + t) * 2]
            .copy_from_slice(&ep.action[start * 2..(start + t) * 2]);
        batch.reward[base..base + t].copy_from_slice(&ep.reward[start..start + t]);
        for step in 0..t {
            batch.is_first[base + step] = (start + step == 0) as u8;
            batch.is_last[base + step] = (start + step == EPISODE) as u8;
        }
    }
    batch
}

/// A vector of envs driven by a policy, collecting finished episodes.
struct Collector {
    envs: Vec<PointReach>,
    current: Vec<Episode>,
    obs: Obs,
}

impl Collector {
    fn new(n: usize, seed: u64, target: Option<[f32; 2]>) -> Collector {
        let mut envs: Vec<PointReach> = (0..n)
            .map(|i| PointReach::new(seed * 1000 + i as u64, target))
            .collect();
        let mut current: Vec<Episode> = (0..n).map(|_| Episode::default()).collect();
        let mut obs = Obs {
            n,
            image: vec![0; n * SIZE * SIZE * 3],
            proprio: Vec::new(),
            reward: vec![0.0; n],
            is_first: vec![1; n],
        };
        for (i, env) in envs.iter_mut().enumerate() {
            env.reset();
            current[i].push(env, [0.0; 2], 0.0);
            env.render(&mut obs.image[i * SIZE * SIZE * 3..(i + 1) * SIZE * SIZE * 3]);
        }
        Collector { envs, current, obs }
    }

    /// Steps every env with its action; returns finished episodes and their returns.
    fn step(&mut self, actions: &[[f32; 2]]) -> Vec<(Episode, f32)> {
        let mut done_episodes = Vec::new();
        let frame = SIZE * SIZE * 3;
        for (i, env) in self.envs.iter_mut().enumerate() {
            let (reward, done) = env.step(&actions[i]);
            self.current[i].push(env, actions[i], reward);
            self.obs.reward[i] = reward;
            self.obs.is_first[i] = 0;
            if done {
                let episode = std::mem::take(&mut self.current[i]);
                let ret = episode.reward.iter().sum();
                done_episodes.push((episode, ret));
                env.reset();
                self.current[i].push(env, [0.0; 2], 0.0);
                self.obs.reward[i] = 0.0;
                self.obs.is_first[i] = 1;
            }
            env.render(&mut self.obs.image[i * frame..(i + 1) * frame]);
        }
        done_episodes
    }
}

fn pairs(flat: &[f32]) -> Vec<[f32; 2]> {
    flat.chunks_exact(2).map(|c| [c[0], c[1]]).collect()
}

/// Mean return of `EVAL_EPISODES` episodes under `act` (given the collector's envs).
fn evaluate(
    seed: u64,
    target: Option<[f32; 2]>,
    mut act: impl FnMut(&Collector) -> Vec<[f32; 2]>,
) -> f32 {
    let mut collector = Collector::new(EVAL_EPISODES, seed, target);
    let mut returns = Vec::new();
    while returns.len() < EVAL_EPISODES {
        let actions = act(&collector);
        returns.extend(collector.step(&actions).into_iter().map(|(_, r)| r));
    }
    returns.iter().take(EVAL_EPISODES).sum::<f32>() / EVAL_EPISODES as f32
}

fn agent_return(agent: &dyn Agent, seed: u64, target: Option<[f32; 2]>, mode: PolicyMode) -> f32 {
    let mut state = agent.initial_state(EVAL_EPISODES);
    evaluate(seed, target, |c| {
        pairs(&agent.policy(&c.obs, &mut state, mode).unwrap())
    })
}

/// What `train_until_solved` measured.
pub struct Outcome {
    pub random_return: f32,
    pub oracle_return: f32,
    /// The best return of a policy that ignores the pixels: one constant action out of
    /// {-1, 0, 1}^2 for every step.
    pub constant_return: f32,
    pub threshold: f32,
    /// (update, greedy return) every `eval_every` updates, until solved.
    pub curve: Vec<(usize, f32)>,
}

impl Outcome {
    pub fn best(&self) -> f32 {
        self.curve.iter().map(|(_, r)| *r).fold(f32::MIN, f32::max)
    }

    /// Panics unless the best greedy return reached the threshold.
    pub fn assert_solved(&self, max_updates: usize) {
        let best = self.best();
        assert!(
            best >= self.threshold,
            "not solved in {max_updates} updates: best greedy return {best:.2} < {:.2} (random {:.2}, best constant action {:.2}, oracle {:.2})",
            self.threshold,
            self.random_return,
            self.constant_return,
            self.oracle_return
        );
    }
}

/// How the loop trains.
#[derive(Clone, Copy, Debug)]
pub struct Setup {
    /// Envs stepped once per update.
    pub envs: usize,
    /// Sequences x steps per update.
    pub batch: (usize, usize),
    /// Updates between two greedy evaluations.
    pub eval_every: usize,
    pub max_updates: usize,
    /// Torch intra-op threads.
    pub threads: i32,
    /// Where every episode's target is (None: a random place each episode, so the policy
    /// has to read it from the pixels).
    pub target: Option<[f32; 2]>,
    /// How the evaluated policy picks at each level (`Greedy`, or Director's
    /// `SampledGoalGreedyAction`).
    pub eval_mode: PolicyMode,
    /// End the loop at the first evaluation that reaches the bar (false: whole curves).
    pub stop_when_solved: bool,
    /// A second policy mode evaluated (and printed, not judged) at every evaluation, to
    /// compare two ways of acting on one run.
    pub also_eval: Option<PolicyMode>,
}

impl Setup {
    /// A random target each episode (the policy reads both squares): 4 envs, batch 16 x 16.
    pub fn random_target(max_updates: usize, threads: i32) -> Setup {
        Setup {
            envs: 4,
            batch: (16, 16),
            eval_every: 50,
            max_updates,
            threads,
            target: None,
            eval_mode: PolicyMode::Greedy,
            stop_when_solved: true,
            also_eval: None,
        }
    }
}

/// Trains `agent` one update per env step until the greedy return reaches the threshold or
/// `setup.max_updates` updates are done; prints the metrics `report` at every evaluation.
pub fn train_until_solved(agent: &mut dyn Agent, setup: Setup, report: &[&str]) -> Outcome {
    let Setup {
        envs,
        batch,
        eval_every,
        max_updates,
        threads,
        target,
        eval_mode,
        stop_when_solved,
        also_eval,
    } = setup;
    tch::set_num_threads(threads);
    println!("{setup:?}");
    let mut rng = Lcg(7);
    let random_return = evaluate(99, target, |c| {
        (0..c.envs.len())
            .map(|_| [rng.next() * 2.0 - 1.0, rng.next() * 2.0 - 1.0])
            .collect()
    });
    let oracle_return = evaluate(99, target, |c| {
        c.envs.iter().map(PointReach::oracle_action).collect()
    });
    let constant_return = [-1.0f32, 0.0, 1.0]
        .iter()
        .flat_map(|&x| [-1.0f32, 0.0, 1.0].map(|y| [x, y]))
        .map(|action| evaluate(99, target, |c| vec![action; c.envs.len()]))
        .fold(f32::MIN, f32::max);
    let threshold = random_return + 0.5 * (oracle_return - random_return);
    println!(
        "random return {random_return:.2}, best constant action {constant_return:.2}, oracle {oracle_return:.2}, threshold {threshold:.2}"
    );

    let mut episodes = Vec::new();
    let mut collector = Collector::new(envs, 1, target);
    while episodes.len() < 8 {
        let actions: Vec<[f32; 2]> = (0..envs)
            .map(|_| [rng.next() * 2.0 - 1.0, rng.next() * 2.0 - 1.0])
            .collect();
        episodes.extend(collector.step(&actions).into_iter().map(|(e, _)| e));
    }
    let mut state = agent.initial_state(envs);
    let mut curve = Vec::new();
    let started = std::time::Instant::now();
    for update in 1..=max_updates {
        let actions = agent
            .policy(&collector.obs, &mut state, PolicyMode::Sample)
            .unwrap();
        episodes.extend(collector.step(&pairs(&actions)).into_iter().map(|(e, _)| e));
        let metrics = agent
            .train(&sample_batch(&episodes, batch, &mut rng))
            .unwrap();
        if update % eval_every == 0 {
            let ret = agent_return(agent, 99, target, eval_mode);
            let values: Vec<String> = report
                .iter()
                .map(|k| format!("{k} {:.3}", metrics[*k]))
                .collect();
            let also = also_eval
                .map(|mode| {
                    let r = agent_return(agent, 99, target, mode);
                    format!(" ({mode:?} {r:.2})")
                })
                .unwrap_or_default();
            println!(
                "update {update:4} ({:5.1}s): greedy return {ret:7.2}{also}, {}",
                started.elapsed().as_secs_f64(),
                values.join(", ")
            );
            curve.push((update, ret));
            if ret >= threshold && stop_when_solved {
                break;
            }
        }
    }
    println!("curve (update, greedy return): {curve:?}");
    Outcome {
        random_return,
        oracle_return,
        constant_return,
        threshold,
        curve,
    }
}
