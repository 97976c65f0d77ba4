//! The recurrent state-space model: a LayerNorm'd GRU deterministic state and `stoch`
//! categorical latents of `classes` classes (1% unimix, straight-through samples), after the
//! reference's `nets.py: RSSM`.
//!
//! Prior step (`img_step`): `x = img_in([stoch, action])`, `deter = gru(x, deter)`,
//! `prior = img_stats(img_out(deter))`. Posterior step (`obs_step`): the prior step's deter
//! plus `post = obs_stats(obs_out([deter, embed]))`.
//!
//! `observe` runs the posterior over whole sequences. Only the recurrence stays in its time
//! loop: the embedding's share of `obs_out`, the actions' share of `img_in` and the prior
//! logits (which no later step needs) are computed for all steps at once, as big matmuls.

use tch::{Device, Kind, Tensor};

use crate::categorical::{mode, sample_straight_through, unimix_log_probs};
use crate::config::RssmConfig;
use crate::nets::{Dense, Post};
use crate::params::{Init, WeightInit};

/// A model state: `deter [.., D]`, the one-hot (straight-through) sample `stoch [.., S*C]`
/// and the log-probabilities it was drawn from `[.., S, C]`.
pub struct Latent {
    pub deter: Tensor,
    pub stoch: Tensor,
    pub log_probs: Tensor,
}

impl Latent {
    /// `[deter, stoch]`, the input of every head and policy.
    pub fn feat(&self) -> Tensor {
        Tensor::cat(&[&self.deter, &self.stoch], -1)
    }

    /// The same tensors (shallow clones, sharing storage and graph).
    pub fn shallow_clone(&self) -> Latent {
        Latent {
            deter: self.deter.shallow_clone(),
            stoch: self.stoch.shallow_clone(),
            log_probs: self.log_probs.shallow_clone(),
        }
    }

    pub fn detach(&self) -> Latent {
        Latent {
            deter: self.deter.detach(),
            stoch: self.stoch.detach(),
            log_probs: self.log_probs.detach(),
        }
    }

    /// Merges the leading two axes (`[B, T, ..] -> [B*T, ..]`).
    pub fn flatten_batch(&self) -> Latent {
        Latent {
            deter: self.deter.flatten(0, 1),
            stoch: self.stoch.flatten(0, 1),
            log_probs: self.log_probs.flatten(0, 1),
        }
    }
}

pub struct Rssm {
    config: RssmConfig,
    action_size: i64,
    initial: Tensor,
    img_in: Dense,
    gru: Dense,
    img_out: Dense,
    img_stats: Dense,
    obs_out: Dense,
    obs_stats: Dense,
}

impl Rssm {
    pub fn new(init: &mut Init, config: &RssmConfig, action_size: i64, embed_size: i64) -> Rssm {
        let (d, u) = (config.deter as i64, config.units as i64);
        let sc = (config.stoch * config.classes) as i64;
        let normal = WeightInit::Normal;
        Rssm {
            config: config.clone(),
            action_size,
            initial: init.zeros("initial", &[d]),
            img_in: Dense::new(
                init,
                "img_in",
                sc + action_size,
                u,
                Post::NormSilu,
                normal,
                1.0,
            ),
            gru: Dense::new(init, "gru", d + u, 3 * d, Post::Norm, normal, 1.0),
            img_out: Dense::new(init, "img_out", d, u, Post::NormSilu, normal, 1.0),
            img_stats: Dense::new(
                init,
                "img_stats",
                u,
                sc,
                Post::Linear,
                WeightInit::Uniform,
                1.0,
            ),
            obs_out: Dense::new(
                init,
                "obs_out",
                d + embed_size,
                u,
                Post::NormSilu,
                normal,
                1.0,
            ),
            obs_stats: Dense::new(
                init,
                "obs_stats",
                u,
                sc,
                Post::Linear,
                WeightInit::Uniform,
                1.0,
            ),
        }
    }

    pub fn deter_size(&self) -> i64 {
        self.config.deter as i64
    }

    pub fn stoch_size(&self) -> i64 {
        (self.config.stoch * self.config.classes) as i64
    }

    /// Width of `Latent::feat`.
    pub fn feat_size(&self) -> i64 {
        self.deter_size() + self.stoch_size()
    }

    /// Shape of the uniforms one step of sampling consumes for `n` states.
    pub fn noise_shape(&self, n: i64) -> [i64; 2] {
        [n, self.config.stoch as i64]
    }

    fn log_probs(&self, flat_logits: &Tensor) -> Tensor {
        let mut shape = flat_logits.size();
        shape.pop();
        shape.extend([self.config.stoch as i64, self.config.classes as i64]);
        unimix_log_probs(&flat_logits.view(shape.as_slice()), self.config.unimix)
    }

    /// Scales actions so that no element exceeds `action_clip` (gradient of the identity
    /// times the scale, as the reference's `sg` on the factor).
    fn clip_action(&self, action: &Tensor) -> Tensor {
        let clip = self.config.action_clip;
        if clip <= 0.0 {
            return action.shallow_clone();
        }
        action * (clip / action.abs().clamp_min(clip)).detach()
    }

    /// The learned initial state for `n` sequences: `deter = tanh(w)`, `stoch` the prior mode.
    pub fn initial(&self, n: i64) -> Latent {
        let deter = self.initial.tanh().unsqueeze(0);
        let log_probs = self.log_probs(&self.img_stats.forward(&self.img_out.forward(&deter)));
        let stoch = mode(&log_probs).flatten(-2, -1);
        Latent {
            deter: deter.expand([n, self.deter_size()], false),
            stoch: stoch.expand([n, self.stoch_size()], false),
            log_probs: log_probs.expand(
                [n, self.config.stoch as i64, self.config.classes as i64],
                false,
            ),
        }
    }

    /// The GRU of the reference: one LayerNorm'd linear map of `[deter, x]` to the reset,
    /// candidate and update gates; the update gate is biased toward keeping the state.
    fn gru(&self, x: &Tensor, deter: &Tensor) -> Tensor {
        let gates = self.gru.forward(&Tensor::cat(&[deter, x], -1)).chunk(3, -1);
        let reset = gates[0].sigmoid();
        let candidate = (reset * &gates[1]).tanh();
        let update = (&gates[2] - 1.0).sigmoid();
        &update * candidate + (1.0 - &update) * deter
    }

    /// `img_in` and the GRU, given the action's share of `img_in` already projected.
    fn deter_step(&self, prev_stoch: &Tensor, prev_deter: &Tensor, action_part: &Tensor) -> Tensor {
        let pre = self.img_in.project(prev_stoch, 0, self.stoch_size()) + action_part;
        self.gru(&self.img_in.finish(&pre), prev_deter)
    }

    fn action_part(&self, action: &Tensor) -> Tensor {
        self.img_in.project(
            &self.clip_action(action),
            self.stoch_size(),
            self.action_size,
        )
    }

    fn prior_log_probs(&self, deter: &Tensor) -> Tensor {
        self.log_probs(&self.img_stats.forward(&self.img_out.forward(deter)))
    }

    /// Features `[.., F]` of states given by their `deter` alone (a Director goal): `deter`
    /// with the prior's mode as `stoch`, for the heads that read features.
    pub fn prior_mode_feat(&self, deter: &Tensor) -> Tensor {
        let stoch = mode(&self.prior_log_probs(deter)).flatten(-2, -1);
        Tensor::cat(&[deter, &stoch], -1)
    }

    /// One prior step from `prev` under `action` (`[N, A]`), sampling with `uniform`
    /// (`noise_shape(N)`).
    pub fn img_step(&self, prev: &Latent, action: &Tensor, uniform: &Tensor) -> Latent {
        self.img_step_with(prev, action, |log_probs| {
            sample_straight_through(log_probs, uniform)
        })
    }

    /// One prior step from `prev` under `action` (`[N, A]`) taking the prior's mode as the
    /// stochastic state: a deterministic open-loop prediction, which draws no noise.
    pub fn img_step_mode(&self, prev: &Latent, action: &Tensor) -> Latent {
        self.img_step_with(prev, action, mode)
    }

    /// One prior step whose stochastic state `pick` chooses from the prior's log-probs.
    fn img_step_with(
        &self,
        prev: &Latent,
        action: &Tensor,
        pick: impl FnOnce(&Tensor) -> Tensor,
    ) -> Latent {
        let deter = self.deter_step(&prev.stoch, &prev.deter, &self.action_part(action));
        let log_probs = self.prior_log_probs(&deter);
        let stoch = pick(&log_probs).flatten(-2, -1);
        Latent {
            deter,
            stoch,
            log_probs,
        }
    }

    /// Replaces the state of sequences where `is_first` (`[N]`, 0/1 floats) by the initial
    /// state, and zeroes their previous action.
    fn reset(
        &self,
        deter: &Tensor,
        stoch: &Tensor,
        action: &Tensor,
        is_first: &Tensor,
    ) -> (Tensor, Tensor, Tensor) {
        let n = is_first.size()[0];
        let first = is_first.unsqueeze(-1);
        let keep = 1.0 - &first;
        let initial = self.initial(n);
        let deter = deter * &keep + &initial.deter * &first;
        let stoch = stoch * &keep + &initial.stoch * &first;
        (deter, stoch, action * keep)
    }

    fn posterior(&self, deter: &Tensor, embed_part: &Tensor, uniform: &Tensor) -> (Tensor, Tensor) {
        let pre = self.obs_out.project(deter, 0, self.deter_size()) + embed_part;
        let log_probs = self.log_probs(&self.obs_stats.forward(&self.obs_out.finish(&pre)));
        let stoch = sample_straight_through(&log_probs, uniform).flatten(-2, -1);
        (stoch, log_probs)
    }

    fn embed_part(&self, embed: &Tensor) -> Tensor {
        let e = embed
            .size()
            .last()
            .copied()
            .expect("embed has a feature axis");
        self.obs_out.project(embed, self.deter_size(), e)
    }

    /// One posterior step for acting: the previous `deter` and `stoch` (`[N, ..]`), the action
    /// that led here (`[N, A]`), this step's `embed` (`[N, E]`) and `is_first` (`[N]`).
    pub fn obs_step(
        &self,
        deter: &Tensor,
        stoch: &Tensor,
        action: &Tensor,
        embed: &Tensor,
        is_first: &Tensor,
        uniform: &Tensor,
    ) -> Latent {
        let (deter, stoch, action) = self.reset(deter, stoch, action, is_first);
        let deter = self.deter_step(&stoch, &deter, &self.action_part(&action));
        let (stoch, log_probs) = self.posterior(&deter, &self.embed_part(embed), uniform);
        Latent {
            deter,
            stoch,
            log_probs,
        }
    }

    /// Posterior over sequences: `embed [B, T, E]`, `action [B, T, A]` (the action that led
    /// to each step), `is_first [B, T]`, from `start` (`[B, ..]`, the initial state when
    /// `None`), sampling with `uniform [T, B, S]`. `starts` (`[T]`: whether any sequence has
    /// `is_first` at step t), when the caller has it on the host, saves reading `is_first`
    /// back from the device. Returns the posterior `[B, T, ..]` and the prior
    /// log-probabilities `[B, T, S, C]`.
    pub fn observe(
        &self,
        embed: &Tensor,
        action: &Tensor,
        is_first: &Tensor,
        starts: Option<&[bool]>,
        start: Option<&Latent>,
        uniform: &Tensor,
    ) -> (Latent, Tensor) {
        let size = embed.size();
        let (b, t) = (size[0], size[1]);
        let initial = self.initial(b);
        let mut state = match start {
            Some(s) => s,
            None => &initial,
        }
        .shallow_clone();
        let embed_part = self.embed_part(embed);
        let first = is_first.unsqueeze(-1);
        let keep = 1.0 - &first;
        let action_part = self.action_part(action) * &keep;
        // Steps where no sequence starts skip the reset arithmetic (without `starts`, one
        // host read per call).
        let starts: Vec<bool> = match starts {
            Some(starts) => {
                assert_eq!(
                    starts.len() as i64,
                    t,
                    "observe: starts has one flag per step"
                );
                starts.to_vec()
            }
            None => {
                let sums = is_first
                    .sum_dim_intlist(0, false, Kind::Float)
                    .to_device(Device::Cpu);
                Vec::<f32>::try_from(sums)
                    .expect("is_first is a float tensor")
                    .into_iter()
                    .map(|n| n > 0.0)
                    .collect()
            }
        };
        let (mut deters, mut stochs, mut log_probs) = (Vec::new(), Vec::new(), Vec::new());
        for step in 0..t {
            let (prev_deter, prev_stoch) = if starts[step as usize] {
                let (f, k) = (first.select(1, step), keep.select(1, step));
                (
                    &state.deter * &k + &initial.deter * &f,
                    &state.stoch * &k + &initial.stoch * &f,
                )
            } else {
                (state.deter.shallow_clone(), state.stoch.shallow_clone())
            };
            let deter = self.deter_step(&prev_stoch, &prev_deter, &action_part.select(1, step));
            let (stoch, lp) =
                self.posterior(&deter, &embed_part.select(1, step), &uniform.get(step));
            deters.push(deter.shallow_clone());
            stochs.push(stoch.shallow_clone());
            log_probs.push(lp.shallow_clone());
            state = Latent {
                deter,
                stoch,
                log_probs: lp,
            };
        }
        let post = Latent {
            deter: Tensor::stack(&deters, 1),
            stoch: Tensor::stack(&stochs, 1),
            log_probs: Tensor::stack(&log_probs, 1),
        };
        let prior = self.prior_log_probs(&post.deter);
        (post, prior)
    }
}
