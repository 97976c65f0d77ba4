//! The goal autoencoder (reference `hierarchy.py: enc, dec, train_vae_replay, elbo_reward`):
//! a deterministic state `[.., D]` is encoded to `latents` one-hot categoricals of `classes`
//! classes (straight-through samples), and decoded back to a state. Trained on replay
//! posterior states by MSE (summed over D) plus a KL to the uniform prior whose weight steers
//! the KL toward its target (10 nats by default).
//!
//! Its decoder turns the manager's skill codes into goals; its reconstruction error (mean
//! squared error of a state) is the manager's exploration reward: states it cannot yet
//! compress are novel.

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
        let encoder = Head::new(
            &mut init.sub("enc"),
            deter,
            d.goal_encoder.layers,
            d.goal_encoder.units,
            latents * classes,
            WeightInit::Uniform,
        );
        let decoder = Head::new(
            &mut init.sub("dec"),
            latents * classes,
            d.goal_decoder.layers,
            d.goal_decoder.units,
            deter,
            WeightInit::Uniform,
        );
        GoalVae {
            latents,
            classes,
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

    /// Log-probabilities `[.., L, C]` of the code of states `[.., D]` (no uniform mixing, as
    /// the reference's `goal_encoder.unimix: 0`).
    pub fn encode(&self, state: &Tensor) -> Tensor {
        let mut shape = state.size();
        shape.pop();
        shape.extend([self.latents, self.classes]);
        self.encoder
            .forward(state)
            .view(shape.as_slice())
            .log_softmax(-1, Kind::Float)
    }

    /// The state `[.., D]` a flat code `[.., L*C]` stands for (the decoder's mean).
    pub fn decode(&self, skill: &Tensor) -> Tensor {
        self.decoder.forward(skill)
    }

    /// A straight-through sample of the code of `state`, flat `[.., L*C]`, and the
    /// log-probabilities it was drawn from.
    fn sample_code(&self, state: &Tensor, uniform: &Tensor) -> (Tensor, Tensor) {
        let log_probs = self.encode(state);
        let code = sample_straight_through(&log_probs, uniform).flatten(-2, -1);
        (code, log_probs)
    }

    /// `KL(q(z | s) || uniform)` summed over the latents: `[..]`.
    pub fn kl_to_prior(&self, log_probs: &Tensor) -> Tensor {
        let uniform = log_probs.full_like(-(self.classes as f64).ln());
        kl(log_probs, &uniform)
    }

    /// The loss on detached states `[N, D]`, with uniforms `noise_shape(N)`. Moves the KL
    /// weight first (from this batch's KL), as the reference.
    pub fn loss(&mut self, state: &Tensor, uniform: &Tensor, log: &mut ScalarLog) -> Tensor {
        let state = state.detach();
        let (code, log_probs) = self.sample_code(&state, uniform);
        let recon = self.decode(&code);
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

    /// The exploration reward of states `[.., D]`: the reconstruction error through a sampled
    /// code (uniforms `[.., L]`), without gradient.
    pub fn exploration_reward(&self, state: &Tensor, uniform: &Tensor) -> Tensor {
        tch::no_grad(|| {
            let (code, _) = self.sample_code(state, uniform);
            reconstruction_error(state, &self.decode(&code))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    fn vae() -> GoalVae {
        let config = AgentConfig::preset("tiny", &["action_size=2", "agent=\"director\""]).unwrap();
        GoalVae::new(&config, 64, &mut Noise::for_init(0), Device::Cpu)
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
        let goal = vae.decode(&skill.unsqueeze(0));
        let uniform = Noise::for_update(0, 0).uniform(&vae.noise_shape(1), Device::Cpu);
        let reward = vae.exploration_reward(&goal, &uniform).double_value(&[0]);
        assert_eq!(reward, 0.0);
        // Another state is not reconstructed: positive reward.
        let other = vae
            .exploration_reward(&(&goal + 1.0), &uniform)
            .double_value(&[0]);
        assert!(other > 0.5, "{other}");
    }

    #[test]
    fn near_uniform_code_has_kl_below_target_so_the_kl_weight_falls() {
        let mut vae = vae();
        let state = Noise::for_update(0, 1).normal(&[16, 64], Device::Cpu) * 0.01;
        let uniform = Noise::for_update(0, 2).uniform(&vae.noise_shape(16), Device::Cpu);
        let mut log = ScalarLog::default();
        let _ = vae.loss(&state, &uniform, &mut log);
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
