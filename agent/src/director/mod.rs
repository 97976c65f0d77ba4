//! Director: the hierarchical agent on the shared world model (reference
//! `danijar/director`, `hierarchy.py`, `jointly: new`), behind the same `Agent` trait as the
//! flat agent.
//!
//! One update: a world-model step on the batch (`wm`); a goal-autoencoder step on the
//! batch's detached posterior deterministic states (`vae`); then one imagined rollout of
//! `imag_horizon` steps from every posterior state under the hierarchy (`imagination.rs`),
//! on which the worker (`worker`) and the manager (`manager`) each take a step. A frozen
//! component computes no gradient and takes no step; its weights, optimizer state and
//! statistics (return normalisers, adaptive weights) stay bit-identical.
//!
//! Acting: the policy state carries, besides `deter`, `stoch` and `action`, the current
//! `goal` and `goal_step` (steps since the episode started, reset by `is_first`); the manager
//! picks a new skill when `goal_step % goal_horizon == 0`, exactly as in imagination.

pub mod auto_adapt;
pub mod cosine;
pub mod goal_vae;
pub mod imagination;
pub mod manager;
pub mod value;
pub mod worker;

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Mutex;

use tch::{Device, Kind, Tensor};

use crate::agent::{Agent, PolicyMode, PolicyState};
use crate::batch::{Batch, Obs};
use crate::checkpoint::{self, optimizer_tensors, prefixed, Checkpointed, Decoded};
use crate::config::{AgentConfig, Precision};
use crate::error::{AgentError, BatchError};
use crate::freeze::FreezeMask;
use crate::metrics::{MetricWindow, Metrics, ScalarLog};
use crate::noise::Noise;
use crate::optim::Adam;
use crate::returns::AdvantageNorm;
use crate::rssm::Latent;
use crate::world_model::WorldModel;

use goal_vae::GoalVae;
use imagination::{HierarchyRollout, Imagine};
use manager::{Manager, ManagerRewards};
use value::ValueStream;
use worker::Worker;

/// Seeds `Director::diag_noise` apart from the acting stream.
const DIAGNOSTICS_STREAM: u64 = 0xd1a6_0057_1c5e_ed00;

/// The names of `diagnostics`' values, in the order of its stacked columns.
pub const DIAGNOSTIC_NAMES: [&str; 11] = [
    "decided",
    "reward_now",
    "reward_goal",
    "cosine_goal",
    "uniform_reward_mean",
    "uniform_reward_max",
    "manager_reward_mean",
    "manager_reward_max",
    "greedy_reward",
    "logp_reward_corr",
    "manager_entropy",
];

pub struct Director {
    config: AgentConfig,
    device: Device,
    freeze: FreezeMask,
    wm: WorldModel,
    wm_opt: Adam,
    vae: GoalVae,
    vae_opt: Adam,
    manager: Manager,
    worker: Worker,
    step: u64,
    act_noise: Mutex<Noise>,
    /// `diagnostics`' own stream, so that asking for them leaves acting's draws unchanged.
    diag_noise: Mutex<Noise>,
    /// The updates' scalars, read every `metrics_every` updates.
    metric_window: MetricWindow,
}

fn value_tensors(prefix: &str, stream: &ValueStream) -> Vec<(String, Tensor)> {
    let mut all = prefixed(&format!("{prefix}/critic"), &stream.critic.params);
    all.extend(prefixed(
        &format!("{prefix}/slow_critic"),
        &stream.slow_critic.params,
    ));
    all.push((
        format!("{prefix}/return_norm/low"),
        stream.return_norm.low.shallow_clone(),
    ));
    all.push((
        format!("{prefix}/return_norm/high"),
        stream.return_norm.high.shallow_clone(),
    ));
    all.extend(optimizer_tensors(
        &format!("{prefix}/critic"),
        &stream.critic.params,
        &stream.opt,
    ));
    all
}

fn advantage_norm_tensors(prefix: &str, norm: &AdvantageNorm) -> Vec<(String, Tensor)> {
    vec![
        (
            format!("{prefix}/advantage_norm/mean"),
            norm.mean.shallow_clone(),
        ),
        (
            format!("{prefix}/advantage_norm/mean_square"),
            norm.mean_square.shallow_clone(),
        ),
        (
            format!("{prefix}/advantage_norm/count"),
            norm.count.shallow_clone(),
        ),
    ]
}

impl Director {
    pub fn new(config: AgentConfig) -> Result<Director, AgentError> {
        config.validate()?;
        let device = config.tch_device()?;
        let freeze = FreezeMask::new(config.agent, &config.freeze)?;
        let mut init = Noise::for_init(config.seed);
        let wm = WorldModel::new(&config, &mut init);
        let feat = wm.rssm.feat_size();
        let deter = wm.rssm.deter_size();
        let vae = GoalVae::new(&config, deter, &mut init, device);
        let manager = Manager::new(&config, feat, &mut init, device);
        let worker = Worker::new(&config, feat, deter, &mut init, device);
        let metrics_every = config.metrics_every;
        Ok(Director {
            wm_opt: Adam::new(&config.model_opt, &wm.params),
            vae_opt: Adam::new(&config.director.vae_opt, &vae.params),
            act_noise: Mutex::new(Noise::for_acting(config.seed, 0)),
            diag_noise: Mutex::new(Noise::for_acting(config.seed ^ DIAGNOSTICS_STREAM, 0)),
            config,
            device,
            freeze,
            wm,
            vae,
            manager,
            worker,
            step: 0,
            metric_window: MetricWindow::new(metrics_every),
        })
    }

    fn counters(&self) -> Vec<(&'static str, u64)> {
        let (m, w) = (&self.manager, &self.worker);
        vec![
            ("step", self.step),
            ("opt/wm/step", self.wm_opt.steps()),
            ("opt/vae/step", self.vae_opt.steps()),
            ("opt/manager/policy/step", m.policy_opt.steps()),
            ("opt/manager/extrinsic/step", m.extrinsic.opt.steps()),
            ("opt/manager/exploration/step", m.exploration.opt.steps()),
            ("opt/worker/actor/step", w.actor_opt.steps()),
            ("opt/worker/goal/step", w.value.opt.steps()),
            ("manager/extrinsic/critic_updates", m.extrinsic.updates),
            ("manager/exploration/critic_updates", m.exploration.updates),
            ("worker/goal/critic_updates", w.value.updates),
        ]
    }

    /// An imagined rollout under the hierarchy from `start` (see `imagination.rs`).
    fn imagine(&self, start: &Latent, start_cont: &Tensor, noise: &mut Noise) -> HierarchyRollout {
        let d = &self.config.director;
        Imagine {
            wm: &self.wm,
            vae: &self.vae,
            manager: &self.manager.policy,
            worker: &self.worker,
            goal_horizon: d.goal_horizon as i64,
            horizon: d.imag_horizon as i64,
            discount: d.discount,
        }
        .rollout(start, start_cont, noise)
    }
}

impl Checkpointed for Director {
    fn kind_name(&self) -> &'static str {
        self.config.agent.name()
    }

    fn learner_step(&self) -> u64 {
        self.step
    }

    /// Every tensor a checkpoint holds, in a fixed order. Names start with the component
    /// (`wm/`, `vae/`, `manager/`, `worker/`), optimizer moments with `opt/<component>/`.
    fn checkpoint_tensors(&self) -> Vec<(String, Tensor)> {
        let mut all = prefixed("wm", &self.wm.params);
        all.extend(optimizer_tensors("wm", &self.wm.params, &self.wm_opt));
        all.extend(prefixed("vae", &self.vae.params));
        all.push((
            "vae/kl_weight".into(),
            self.vae.kl_weight.weight.shallow_clone(),
        ));
        all.extend(optimizer_tensors("vae", &self.vae.params, &self.vae_opt));
        let m = &self.manager;
        all.extend(prefixed("manager/policy", &m.policy.params));
        all.push((
            "manager/entropy_weight".into(),
            m.entropy_weight.weight.shallow_clone(),
        ));
        all.extend(optimizer_tensors(
            "manager/policy",
            &m.policy.params,
            &m.policy_opt,
        ));
        all.extend(value_tensors("manager/extrinsic", &m.extrinsic));
        all.extend(value_tensors("manager/exploration", &m.exploration));
        all.extend(advantage_norm_tensors("manager", &m.advantage_norm));
        let w = &self.worker;
        all.extend(prefixed("worker/actor", &w.actor.params));
        all.extend(optimizer_tensors(
            "worker/actor",
            &w.actor.params,
            &w.actor_opt,
        ));
        all.extend(value_tensors("worker/goal", &w.value));
        all.extend(advantage_norm_tensors("worker", &w.advantage_norm));
        if let Some(adapt) = &w.entropy_weight {
            all.push(("worker/entropy_weight".into(), adapt.weight.shallow_clone()));
        }
        all
    }

    /// The tensors acting needs: encoder, RSSM, goal decoder, skill policy and worker actor.
    fn acting_tensors(&self) -> Vec<(String, Tensor)> {
        let mut all: Vec<_> = prefixed("wm", &self.wm.params)
            .into_iter()
            .filter(|(n, _)| n.starts_with("wm/enc") || n.starts_with("wm/rssm/"))
            .collect();
        all.extend(
            prefixed("vae", &self.vae.params)
                .into_iter()
                .filter(|(n, _)| n.starts_with("vae/dec/")),
        );
        all.extend(prefixed("manager/policy", &self.manager.policy.params));
        all.extend(prefixed("worker/actor", &self.worker.actor.params));
        all
    }

    fn metadata(&self) -> BTreeMap<String, String> {
        let position = self.act_noise.lock().expect("acting noise lock").position();
        let mut meta: BTreeMap<String, String> = self
            .counters()
            .into_iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        meta.insert("seed".into(), self.config.seed.to_string());
        meta.insert("act_noise_position".into(), position.to_string());
        meta.insert("config".into(), self.config.to_toml_string());
        meta
    }

    fn restore(&mut self, decoded: &Decoded) -> Result<(), AgentError> {
        let tensors = self.checkpoint_tensors();
        decoded.check(&tensors)?;
        let keys: Vec<&'static str> = self.counters().into_iter().map(|(k, _)| k).collect();
        let values = keys
            .iter()
            .map(|k| decoded.number::<u64>(k))
            .collect::<Result<Vec<u64>, _>>()?;
        let seed: u64 = decoded.number("seed")?;
        let position: u128 = decoded.number("act_noise_position")?;
        // Everything checked: from here on nothing fails.
        decoded.copy_into(&tensors);
        // In `counters` order: the agent's step, the optimisers' steps (counted on the
        // device), then the critics' update counts.
        let (m, w) = (&mut self.manager, &mut self.worker);
        self.step = values[0];
        let optimisers: [&mut Adam; 7] = [
            &mut self.wm_opt,
            &mut self.vae_opt,
            &mut m.policy_opt,
            &mut m.extrinsic.opt,
            &mut m.exploration.opt,
            &mut w.actor_opt,
            &mut w.value.opt,
        ];
        for (opt, value) in optimisers.into_iter().zip(&values[1..8]) {
            opt.set_steps(*value);
        }
        let slots: [&mut u64; 3] = [
            &mut m.extrinsic.updates,
            &mut m.exploration.updates,
            &mut w.value.updates,
        ];
        for (slot, value) in slots.into_iter().zip(&values[8..]) {
            *slot = *value;
        }
        self.config.seed = seed;
        *self.act_noise.lock().expect("acting noise lock") = Noise::for_acting(seed, position);
        Ok(())
    }
}

impl Agent for Director {
    fn train(&mut self, batch: &Batch) -> Result<Metrics, AgentError> {
        batch.validate_for(&self.config)?;
        let goal_horizon = self.config.director.goal_horizon;
        if self.vae.uses_context() && batch.t <= goal_horizon {
            return Err(BatchError::TooShort {
                steps: batch.t,
                needed: goal_horizon,
                why: "director.goal_context (states a goal horizon apart)",
            }
            .into());
        }
        let data = batch.to_tensors(self.device);
        let _autocast = (self.config.precision == Precision::Bf16)
            .then(|| crate::fused::Autocast::enter(self.device, true));
        let mut noise =
            Noise::for_update(self.config.seed, self.step).on_device(self.config.noise_on_device);
        let mut log = ScalarLog::default();
        let mut grad_norms = Vec::new();
        let mut timings = Vec::new();

        let started = std::time::Instant::now();
        let post = if self.freeze.is_frozen("wm") {
            let out = tch::no_grad(|| self.wm.loss(&data, &mut noise));
            log.append(out.metrics);
            out.post
        } else {
            let out = self.wm.loss(&data, &mut noise);
            let step = self.wm_opt.minimize(&out.loss, false);
            grad_norms.push(("model_grad_norm", step.grad_norm));
            log.append(out.metrics);
            out.post.detach()
        };
        crate::metrics::phase_done(self.device, self.config.sync_timings);
        timings.push(("time_world_model_ms", started.elapsed()));

        let (vae_goal, vae_context) = self
            .vae
            .training_pairs(&post.deter, self.config.director.goal_horizon as i64);
        let start = post.flatten_batch();
        let n = start.deter.size()[0];
        let vae_uniform = noise.uniform(&self.vae.noise_shape(vae_goal.size()[0]), self.device);
        if !self.freeze.is_frozen("vae") {
            let started = std::time::Instant::now();
            let loss = self
                .vae
                .loss(&vae_goal, &vae_context, &vae_uniform, &mut log);
            let step = self.vae_opt.minimize(&loss, false);
            grad_norms.push(("vae_grad_norm", step.grad_norm));
            crate::metrics::phase_done(self.device, self.config.sync_timings);
            timings.push(("time_goal_vae_ms", started.elapsed()));
        }

        let train_manager = !self.freeze.is_frozen("manager");
        let train_worker = !self.freeze.is_frozen("worker");
        if train_manager || train_worker {
            let d = self.config.director.clone();
            let started = std::time::Instant::now();
            let start_cont = 1.0 - data.is_terminal.flatten(0, 1);
            // Without a worker update nothing needs the graph through the rollout.
            let grad_guard = (!train_worker).then(tch::no_grad_guard);
            let rollout = self.imagine(&start, &start_cont, &mut noise);
            drop(grad_guard);
            let h = d.imag_horizon as i64;
            let later = rollout.traj.feat.narrow(0, 1, h).detach();
            let expl_uniform = noise.uniform(&[h, n, self.vae.noise_shape(n)[1]], self.device);
            let rewards = tch::no_grad(|| {
                let deter = rollout.traj.deter();
                let first = deter.get(0).unsqueeze(0).expand([h, -1, -1], false);
                ManagerRewards {
                    extrinsic: self.wm.reward(&later),
                    exploration: self.vae.exploration_reward(
                        &deter.narrow(0, 1, h),
                        &first,
                        &expl_uniform,
                    ),
                }
            });
            log.mean("imag_extrinsic_reward", &rewards.extrinsic);
            log.mean("imag_exploration_reward", &rewards.exploration);
            crate::metrics::phase_done(self.device, self.config.sync_timings);
            timings.push(("time_imagination_ms", started.elapsed()));
            if train_worker {
                let started = std::time::Instant::now();
                grad_norms.extend(self.worker.train(&rollout, d.discount, d.lambda, &mut log));
                crate::metrics::phase_done(self.device, self.config.sync_timings);
                timings.push(("time_worker_ms", started.elapsed()));
            }
            if train_manager {
                let started = std::time::Instant::now();
                grad_norms.extend(
                    self.manager
                        .train(&rollout, &rewards, d.discount, d.lambda, &mut log),
                );
                crate::metrics::phase_done(self.device, self.config.sync_timings);
                timings.push(("time_manager_ms", started.elapsed()));
            }
        }
        self.step += 1;
        let mut metrics = Metrics::new();
        for (name, norm) in grad_norms {
            log.mean(name, &norm);
        }
        // The update's only read from the device, every `metrics_every` updates: every
        // scalar at once.
        self.metric_window.add(log, self.step, &mut metrics);
        // Host times of each phase: device times on a CPU, and on a GPU with
        // `sync_timings` (`metrics::phase_done`).
        for (name, elapsed) in timings {
            metrics.insert(name.to_string(), elapsed.as_secs_f64() * 1e3);
        }
        Ok(metrics)
    }

    fn initial_state(&self, n: usize) -> PolicyState {
        let zeros = |size: i64| Tensor::zeros([n as i64, size], (Kind::Float, self.device));
        let mut state = PolicyState::new(n);
        state.set("deter", zeros(self.wm.rssm.deter_size()));
        state.set("stoch", zeros(self.wm.rssm.stoch_size()));
        state.set("action", zeros(self.config.action_size as i64));
        state.set("goal", zeros(self.wm.rssm.deter_size()));
        state.set(
            "goal_step",
            Tensor::zeros([n as i64], (Kind::Float, self.device)),
        );
        state
    }

    fn policy(
        &self,
        obs: &Obs,
        state: &mut PolicyState,
        mode: PolicyMode,
    ) -> Result<Vec<f32>, AgentError> {
        obs.validate_for(&self.config)?;
        let n = obs.n as i64;
        let a = self.config.action_size as i64;
        state.expect_envs(obs.n)?;
        let d = self.wm.rssm.deter_size();
        let deter = state.expect("deter", &[d])?;
        let stoch = state.expect("stoch", &[self.wm.rssm.stoch_size()])?;
        let prev_action = state.expect("action", &[a])?;
        let prev_goal = state.expect("goal", &[d])?;
        let goal_step = state.expect("goal_step", &[])?;
        let _guard = tch::no_grad_guard();
        let dev = self.device;
        let obs_t = obs.to_tensors(dev);
        let (uniform, skill_uniform, normal) = {
            let mut noise = self.act_noise.lock().expect("acting noise lock");
            (
                noise.uniform(&self.wm.rssm.noise_shape(n), dev),
                noise.uniform(&self.manager.policy.noise_shape(n), dev),
                noise.normal(&[n, a], dev),
            )
        };
        let embed = self.wm.embed(&obs_t.image, &obs_t.proprio, &obs_t.reward);
        let latent =
            self.wm
                .rssm
                .obs_step(deter, stoch, prev_action, &embed, &obs_t.is_first, &uniform);
        let feat = latent.feat();
        // The step within the episode restarts at is_first; the manager decides at
        // multiples of the goal horizon (the rule of `imagination::manager_decides`).
        let step: Tensor = goal_step * (1.0 - &obs_t.is_first);
        let decides = step
            .fmod(self.config.director.goal_horizon as i64)
            .eq(0.0)
            .to_kind(Kind::Float)
            .unsqueeze(-1);
        let skill = self
            .manager
            .policy
            .act(&feat, &skill_uniform, !mode.samples_goal());
        let new_goal = self.vae.decode(&skill, &latent.deter);
        let goal = &new_goal * &decides + prev_goal * (1.0 - &decides);
        let (mean, std) = self.worker.dist(&feat, &goal);
        let action = if mode.samples_action() {
            mean + std * normal
        } else {
            mean
        };
        let action = action.clamp(-1.0, 1.0);
        let out = Vec::<f32>::try_from(action.to_device(Device::Cpu).flatten(0, -1))?;
        state.set("deter", latent.deter);
        state.set("stoch", latent.stoch);
        state.set("action", action);
        state.set("goal", goal);
        state.set("goal_step", step + 1.0);
        Ok(out)
    }

    /// Per env, from the state `policy` left (the posterior of this step and the goal the
    /// worker follows): `decided` (1 where the manager picked the goal at this step), the
    /// reward head's prediction for the state (`reward_now`) and for the goal
    /// (`reward_goal`; a goal is a `deter`, completed by the prior's mode), the worker's
    /// reward `cosine_goal`; then, for the goals the manager could have picked here, the
    /// predicted reward of `candidates` codes drawn uniformly (`uniform_reward_*`, the goal
    /// space's reach), of `candidates` drawn from the manager (`manager_reward_*`), of the
    /// manager's mode (`greedy_reward`), the correlation over the uniform codes between the
    /// manager's log-probability and the predicted reward (`logp_reward_corr`: does it
    /// prefer the goals the world model expects to pay?) and the manager's normalised
    /// entropy.
    fn diagnostics(
        &self,
        state: &PolicyState,
        candidates: usize,
    ) -> Result<Vec<BTreeMap<String, f64>>, AgentError> {
        let n = state.n() as i64;
        let d = self.wm.rssm.deter_size();
        let deter = state.expect("deter", &[d])?;
        let stoch = state.expect("stoch", &[self.wm.rssm.stoch_size()])?;
        let goal = state.expect("goal", &[d])?;
        let goal_step = state.expect("goal_step", &[])?;
        let _guard = tch::no_grad_guard();
        let dev = self.device;
        let horizon = self.config.director.goal_horizon as f64;
        let c = candidates.max(2) as i64;
        let (latents, classes) = (
            self.config.director.skill_latents as i64,
            self.config.director.skill_classes as i64,
        );
        let (uniform_codes, manager_uniform) = {
            let mut noise = self.diag_noise.lock().expect("diagnostics noise lock");
            (
                noise.uniform(&[n, c, latents], dev),
                noise.uniform(&[n, c, latents], dev),
            )
        };
        // `policy` advanced goal_step past this step.
        let decided = (goal_step - 1.0).fmod(horizon).eq(0.0).to_kind(Kind::Float);
        let feat = Tensor::cat(&[deter, stoch], -1);
        let reward_of = |goals: &Tensor| self.wm.reward(&self.wm.rssm.prior_mode_feat(goals));
        let reward_now = self.wm.reward(&feat);
        let reward_goal = reward_of(goal);
        let cosine_goal = cosine::cosine_max(goal, deter);
        let context = deter.unsqueeze(1).expand([n, c, d], false);
        // Uniform codes: one class per latent, each equally likely (the goal VAE's prior).
        let index = (uniform_codes * classes as f64)
            .floor()
            .clamp(0.0, (classes - 1) as f64)
            .to_kind(Kind::Int64);
        let codes = index.one_hot(classes).to_kind(Kind::Float); // [N, c, L, C]
        let uniform_reward = reward_of(&self.vae.decode(&codes.flatten(-2, -1), &context));
        let log_probs = self.manager.policy.log_probs(&feat); // [N, L, C]
        let sampled = crate::categorical::sample_straight_through(
            &log_probs
                .unsqueeze(1)
                .expand([n, c, latents, classes], false),
            &manager_uniform,
        );
        let manager_reward = reward_of(&self.vae.decode(&sampled.flatten(-2, -1), &context));
        let greedy = crate::categorical::mode(&log_probs).flatten(-2, -1);
        let greedy_reward = reward_of(&self.vae.decode(&greedy, deter));
        let logp = (log_probs.unsqueeze(1) * &codes).sum_dim_intlist(
            [-2, -1].as_slice(),
            false,
            Kind::Float,
        );
        let centred = |x: &Tensor| x - x.mean_dim(-1, true, Kind::Float);
        let (lc, rc) = (centred(&logp), centred(&uniform_reward));
        let corr = (&lc * &rc).sum_dim_intlist(-1, false, Kind::Float)
            / ((lc.square().sum_dim_intlist(-1, false, Kind::Float)
                * rc.square().sum_dim_intlist(-1, false, Kind::Float))
            .sqrt()
                + 1e-12);
        let entropy =
            self.manager
                .policy
                .normalised_entropy(&log_probs)
                .mean_dim(-1, false, Kind::Float);
        let columns = Tensor::stack(
            &[
                decided,
                reward_now,
                reward_goal,
                cosine_goal,
                uniform_reward.mean_dim(-1, false, Kind::Float),
                uniform_reward.amax(-1, false),
                manager_reward.mean_dim(-1, false, Kind::Float),
                manager_reward.amax(-1, false),
                greedy_reward,
                corr,
                entropy,
            ],
            -1,
        );
        let values = Vec::<f32>::try_from(columns.to_device(Device::Cpu).flatten(0, -1))?;
        Ok(values
            .chunks(DIAGNOSTIC_NAMES.len())
            .map(|row| {
                DIAGNOSTIC_NAMES
                    .iter()
                    .zip(row)
                    .map(|(name, v)| (name.to_string(), f64::from(*v)))
                    .collect()
            })
            .collect())
    }

    fn save(&self, path: &Path) -> Result<(), AgentError> {
        checkpoint::save(self, path)
    }

    fn load(&mut self, path: &Path) -> Result<(), AgentError> {
        checkpoint::load(self, path)
    }

    fn params(&self) -> Result<Vec<u8>, AgentError> {
        Ok(checkpoint::params(self))
    }

    fn load_params(&mut self, blob: &[u8]) -> Result<(), AgentError> {
        checkpoint::load_params(self, blob)
    }

    fn config(&self) -> &AgentConfig {
        &self.config
    }

    fn step(&self) -> u64 {
        self.step
    }

    fn set_freeze_mask(&mut self, components: &[&str]) -> Result<(), AgentError> {
        let mask = FreezeMask::new(self.config.agent, components)?;
        self.config.freeze = mask.names();
        self.freeze = mask;
        Ok(())
    }

    fn close_metric_window(&mut self) -> Metrics {
        self.metric_window.take()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::batch::Batch;

    /// Steps of an imagined rollout at which the goal differs from the previous step's.
    fn imagined_goal_changes(goal_horizon: usize) -> (Vec<i64>, Vec<i64>) {
        let config = AgentConfig::preset(
            "tiny",
            &[
                "agent=\"director\"",
                "action_size=2",
                &format!("director.goal_horizon={goal_horizon}"),
            ],
        )
        .unwrap();
        let agent = Director::new(config).unwrap();
        let batch = Batch::zeros(2, 3, 0, 2).to_tensors(Device::Cpu);
        let mut noise = Noise::for_update(0, 0);
        let start = agent
            .wm
            .loss(&batch, &mut noise)
            .post
            .flatten_batch()
            .detach();
        let start_cont = Tensor::ones([6], (Kind::Float, Device::Cpu));
        let rollout = tch::no_grad(|| agent.imagine(&start, &start_cont, &mut noise));
        let h = agent.config.director.imag_horizon as i64;
        assert_eq!(rollout.goals.size(), [h + 1, 6, 64]);
        assert_eq!(rollout.skills.size()[0], rollout.decisions.len() as i64);
        let changes = (0..=h)
            .filter(|&t| t == 0 || !rollout.goals.get(t).equal(&rollout.goals.get(t - 1)))
            .collect();
        (rollout.decisions, changes)
    }

    #[test]
    fn manager_picks_a_goal_only_at_multiples_of_the_goal_horizon_in_imagination() {
        let every: Vec<i64> = (0..=16).collect();
        assert_eq!(imagined_goal_changes(1), (every.clone(), every));
        assert_eq!(imagined_goal_changes(8), (vec![0, 8, 16], vec![0, 8, 16]));
        assert_eq!(
            imagined_goal_changes(5),
            (vec![0, 5, 10, 15], vec![0, 5, 10, 15])
        );
        // Longer than the rollout: one decision, at the start.
        assert_eq!(imagined_goal_changes(40), (vec![0], vec![0]));
    }
}
