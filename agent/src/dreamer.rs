//! The flat agent: DreamerV3's world model and actor-critic behind the `Agent` trait.
//!
//! One update (reference `agent.py: Agent.train`): a world-model step on the batch, then an
//! actor and a critic step on imagined rollouts that start from every posterior state of the
//! batch (detached). Components: `wm`, `actor`, `critic` (the slow critic follows `critic`).

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Mutex;

use tch::{Device, Kind, Tensor};

use crate::actor_critic::{ActorCritic, ActorCriticOptimizers};
use crate::agent::{Agent, PolicyMode, PolicyState};
use crate::batch::{Batch, Obs};
use crate::checkpoint::{self, optimizer_tensors, prefixed, Checkpointed, Decoded};
use crate::config::{AgentConfig, Precision};
use crate::error::AgentError;
use crate::freeze::FreezeMask;
use crate::metrics::{MetricWindow, Metrics, ScalarLog};
use crate::noise::Noise;
use crate::optim::Adam;
use crate::world_model::WorldModel;

pub struct DreamerV3 {
    config: AgentConfig,
    device: Device,
    freeze: FreezeMask,
    wm: WorldModel,
    ac: ActorCritic,
    wm_opt: Adam,
    actor_opt: Adam,
    critic_opt: Adam,
    step: u64,
    act_noise: Mutex<Noise>,
    /// The updates' scalars, read every `metrics_every` updates.
    metric_window: MetricWindow,
}

impl DreamerV3 {
    pub fn new(config: AgentConfig) -> Result<DreamerV3, AgentError> {
        config.validate()?;
        let device = config.tch_device()?;
        let freeze = FreezeMask::new(config.agent, &config.freeze)?;
        let mut init = Noise::for_init(config.seed);
        let wm = WorldModel::new(&config, &mut init);
        let ac = ActorCritic::new(&config, wm.rssm.feat_size(), &mut init);
        let metrics_every = config.metrics_every;
        Ok(DreamerV3 {
            wm_opt: Adam::new(&config.model_opt, &wm.params),
            actor_opt: Adam::new(&config.actor_opt, &ac.actor.params),
            critic_opt: Adam::new(&config.critic_opt, &ac.critic.params),
            act_noise: Mutex::new(Noise::for_acting(config.seed, 0)),
            config,
            device,
            freeze,
            wm,
            ac,
            step: 0,
            metric_window: MetricWindow::new(metrics_every),
        })
    }
}

impl Checkpointed for DreamerV3 {
    fn kind_name(&self) -> &'static str {
        self.config.agent.name()
    }

    fn learner_step(&self) -> u64 {
        self.step
    }

    /// Every tensor a checkpoint holds, in a fixed order.
    fn checkpoint_tensors(&self) -> Vec<(String, Tensor)> {
        let mut all = prefixed("wm", &self.wm.params);
        all.extend(prefixed("actor", &self.ac.actor.params));
        all.extend(prefixed("critic", &self.ac.critic.params));
        all.extend(prefixed("slow_critic", &self.ac.slow_critic.params));
        all.push((
            "return_norm/low".into(),
            self.ac.return_norm.low.shallow_clone(),
        ));
        all.push((
            "return_norm/high".into(),
            self.ac.return_norm.high.shallow_clone(),
        ));
        all.extend(optimizer_tensors("wm", &self.wm.params, &self.wm_opt));
        all.extend(optimizer_tensors(
            "actor",
            &self.ac.actor.params,
            &self.actor_opt,
        ));
        all.extend(optimizer_tensors(
            "critic",
            &self.ac.critic.params,
            &self.critic_opt,
        ));
        all
    }

    /// The tensors acting needs: encoder, RSSM and actor.
    fn acting_tensors(&self) -> Vec<(String, Tensor)> {
        let mut all: Vec<_> = prefixed("wm", &self.wm.params)
            .into_iter()
            .filter(|(n, _)| n.starts_with("wm/enc") || n.starts_with("wm/rssm/"))
            .collect();
        all.extend(prefixed("actor", &self.ac.actor.params));
        all
    }

    fn metadata(&self) -> BTreeMap<String, String> {
        let position = self.act_noise.lock().expect("acting noise lock").position();
        BTreeMap::from([
            ("step".to_string(), self.step.to_string()),
            ("seed".to_string(), self.config.seed.to_string()),
            ("act_noise_position".to_string(), position.to_string()),
            ("opt/wm/step".to_string(), self.wm_opt.steps().to_string()),
            (
                "opt/actor/step".to_string(),
                self.actor_opt.steps().to_string(),
            ),
            (
                "opt/critic/step".to_string(),
                self.critic_opt.steps().to_string(),
            ),
            (
                "critic_updates".to_string(),
                self.ac.critic_updates.to_string(),
            ),
            ("config".to_string(), self.config.to_toml_string()),
        ])
    }

    fn restore(&mut self, decoded: &Decoded) -> Result<(), AgentError> {
        let tensors = self.checkpoint_tensors();
        decoded.check(&tensors)?;
        let step: u64 = decoded.number("step")?;
        let seed: u64 = decoded.number("seed")?;
        let position: u128 = decoded.number("act_noise_position")?;
        let opt_steps: [u64; 3] = [
            decoded.number("opt/wm/step")?,
            decoded.number("opt/actor/step")?,
            decoded.number("opt/critic/step")?,
        ];
        let critic_updates: u64 = decoded.number("critic_updates")?;
        // Everything checked: from here on nothing fails.
        decoded.copy_into(&tensors);
        self.step = step;
        self.config.seed = seed;
        *self.act_noise.lock().expect("acting noise lock") = Noise::for_acting(seed, position);
        self.wm_opt.set_steps(opt_steps[0]);
        self.actor_opt.set_steps(opt_steps[1]);
        self.critic_opt.set_steps(opt_steps[2]);
        self.ac.critic_updates = critic_updates;
        Ok(())
    }
}

impl Agent for DreamerV3 {
    fn train(&mut self, batch: &Batch) -> Result<Metrics, AgentError> {
        batch.validate_for(&self.config)?;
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

        let train_actor = !self.freeze.is_frozen("actor");
        let train_critic = !self.freeze.is_frozen("critic");
        if train_actor || train_critic {
            let started = std::time::Instant::now();
            let start = post.flatten_batch();
            let start_cont = 1.0 - data.is_terminal.flatten(0, 1);
            let optimizers = ActorCriticOptimizers {
                actor: train_actor.then_some(&mut self.actor_opt),
                critic: train_critic.then_some(&mut self.critic_opt),
            };
            let norms = self.ac.train(
                &self.wm,
                &start,
                &start_cont,
                &mut noise,
                optimizers,
                &mut log,
            );
            grad_norms.extend(norms);
            crate::metrics::phase_done(self.device, self.config.sync_timings);
            timings.push(("time_actor_critic_ms", started.elapsed()));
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
        let deter = state.expect("deter", &[self.wm.rssm.deter_size()])?;
        let stoch = state.expect("stoch", &[self.wm.rssm.stoch_size()])?;
        let prev_action = state.expect("action", &[a])?;
        let _guard = tch::no_grad_guard();
        let dev = self.device;
        let obs_t = obs.to_tensors(dev);
        let (uniform, normal) = {
            let mut noise = self.act_noise.lock().expect("acting noise lock");
            (
                noise.uniform(&self.wm.rssm.noise_shape(n), dev),
                noise.normal(&[n, a], dev),
            )
        };
        let embed = self.wm.embed(&obs_t.image, &obs_t.proprio, &obs_t.reward);
        let latent =
            self.wm
                .rssm
                .obs_step(deter, stoch, prev_action, &embed, &obs_t.is_first, &uniform);
        let action = self.ac.act(&latent, &normal, !mode.samples_action());
        let out = Vec::<f32>::try_from(action.to_device(Device::Cpu).flatten(0, -1))?;
        state.set("deter", latent.deter);
        state.set("stoch", latent.stoch);
        state.set("action", action);
        Ok(out)
    }

    /// Per env: the reward head's prediction for the state `policy` left (`reward_now`),
    /// the one value both agents share (Director adds its goals'; see its `diagnostics`).
    fn diagnostics(
        &self,
        state: &PolicyState,
        _candidates: usize,
    ) -> Result<Vec<BTreeMap<String, f64>>, AgentError> {
        let deter = state.expect("deter", &[self.wm.rssm.deter_size()])?;
        let stoch = state.expect("stoch", &[self.wm.rssm.stoch_size()])?;
        let reward = tch::no_grad(|| self.wm.reward(&Tensor::cat(&[deter, stoch], -1)));
        let values = Vec::<f32>::try_from(reward.to_device(Device::Cpu).flatten(0, -1))?;
        Ok(values
            .into_iter()
            .map(|r| BTreeMap::from([("reward_now".to_string(), f64::from(r))]))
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
