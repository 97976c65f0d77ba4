//! The goal autoencoder (reference `hierarchy.py: enc, dec, train_vae_replay, elbo_reward`):
//! a deterministic state `[.., D]` is encoded to `latents` one-hot categoricals of `classes`
//! classes (straight-through samples), and decoded back to a state. Trained on replay
//! posterior states by MSE (summed over D) plus a KL to the uniform prior whose weight steers
//! the KL toward its target (10 nats by default).
//!
//! Its decoder turns the manager's skill codes into goals; its reconstruction error (mean
//! squared error of a state) is the manager's exploration reward: states it cannot yet
//! compress are novel.
//!
//! With `director.goal_context` both networks also take a context state (the reference's
//! `goal_encoder.inputs: [goal, context]`, `goal_decoder.inputs: [skill, context]`,
//! `vae_span: False`): the code describes the state `goal_horizon` steps after the context,
//! relative to it. It trains on the pairs (state t, state t + K) of each replay sequence,
//! decodes a skill against the state where the manager picks it, and the exploration reward
//! of an imagined state is its reconstruction against the rollout's first state.

use tch::{Kind, Tensor};

use crate::categorical::{kl, sample_straight_through};
use crate::config::AgentConfig;
use crate::director::auto_adapt::AutoAdapt;
use crate::metrics::ScalarLog;
use crate::noise::Noise;
use crate::params::{Init, ParamSet, WeightInit};
use crate::world_model::Head;

pub struct GoalVae {
    latents: i64,
    classes: i64,
    /// Whether encoder and decoder take the context state (`director.goal_context`).
    context: bool,
    encoder: Head,
    decoder: Head,
    /// The KL weight (`vae_kl`), a scalar.
    pub kl_weight: AutoAdapt,
    /// Encoder and decoder weights (the `vae` component with `kl_weight`).
    pub params: ParamSet,
}

/// Mean squared error over the last axis: the exploration reward of `state` given its
/// reconstruction. Zero exactly when the state is reconstructed exactly.
pub fn reconstruction_error(state: &Tensor, recon: &Tensor) -> Tensor {
    (recon - state).square().mean_dim(-1, false, Kind::Float)
}

impl GoalVae {
    pub fn new(
        config: &AgentConfig,
        deter: i64,
        noise: &mut Noise,
        device: tch::Device,
    ) -> GoalVae {
        let d = &config.director;
        let (latents, classes) = (d.skill_latents as i64, d.skill_classes as i64);
        let mut params = ParamSet::default();
        let mut init = Init::new(&mut params, noise, device);
        let context = if d.goal_context { deter } else { 0 };
        let encoder = Head::new(
            &mut init.sub("enc"),
            deter + context,
            d.goal_encoder.layers,
            d.goal_encoder.units,
            latents * classes,
            WeightInit::Uniform,
        );
        let decoder = Head::new(
            &mut init.sub("dec"),
            latents * classes + context,
            d.goal_decoder.layers,
            d.goal_decoder.units,
            deter,
            WeightInit::Uniform,
        );
        GoalVae {
            latents,
            classes,
            context: d.goal_context,
            encoder,
            decoder,
            kl_weight: AutoAdapt::new(&d.vae_kl, &[], false, device),
            params,
        }
    }

    /// Width of a flat skill code (`latents * classes`).
    pub fn skill_size(&self) -> i64 {
        self.latents * self.classes
    }

    /// Shape of the uniforms that sampling `n` codes consumes.
    pub fn noise_shape(&self, n: i64) -> [i64; 2] {
        [n, self.latents]
    }

    /// Whether encoder and decoder take a context state.
    pub fn uses_context(&self) -> bool {
        self.context
    }

    /// `x` with the context appended on the last axis when the networks take one.
    fn with_context(&self, x: &Tensor, context: &Tensor) -> Tensor {
        if self.context {
            Tensor::cat(&[x, &context.detach()], -1)
        } else {
            x.shallow_clone()
        }
    }

    /// Log-probabilities `[.., L, C]` of the code of states `[.., D]` given contexts `[.., D]`
    /// (ignored without `goal_context`; no uniform mixing, as the reference's
    /// `goal_encoder.unimix: 0`).
    pub fn encode(&self, state: &Tensor, context: &Tensor) -> Tensor {
        let mut shape = state.size();
        shape.pop();
        shape.extend([self.latents, self.classes]);
        self.encoder
            .forward(&self.with_context(state, context))
            .view(shape.as_slice())
            .log_softmax(-1, Kind::Float)
    }

    /// The state `[.., D]` a flat code `[.., L*C]` stands for (the decoder's mean), given
    /// the context `[.., D]` it was picked in (ignored without `goal_context`).
    pub fn decode(&self, skill: &Tensor, context: &Tensor) -> Tensor {
        self.decoder.forward(&self.with_context(skill, context))
    }

    /// A straight-through sample of the code of `state`, flat `[.., L*C]`, and the
    /// log-probabilities it was drawn from.
    fn sample_code(&self, state: &Tensor, context: &Tensor, uniform: &Tensor) -> (Tensor, Tensor) {
        let log_probs = self.encode(state, context);
        let code = sample_straight_through(&log_probs, uniform).flatten(-2, -1);
        (code, log_probs)
    }

    /// `KL(q(z | s) || uniform)` summed over the latents: `[..]`.
    pub fn kl_to_prior(&self, log_probs: &Tensor) -> Tensor {
        let uniform = log_probs.full_like(-(self.classes as f64).ln());
        kl(log_probs, &uniform)
    }

    /// The `(goal, context)` pairs `[N, D]` the autoencoder trains on, from the posterior
    /// states `[B, T, D]` of a batch: every state as its own context without `goal_context`
    /// (`N = B T`); with it, state t + K against state t of the same sequence
    /// (`N = B (T - K)`). Panics unless `T > K` then (`Director::train` checks the batch).
    pub fn training_pairs(&self, deter: &Tensor, goal_horizon: i64) -> (Tensor, Tensor) {
        let deter = deter.detach();
        if !self.context {
            let flat = deter.flatten(0, 1);
            return (flat.shallow_clone(), flat);
        }
        let t = deter.size()[1];
        assert!(t > goal_horizon, "{t} steps, goal horizon {goal_horizon}");
        let context = deter.narrow(1, 0, t - goal_horizon).flatten(0, 1);
        let goal = deter
            .narrow(1, goal_horizon, t - goal_horizon)
            .flatten(0, 1);
        (goal, context)
    }

    /// The loss on detached `(goal, context)` pairs `[N, D]` (`training_pairs`), with
    /// uniforms `noise_shape(N)`. Moves the KL weight first (from this batch's KL), as the
    /// reference.
    pub fn loss(
        &mut self,
        goal: &Tensor,
        context: &Tensor,
        uniform: &Tensor,
        log: &mut ScalarLog,
    ) -> Tensor {
        let state = goal.detach();
        let (code, log_probs) = self.sample_code(&state, context, uniform);
        let recon = self.decode(&code, context);
        let rec = (&recon - &state)
            .square()
            .sum_dim_intlist(-1, false, Kind::Float);
        let kl = self.kl_to_prior(&log_probs);
        let weight = self.kl_weight.update(&kl);
        let loss = (&rec + &kl * &weight).mean(Kind::Float);
        log.mean("vae_rec_loss", &rec);
        log.mean("vae_kl", &kl);
        log.mean("vae_kl_weight", &weight);
        log.mean("vae_loss", &loss);
        loss
    }

    /// The exploration reward of states `[.., D]` given contexts `[.., D]`: the
    /// reconstruction error through a sampled code (uniforms `[.., L]`), without gradient.
    pub fn exploration_reward(&self, state: &Tensor, context: &Tensor, uniform: &Tensor) -> Tensor {
        tch::no_grad(|| {
            let (code, _) = self.sample_code(state, context, uniform);
            reconstruction_error(state, &self.decode(&code, context))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    fn vae() -> GoalVae {
        vae_with(&[])
    }

    fn vae_with(extra: &[&str]) -> GoalVae {
        let mut overrides = vec!["action_size=2", "agent=\"director\""];
        overrides.extend_from_slice(extra);
        let config = AgentConfig::preset("tiny", &overrides).unwrap();
        GoalVae::new(&config, 64, &mut Noise::for_init(0), Device::Cpu)
    }

    #[test]
    fn with_goal_context_the_pairs_are_k_steps_apart_and_the_decoder_reads_the_context() {
        // Posterior states [B=2, T=5, D=64] whose value is 10 b + t in every unit.
        let deter = (Tensor::arange(10, (Kind::Float, Device::Cpu)).view([2, 5, 1])
            + Tensor::from_slice(&[0.0f32, 5.0]).view([2, 1, 1]))
        .expand([2, 5, 64], false)
        .contiguous();
        let skill = Tensor::zeros([1, 64], (Kind::Float, Device::Cpu));
        let _ = skill.narrow(1, 0, 1).fill_(1.0);
        let a = Tensor::zeros([1, 64], (Kind::Float, Device::Cpu));

        let plain = vae_with(&[]);
        assert!(!plain.uses_context());
        let (goal, context) = plain.training_pairs(&deter, 3);
        assert_eq!(goal.size(), [10, 64]);
        assert!(goal.equal(&context));
        // Without context the decoder ignores it.
        assert!(plain
            .decode(&skill, &a)
            .equal(&plain.decode(&skill, &(&a + 3.0))));

        let vae = vae_with(&["director.goal_context=true", "director.goal_horizon=3"]);
        assert!(vae.uses_context());
        let (goal, context) = vae.training_pairs(&deter, 3);
        assert_eq!(goal.size(), [4, 64]);
        // Sequence 0: contexts t = 0, 1 with goals t = 3, 4; sequence 1 (values + 5) likewise.
        let firsts = |x: &Tensor| Vec::<f32>::try_from(x.select(1, 0)).unwrap();
        assert_eq!(firsts(&context), [0.0, 1.0, 10.0, 11.0]);
        assert_eq!(firsts(&goal), [3.0, 4.0, 13.0, 14.0]);
        // The decoded goal depends on the context; the loss and the exploration reward run.
        let moved = (vae.decode(&skill, &a) - vae.decode(&skill, &(&a + 3.0)))
            .abs()
            .max()
            .double_value(&[]);
        assert!(moved > 1e-4, "{moved}");
        let mut vae = vae;
        let uniform = Noise::for_update(0, 3).uniform(&vae.noise_shape(4), Device::Cpu);
        let mut log = ScalarLog::default();
        let loss = vae.loss(&goal, &context, &uniform, &mut log);
        assert!(loss.double_value(&[]).is_finite());
        let r = vae.exploration_reward(&goal, &context, &uniform);
        assert_eq!(r.size(), [4]);
    }

    #[test]
    fn exploration_reward_is_zero_for_a_perfect_reconstruction() {
        let state = Tensor::from_slice(&[0.3f32, -1.2, 2.0, 0.0]).view([2, 2]);
        let r = reconstruction_error(&state, &state.copy());
        assert_eq!(Vec::<f32>::try_from(r).unwrap(), [0.0, 0.0]);
        // Off by (1, -1) in one row: mean of squares 1; off by (0, 2): 2.
        let off = Tensor::from_slice(&[1.3f32, -2.2, 2.0, 2.0]).view([2, 2]);
        let r = Vec::<f32>::try_from(reconstruction_error(&state, &off)).unwrap();
        assert!(
            (r[0] - 1.0).abs() < 1e-6 && (r[1] - 2.0).abs() < 1e-6,
            "{r:?}"
        );
    }

    #[test]
    fn exploration_reward_of_a_decoded_goal_is_zero_when_its_code_is_certain() {
        // A state the decoder produced from a code, whose encoding puts all mass on that
        // code, is reconstructed exactly: zero reward. Force the encoder's output layer to a
        // fixed code (zero weights, bias +-50) so that every state encodes to it.
        let vae = vae();
        let skill = Tensor::zeros([8, 8], (Kind::Float, Device::Cpu));
        let _ = skill.narrow(1, 3, 1).fill_(1.0);
        let skill = skill.flatten(0, -1);
        let _guard = tch::no_grad_guard();
        for (name, t) in vae.params.named() {
            if name == "enc/out/weight" {
                let _ = t.shallow_clone().zero_();
            }
            if name == "enc/out/bias" {
                t.shallow_clone().copy_(&((&skill * 2.0 - 1.0) * 50.0));
            }
        }
        let none = Tensor::zeros([1, 64], (Kind::Float, Device::Cpu));
        let goal = vae.decode(&skill.unsqueeze(0), &none);
        let uniform = Noise::for_update(0, 0).uniform(&vae.noise_shape(1), Device::Cpu);
        let reward = vae
            .exploration_reward(&goal, &none, &uniform)
            .double_value(&[0]);
        assert_eq!(reward, 0.0);
        // Another state is not reconstructed: positive reward.
        let other = vae
            .exploration_reward(&(&goal + 1.0), &none, &uniform)
            .double_value(&[0]);
        assert!(other > 0.5, "{other}");
    }

    #[test]
    fn near_uniform_code_has_kl_below_target_so_the_kl_weight_falls() {
        let mut vae = vae();
        let state = Noise::for_update(0, 1).normal(&[16, 64], Device::Cpu) * 0.01;
        let uniform = Noise::for_update(0, 2).uniform(&vae.noise_shape(16), Device::Cpu);
        let mut log = ScalarLog::default();
        let _ = vae.loss(&state, &state, &uniform, &mut log);
        let mut m = Default::default();
        log.write_into(&mut m);
        assert!(m["vae_kl"] < 10.0 / 1.1, "{m:?}");
        assert!((m["vae_kl_weight"] - 1.0 / 1.1).abs() < 1e-6, "{m:?}");
        // The maximum KL to a uniform prior is L ln C = 8 ln 8.
        let certain = Tensor::full([1, 8, 8], -1e4, (Kind::Float, Device::Cpu));
        let _ = certain.narrow(2, 0, 1).fill_(0.0);
        let kl = vae
            .kl_to_prior(&certain.log_softmax(-1, Kind::Float))
            .double_value(&[0]);
        assert!((kl - 8.0 * 8f64.ln()).abs() < 1e-4, "{kl}");
    }
}
