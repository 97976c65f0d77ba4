//! The DreamerV3 world model shared by both agents, with its three verbs:
//! `observe` (posterior over sequences), `imagine` (prior rollout under a policy) and `loss`.
//!
//! Encoder: CNN on the image (+ MLP on symlog'd proprio) (+ `symlog(reward)` tiled, under
//! task conditioning: the posterior sees the reward, the prior never does). Heads on
//! `[deter, stoch]`: CNN image decoder (MSE summed over pixels), MLP proprio decoder (symlog
//! MSE), two-hot symlog reward head (zero-initialised output), continue head (Bernoulli).
//! Loss per step: `image + proprio + reward + cont + 0.5 dyn + 0.1 rep` (scales configurable).

use tch::{Kind, Reduction, Tensor};

use crate::batch::{BatchTensors, IMAGE_CHANNELS, IMAGE_SIZE};
use crate::categorical::{classes_used, entropy, kl_balance};
use crate::config::{AgentConfig, TaskConditioning};
use crate::metrics::ScalarLog;
use crate::nets::{ConvDecoder, ConvEncoder, Dense, Mlp, Post, SharedTail};
use crate::noise::Noise;
use crate::params::{Init, ParamSet, WeightInit};
use crate::rssm::{Latent, Rssm};
use crate::twohot::{symlog, TwoHot};

/// An MLP followed by an output layer.
pub struct Head {
    mlp: Mlp,
    out: Dense,
}

impl Head {
    pub fn new(
        init: &mut Init,
        inputs: i64,
        layers: usize,
        units: usize,
        outputs: i64,
        out_init: WeightInit,
    ) -> Head {
        let mlp = Mlp::new(init, inputs, layers, units as i64);
        let hidden = mlp.outputs(inputs);
        let out = Dense::new(init, "out", hidden, outputs, Post::Linear, out_init, 1.0);
        Head { mlp, out }
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        self.out.forward(&self.mlp.forward(x))
    }

    /// See `Mlp::share_tail`.
    pub fn share_tail(&self, tail: &Tensor, start: i64) -> SharedTail {
        self.mlp.share_tail(tail, start)
    }

    /// `forward(cat([head, tail], -1))` with a shared tail (`Mlp::forward_shared`).
    pub fn forward_shared(&self, head: &Tensor, tail: &SharedTail) -> Tensor {
        self.out.forward(&self.mlp.forward_shared(head, tail))
    }
}

/// An imagined rollout of `H + 1` states (the start and H prior steps), time-major.
pub struct Trajectory {
    /// `[H+1, N, D + S*C]`: `[deter, stoch]` of every state.
    pub feat: Tensor,
    deter_size: i64,
    /// `[H+1, N, A]`: the action taken in each state.
    pub action: Tensor,
    /// `[H+1, N]`: 1 - terminal of the start, then the continue head's mode.
    pub cont: Tensor,
    /// `[H+1, N]`: `cumprod(discount * cont) / discount`, the weight of each state's loss.
    pub weight: Tensor,
}

impl Trajectory {
    /// `[H+1, N, D]` (a view of `feat`).
    pub fn deter(&self) -> Tensor {
        self.feat.narrow(-1, 0, self.deter_size)
    }

    /// `[H+1, N, S*C]` (a view of `feat`).
    pub fn stoch(&self) -> Tensor {
        let f = self.feat.size()[2];
        self.feat.narrow(-1, self.deter_size, f - self.deter_size)
    }
}

/// What `WorldModel::loss` returns.
pub struct WorldModelLoss {
    /// Scalar: the mean over steps of the weighted sum of the terms.
    pub loss: Tensor,
    /// Means of every term (`image_loss`, `reward_loss`, ...), read at the end of the update.
    pub metrics: ScalarLog,
    /// Posterior states `[B, T, ..]` (with gradient).
    pub post: Latent,
}

/// u8 images as floats in [-0.5, 0.5] (`x / 255 - 0.5`), the encoder's input range; one
/// allocation, converted in place.
pub fn centred_image(image: &Tensor) -> Tensor {
    let mut x = image.to_kind(Kind::Float);
    x *= 1.0 / 255.0;
    x -= 0.5;
    x
}

pub struct WorldModel {
    config: AgentConfig,
    encoder: ConvEncoder,
    proprio_encoder: Option<Mlp>,
    pub rssm: Rssm,
    image_decoder: ConvDecoder,
    proprio_decoder: Option<Head>,
    reward_head: Head,
    cont_head: Head,
    reward_bins: TwoHot,
    /// All trainable tensors of the world model (the `wm` component).
    pub params: ParamSet,
}

impl WorldModel {
    pub fn new(config: &AgentConfig, noise: &mut Noise) -> WorldModel {
        crate::host::tune_allocator();
        let device = config
            .tch_device()
            .expect("device checked by AgentConfig::validate");
        let mut params = ParamSet::default();
        let mut init = Init::new(&mut params, noise, device);
        let (enc, dec) = (&config.encoder, &config.decoder);
        let p = config.proprio_size as i64;
        let a = config.action_size as i64;
        let encoder = ConvEncoder::new(
            &mut init.sub("enc"),
            IMAGE_SIZE,
            IMAGE_CHANNELS as i64,
            enc.cnn_depth as i64,
        );
        let proprio_encoder = (p > 0).then(|| {
            Mlp::new(
                &mut init.sub("enc_proprio"),
                p,
                enc.mlp_layers,
                enc.mlp_units as i64,
            )
        });
        let mut embed_size = encoder.outputs();
        if let Some(mlp) = &proprio_encoder {
            embed_size += mlp.outputs(p);
        }
        if config.task_conditioning == TaskConditioning::Reward {
            embed_size += enc.reward_repeats as i64;
        }
        let rssm = Rssm::new(&mut init.sub("rssm"), &config.rssm, a, embed_size);
        let feat = rssm.feat_size();
        let image_decoder = ConvDecoder::new(
            &mut init.sub("dec"),
            feat,
            IMAGE_SIZE,
            IMAGE_CHANNELS as i64,
            dec.cnn_depth as i64,
        );
        let proprio_decoder = (p > 0).then(|| {
            Head::new(
                &mut init.sub("dec_proprio"),
                feat,
                dec.mlp_layers,
                dec.mlp_units,
                p,
                WeightInit::Uniform,
            )
        });
        let rh = &config.reward_head;
        let reward_head = Head::new(
            &mut init.sub("reward"),
            feat,
            rh.layers,
            rh.units,
            rh.bins as i64,
            WeightInit::Zeros,
        );
        let ch = &config.cont_head;
        let cont_head = Head::new(
            &mut init.sub("cont"),
            feat,
            ch.layers,
            ch.units,
            1,
            WeightInit::Uniform,
        );
        WorldModel {
            config: config.clone(),
            encoder,
            proprio_encoder,
            rssm,
            image_decoder,
            proprio_decoder,
            reward_head,
            cont_head,
            reward_bins: TwoHot::new(rh.bins, device),
            params,
        }
    }

    /// The embedding `[.., E]` of images `[.., H, W, C]` (u8), proprio `[.., P]` and the
    /// reward received on arriving `[..]` (used only under task conditioning).
    pub fn embed(&self, image: &Tensor, proprio: &Tensor, reward: &Tensor) -> Tensor {
        self.embed_centred(&centred_image(image), proprio, reward)
    }

    /// `embed` of images already converted by `centred_image`.
    fn embed_centred(&self, image: &Tensor, proprio: &Tensor, reward: &Tensor) -> Tensor {
        let lead: Vec<i64> = reward.size();
        let image = image.flatten(0, lead.len() as i64 - 1);
        let mut parts = vec![self.encoder.forward(&image)];
        if let Some(mlp) = &self.proprio_encoder {
            parts.push(mlp.forward(&symlog(&proprio.flatten(0, lead.len() as i64 - 1))));
        }
        if self.config.task_conditioning == TaskConditioning::Reward {
            let repeats = self.config.encoder.reward_repeats as i64;
            let r = symlog(&reward.flatten(0, -1)).unsqueeze(-1);
            parts.push(r.expand([-1, repeats], false));
        }
        let embed = Tensor::cat(&parts, -1);
        let mut shape = lead;
        shape.push(embed.size()[1]);
        embed.view(shape.as_slice())
    }

    /// Posterior states over sequences and the prior log-probabilities; see `Rssm::observe`
    /// (`starts`: the host's per-step "any sequence starts here" flags, if known).
    /// `action [B, T, A]` is the action that led to each step.
    pub fn observe(
        &self,
        embed: &Tensor,
        action: &Tensor,
        is_first: &Tensor,
        starts: Option<&[bool]>,
        start: Option<&Latent>,
        noise: &mut Noise,
    ) -> (Latent, Tensor) {
        let size = embed.size();
        let uniform = noise.uniform(
            &[size[1], size[0], self.config.rssm.stoch as i64],
            embed.device(),
        );
        self.rssm
            .observe(embed, action, is_first, starts, start, &uniform)
    }

    /// Rolls the prior forward `horizon` steps from `start` (`[N, ..]`, e.g. detached
    /// posterior states), taking in every state the action `policy` returns (`[N, A]`, with
    /// gradient if the caller wants to backpropagate through the dynamics); `policy` is
    /// given the state and its `feat()`, built once per step and also stacked into the
    /// trajectory. `start_cont`
    /// (`[N]`) is 1 - terminal of the start states; later continue flags are the continue
    /// head's mode, and the weights `cumprod(discount * cont) / discount`.
    pub fn imagine(
        &self,
        policy: &mut dyn FnMut(&Latent, &Tensor) -> Tensor,
        start: &Latent,
        start_cont: &Tensor,
        horizon: usize,
        discount: f64,
        noise: &mut Noise,
    ) -> Trajectory {
        let n = start.deter.size()[0];
        let uniform = noise.uniform(
            &[horizon as i64, n, self.config.rssm.stoch as i64],
            start.deter.device(),
        );
        let start_feat = start.feat();
        let mut actions = vec![policy(start, &start_feat)];
        let mut feats = vec![start_feat];
        let mut state = Latent {
            deter: start.deter.shallow_clone(),
            stoch: start.stoch.shallow_clone(),
            log_probs: start.log_probs.shallow_clone(),
        };
        for h in 0..horizon {
            state = self
                .rssm
                .img_step(&state, &actions[h], &uniform.get(h as i64));
            let feat = state.feat();
            actions.push(policy(&state, &feat));
            feats.push(feat);
        }
        let feat = Tensor::stack(&feats, 0);
        let action = Tensor::stack(&actions, 0);
        let later_cont = self
            .cont_logit(&feat.narrow(0, 1, horizon as i64))
            .gt(0.0)
            .to_kind(Kind::Float)
            .detach();
        let cont = Tensor::cat(&[&start_cont.unsqueeze(0), &later_cont], 0);
        let weight = ((cont.detach() * discount).cumprod(0, Kind::Float) / discount).detach();
        Trajectory {
            feat,
            deter_size: self.rssm.deter_size(),
            action,
            cont,
            weight,
        }
    }

    /// The reward head's prediction (two-hot mean) for features `[.., F]`.
    pub fn reward(&self, feat: &Tensor) -> Tensor {
        self.reward_bins.decode(&self.reward_head.forward(feat))
    }

    /// The continue head's logit for features `[.., F]`.
    pub fn cont_logit(&self, feat: &Tensor) -> Tensor {
        self.cont_head.forward(feat).squeeze_dim(-1)
    }

    /// Decoded image means `[.., H, W, C]` in about [0, 1] for features `[.., F]`.
    pub fn decode_image(&self, feat: &Tensor) -> Tensor {
        self.decode_centred(feat) + 0.5
    }

    /// `decode_image` - 0.5, in the range of `centred_image`.
    fn decode_centred(&self, feat: &Tensor) -> Tensor {
        let lead = &feat.size()[..feat.dim() - 1];
        let image = self
            .image_decoder
            .forward_centred(&feat.flatten(0, lead.len() as i64 - 1));
        let mut shape = lead.to_vec();
        shape.extend([IMAGE_SIZE as i64, IMAGE_SIZE as i64, IMAGE_CHANNELS as i64]);
        image.view(shape.as_slice())
    }

    /// The world-model loss of a batch: terms per step `[B, T]`, weighted and averaged.
    pub fn loss(&self, batch: &BatchTensors, noise: &mut Noise) -> WorldModelLoss {
        let scales = &self.config.loss_scales;
        // One float copy of the images serves the encoder and the image loss (whose target
        // and prediction are both shifted by -0.5).
        let image = centred_image(&batch.image);
        let embed = self.embed_centred(&image, &batch.proprio, &batch.reward);
        // Every sequence starts from the initial state, so its first step is a start (as the
        // reference's replay marks it): a sequence sampled mid-episode does not feed its
        // first action into a state that never saw the steps before.
        let is_first = batch.is_first.copy();
        let _ = is_first.narrow(1, 0, 1).fill_(1.0);
        let mut starts = batch.starts.clone();
        if let Some(first) = starts.first_mut() {
            *first = true;
        }
        let (post, prior) =
            self.observe(&embed, &batch.action, &is_first, Some(&starts), None, noise);
        let feat = post.feat();
        let mut metrics = ScalarLog::default();

        let image_loss = (self.decode_centred(&feat) - &image)
            .square()
            .sum_dim_intlist([-3, -2, -1].as_slice(), false, Kind::Float);
        let mut loss = &image_loss * scales.image;
        metrics.mean("image_loss", &image_loss);
        if let Some(head) = &self.proprio_decoder {
            let proprio_loss = (head.forward(&feat) - symlog(&batch.proprio))
                .square()
                .sum_dim_intlist(-1, false, Kind::Float);
            loss += &proprio_loss * scales.proprio;
            metrics.mean("proprio_loss", &proprio_loss);
        }
        let reward_loss = self
            .reward_bins
            .loss(&self.reward_head.forward(&feat), &batch.reward);
        let cont_target = 1.0 - &batch.is_terminal;
        let cont_loss = self
            .cont_logit(&feat)
            .binary_cross_entropy_with_logits::<Tensor>(&cont_target, None, None, Reduction::None);
        let (dyn_loss, rep_loss) = kl_balance(&post.log_probs, &prior, self.config.kl.free_nats);
        loss = loss
            + &reward_loss * scales.reward
            + &cont_loss * scales.cont
            + &dyn_loss * scales.dynamics
            + &rep_loss * scales.representation;
        let loss = loss.mean(Kind::Float);
        metrics.mean("reward_loss", &reward_loss);
        metrics.mean("cont_loss", &cont_loss);
        metrics.mean("dyn_loss", &dyn_loss);
        metrics.mean("rep_loss", &rep_loss);
        metrics.mean("model_loss", &loss);
        metrics.mean("prior_entropy", &entropy(&prior));
        metrics.mean("post_entropy", &entropy(&post.log_probs));
        metrics.mean("post_classes_used", &classes_used(&post.log_probs));
        tch::no_grad(|| self.openloop_metrics(&post, batch, &mut metrics));
        WorldModelLoss {
            loss,
            metrics,
            post,
        }
    }
}

/// The step of each batch sequence the open-loop prediction starts from: late enough that
/// the posterior there has seen a few frames (the velocity of an inertial body is not in one
/// frame), early enough to leave most of a 16-step sequence to predict.
pub const OPENLOOP_START: i64 = 4;

/// Weighted Pearson correlation of `x` and `y` (same shape) under 0/1 weights `w`; 0 where
/// either has no spread.
fn weighted_corr(x: &Tensor, y: &Tensor, w: &Tensor) -> Tensor {
    let n = w.sum(Kind::Float).clamp_min(1.0);
    let mx = (x * w).sum(Kind::Float) / &n;
    let my = (y * w).sum(Kind::Float) / &n;
    let (dx, dy) = ((x - mx) * w, (y - my) * w);
    let cov = (&dx * &dy).sum(Kind::Float);
    let var = (dx.square().sum(Kind::Float) * dy.square().sum(Kind::Float)).sqrt();
    cov / (var + 1e-12)
}

impl WorldModel {
    /// Open-loop reward prediction, the test of whether the model knows how the reward
    /// changes under actions. Under task conditioning the posterior at step t has seen the
    /// reward r_t as an input, so the reward head on posterior states can copy it; the prior
    /// (what imagination runs on) cannot. From the posterior at `OPENLOOP_START` of each
    /// sequence, the prior's mode is rolled forward under the batch's own actions to the end
    /// of the sequence, and the reward head's prediction there is set against the true
    /// reward (steps after an episode start inside the window are left out):
    /// - `openloop_reward_corr`: correlation of prediction and truth;
    /// - `openloop_change_corr`: correlation of the predicted and the true change of the
    ///   reward since the start step (a model that only holds the last reward scores 0);
    /// - `openloop_reward_mae` against `persist_reward_mae`, the error of predicting that
    ///   the reward stays what it was at the start step.
    ///
    /// Nothing is logged for sequences shorter than `OPENLOOP_START + 3` steps.
    fn openloop_metrics(&self, post: &Latent, batch: &BatchTensors, metrics: &mut ScalarLog) {
        let t = batch.reward.size()[1];
        let s0 = OPENLOOP_START;
        let k = t - 1 - s0;
        if k < 2 {
            return;
        }
        let mut state = Latent {
            deter: post.deter.select(1, s0),
            stoch: post.stoch.select(1, s0),
            log_probs: post.log_probs.select(1, s0),
        };
        let mut feats = Vec::with_capacity(k as usize);
        for step in (s0 + 1)..t {
            state = self
                .rssm
                .img_step_mode(&state, &batch.action.select(1, step));
            feats.push(state.feat());
        }
        let pred = self.reward(&Tensor::stack(&feats, 1)); // [B, k]
        let truth = batch.reward.narrow(1, s0 + 1, k);
        let base = batch.reward.narrow(1, s0, 1);
        // A step counts while no episode has started after the start step.
        let valid = batch
            .is_first
            .narrow(1, s0 + 1, k)
            .cumsum(1, Kind::Float)
            .eq(0.0)
            .to_kind(Kind::Float);
        let n = valid.sum(Kind::Float).clamp_min(1.0);
        metrics.mean(
            "openloop_reward_corr",
            &weighted_corr(&pred, &truth, &valid),
        );
        metrics.mean(
            "openloop_change_corr",
            &weighted_corr(&(&pred - &base), &(&truth - &base), &valid),
        );
        metrics.mean(
            "openloop_reward_mae",
            &(((&pred - &truth).abs() * &valid).sum(Kind::Float) / &n),
        );
        metrics.mean(
            "persist_reward_mae",
            &(((&truth - &base).abs() * &valid).sum(Kind::Float) / &n),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::batch::Batch;
    use tch::Device;

    fn model(overrides: &[&str]) -> (AgentConfig, WorldModel) {
        let mut all = vec!["action_size=2"];
        all.extend_from_slice(overrides);
        let config = AgentConfig::preset("tiny", &all).unwrap();
        let wm = WorldModel::new(&config, &mut Noise::for_init(0));
        (config, wm)
    }

    #[test]
    fn observe_and_loss_have_the_documented_shapes() {
        let (config, wm) = model(&["proprio_size=3"]);
        let batch = Batch::zeros(2, 5, 3, 2).to_tensors(Device::Cpu);
        let out = wm.loss(&batch, &mut Noise::for_update(0, 0));
        assert_eq!(out.loss.size(), Vec::<i64>::new());
        assert_eq!(out.post.deter.size(), [2, 5, config.rssm.deter as i64]);
        assert_eq!(out.post.stoch.size(), [2, 5, 64]);
        assert_eq!(out.post.log_probs.size(), [2, 5, 8, 8]);
        let mut metrics = Default::default();
        out.metrics.write_into(&mut metrics);
        for key in [
            "image_loss",
            "proprio_loss",
            "reward_loss",
            "cont_loss",
            "dyn_loss",
            "rep_loss",
            "model_loss",
        ] {
            assert!(
                metrics.get(key).is_some_and(|v: &f64| v.is_finite()),
                "{key}: {metrics:?}"
            );
        }
        // The reward head starts at zero output: two-hot loss of reward 0 is -ln(1/255)... of
        // a uniform distribution over bins.
        assert!((metrics["reward_loss"] - (255f64).ln()).abs() < 1e-3);
        // Free nats: both KL terms are at least 1.
        assert!(metrics["dyn_loss"] >= 1.0 && metrics["rep_loss"] >= 1.0);
    }

    #[test]
    fn openloop_metrics_score_the_prior_against_the_reward_and_skip_new_episodes() {
        // T = 10: the prediction starts from the posterior at step 4 and covers steps 5-9.
        // Sequence 0 has r_t = t; sequence 1 has r_t = -2t and a new episode at step 7, so
        // only its steps 5 and 6 count.
        let (_, wm) = model(&[]);
        let mut batch = Batch::zeros(2, 10, 0, 2);
        for t in 0..10 {
            batch.reward[t] = t as f32;
            batch.reward[10 + t] = -2.0 * t as f32;
        }
        batch.is_first[10 + 7] = 1;
        let out = wm.loss(&batch.to_tensors(Device::Cpu), &mut Noise::for_update(0, 0));
        let mut m = Default::default();
        out.metrics.write_into(&mut m);
        // Persistence: sequence 0 is off by 1..5, sequence 1 by 2 and 4: 21 over 7 steps.
        assert!((m["persist_reward_mae"] - 3.0).abs() < 1e-5, "{m:?}");
        // The untrained reward head predicts 0 everywhere: |truth| is 5+..+9 and 10+12.
        assert!(
            (m["openloop_reward_mae"] - 57.0 / 7.0).abs() < 1e-3,
            "{m:?}"
        );
        // A constant prediction has no spread, so no correlation with anything.
        assert!(m["openloop_reward_corr"].abs() < 1e-3, "{m:?}");
        // Its predicted change (0 - r_4) is a constant within each sequence, -4 and +8: the
        // true changes rise in sequence 0 and fall in sequence 1, so the correlation is
        // negative but not -1.
        let change = m["openloop_change_corr"];
        assert!(change < 0.0 && change > -1.0, "{m:?}");
        // Too short a sequence to predict anything: nothing logged.
        let short = wm.loss(
            &Batch::zeros(2, 6, 0, 2).to_tensors(Device::Cpu),
            &mut Noise::for_update(0, 0),
        );
        let mut m = Default::default();
        short.metrics.write_into(&mut m);
        assert!(!m.contains_key("openloop_reward_corr") && m.contains_key("reward_loss"));
    }

    #[test]
    fn imagine_rolls_out_horizon_plus_one_states_with_weights() {
        let (_, wm) = model(&[]);
        let batch = Batch::zeros(2, 3, 0, 2).to_tensors(Device::Cpu);
        let mut noise = Noise::for_update(0, 0);
        let post = wm.loss(&batch, &mut noise).post.flatten_batch().detach();
        let mut calls = 0;
        let mut policy = |s: &Latent, _feat: &Tensor| {
            calls += 1;
            Tensor::zeros([s.deter.size()[0], 2], (Kind::Float, Device::Cpu))
        };
        let start_cont = Tensor::ones([6], (Kind::Float, Device::Cpu));
        let traj = wm.imagine(&mut policy, &post, &start_cont, 4, 0.9, &mut noise);
        assert_eq!(calls, 5);
        assert_eq!(traj.feat.size(), [5, 6, 64 + 64]);
        assert_eq!(traj.deter().size(), [5, 6, 64]);
        assert_eq!(traj.stoch().size(), [5, 6, 64]);
        assert_eq!(traj.action.size(), [5, 6, 2]);
        // weight[0] = cont[0] = 1; weight[t] = prod cont[1..=t] * 0.9^t.
        let w = traj.weight.get(0);
        assert!((w - 1.0).abs().max().double_value(&[]) < 1e-6);
        let expected = (traj
            .cont
            .narrow(0, 1, 2)
            .prod_dim_int(0, false, Kind::Float))
            * 0.81;
        assert!(
            (traj.weight.get(2) - expected)
                .abs()
                .max()
                .double_value(&[])
                < 1e-6
        );
    }

    #[test]
    fn task_conditioning_feeds_the_reward_to_the_posterior_only() {
        let (_, wm) = model(&[]);
        let mut batch = Batch::zeros(1, 2, 0, 2);
        let base = wm.embed(
            &batch.to_tensors(Device::Cpu).image,
            &batch.to_tensors(Device::Cpu).proprio,
            &batch.to_tensors(Device::Cpu).reward,
        );
        batch.reward = vec![0.0, 3.0];
        let t = batch.to_tensors(Device::Cpu);
        let embed = wm.embed(&t.image, &t.proprio, &t.reward);
        let diff = (&embed - &base)
            .abs()
            .sum_dim_intlist(-1, false, Kind::Float);
        assert_eq!(diff.double_value(&[0, 0]), 0.0);
        // symlog(3) tiled 32 times.
        assert!((diff.double_value(&[0, 1]) - 32.0 * (4f64).ln()).abs() < 1e-3);
        let (_, wm_none) = model(&["task_conditioning=\"none\""]);
        let e_none = wm_none.embed(&t.image, &t.proprio, &t.reward);
        assert_eq!(embed.size()[2] - e_none.size()[2], 32);
    }

    #[test]
    fn a_sequence_sampled_mid_episode_starts_like_an_episode_start() {
        // The loss starts every sequence from the initial state, so the first action of a
        // sequence that starts mid-episode (is_first = 0) is dropped as at an episode start,
        // and the caller's is_first is left as it was.
        let (_, wm) = model(&[]);
        let mut batch = Batch::zeros(1, 3, 0, 2);
        batch
            .image
            .iter_mut()
            .enumerate()
            .for_each(|(i, p)| *p = (i % 253) as u8);
        let loss_of = |batch: &Batch| {
            let t = batch.to_tensors(Device::Cpu);
            let out = wm.loss(&t, &mut Noise::for_update(0, 0));
            (out.loss.double_value(&[]), t.is_first)
        };
        let (at_start, _) = loss_of(&batch);
        batch.is_first[0] = 0;
        batch.action[0] = 0.9;
        batch.action[1] = -0.4;
        let (mid_episode, is_first) = loss_of(&batch);
        assert_eq!(at_start, mid_episode);
        assert_eq!(is_first.double_value(&[0, 0]), 0.0);
        // A later action still counts.
        batch.action[2] = 0.9;
        assert_ne!(loss_of(&batch).0, at_start);
    }

    #[test]
    fn split_observe_loop_equals_stepwise_obs_step() {
        let (_, wm) = model(&[]);
        let mut batch = Batch::zeros(2, 4, 0, 2);
        for (i, a) in batch.action.iter_mut().enumerate() {
            *a = ((i as f32) * 0.37).sin() * 1.5;
        }
        batch.is_first[2] = 1;
        batch
            .image
            .iter_mut()
            .enumerate()
            .for_each(|(i, p)| *p = (i % 251) as u8);
        let t = batch.to_tensors(Device::Cpu);
        let embed = wm.embed(&t.image, &t.proprio, &t.reward);
        let uniform = Noise::for_update(0, 0).uniform(&[4, 2, 8], Device::Cpu);
        let (post, _) = wm
            .rssm
            .observe(&embed, &t.action, &t.is_first, None, None, &uniform);
        let mut state = wm.rssm.initial(2);
        for step in 0..4 {
            state = wm.rssm.obs_step(
                &state.deter,
                &state.stoch,
                &t.action.select(1, step),
                &embed.select(1, step),
                &t.is_first.select(1, step),
                &uniform.get(step),
            );
            let diff = (&state.deter - post.deter.select(1, step))
                .abs()
                .max()
                .double_value(&[]);
            assert!(diff < 1e-5, "step {step}: {diff}");
            let diff = (&state.stoch - post.stoch.select(1, step))
                .abs()
                .max()
                .double_value(&[]);
            assert!(diff < 1e-5, "step {step}: stoch {diff}");
        }
    }
}
