//! The flat actor-critic of DreamerV3, trained in imagination (reference `agent.py:
//! ImagActorCritic`, `VFunction`; `configs.yaml`: `actor_grad_cont: backprop`).
//!
//! - Actor: `a ~ Normal(tanh(mean), std)`, `std = (max - min) sigmoid(raw + 2) + min`, on
//!   `sg([deter, stoch])`. Continuous actions learn by backpropagating the normalised
//!   lambda-returns through the (reparameterised) actions and the world model's dynamics:
//!   `loss = -(R - V) / max(1, P95 - P5) - eta H[pi]`, weighted by the continue weights.
//! - Critic: two-hot symlog value on imagined states, regressed on the lambda-returns,
//!   plus a regulariser toward the mean of its slow EMA copy.

use tch::{Kind, Tensor};

use crate::config::{ActorConfig, AgentConfig, CriticConfig, ImaginationConfig};
use crate::metrics::ScalarLog;
use crate::nets::{Dense, Mlp, Post, SharedTail};
use crate::noise::Noise;
use crate::optim::Adam;
use crate::params::{Init, ParamSet, WeightInit};
use crate::returns::{lambda_returns, ReturnNorm};
use crate::rssm::Latent;
use crate::twohot::TwoHot;
use crate::world_model::{Head, WorldModel};

/// `0.5 ln(2 pi e)`: the entropy of a unit normal.
const UNIT_NORMAL_ENTROPY: f64 = 1.418_938_533_204_672_7;

/// The policy: features -> bounded Gaussian over actions.
pub struct Actor {
    config: ActorConfig,
    mlp: Mlp,
    mean: Dense,
    std: Dense,
    pub params: ParamSet,
}

impl Actor {
    pub fn new(
        config: &ActorConfig,
        feat_size: i64,
        action_size: i64,
        noise: &mut Noise,
        device: tch::Device,
    ) -> Actor {
        let mut params = ParamSet::default();
        let mut init = Init::new(&mut params, noise, device);
        let mlp = Mlp::new(&mut init, feat_size, config.layers, config.units as i64);
        let hidden = mlp.outputs(feat_size);
        let mean = Dense::new(
            &mut init,
            "mean",
            hidden,
            action_size,
            Post::Linear,
            WeightInit::Uniform,
            1.0,
        );
        let std = Dense::new(
            &mut init,
            "std",
            hidden,
            action_size,
            Post::Linear,
            WeightInit::Uniform,
            1.0,
        );
        Actor {
            config: config.clone(),
            mlp,
            mean,
            std,
            params,
        }
    }

    /// `(mean, std)` of the action distribution for features `[.., F]`.
    pub fn dist(&self, feat: &Tensor) -> (Tensor, Tensor) {
        self.dist_of_hidden(&self.mlp.forward(feat))
    }

    /// See `Mlp::share_tail`: `tail` is the input from column `start` on.
    pub fn share_tail(&self, tail: &Tensor, start: i64) -> SharedTail {
        self.mlp.share_tail(tail, start)
    }

    /// `dist(cat([head, tail], -1))` with a shared tail (`Mlp::forward_shared`).
    pub fn dist_shared(&self, head: &Tensor, tail: &SharedTail) -> (Tensor, Tensor) {
        self.dist_of_hidden(&self.mlp.forward_shared(head, tail))
    }

    fn dist_of_hidden(&self, hidden: &Tensor) -> (Tensor, Tensor) {
        let (lo, hi) = (self.config.min_std, self.config.max_std);
        let std = (self.std.forward(&hidden) + 2.0).sigmoid() * (hi - lo) + lo;
        (self.mean.forward(&hidden).tanh(), std)
    }

    /// Entropy of the diagonal Gaussian, summed over action dimensions.
    pub fn entropy(std: &Tensor) -> Tensor {
        (std.log() + UNIT_NORMAL_ENTROPY).sum_dim_intlist(-1, false, Kind::Float)
    }
}

/// A two-hot value function on features.
pub struct Critic {
    head: Head,
    pub bins: TwoHot,
    pub params: ParamSet,
}

impl Critic {
    pub fn new(
        config: &CriticConfig,
        feat_size: i64,
        noise: &mut Noise,
        device: tch::Device,
    ) -> Critic {
        let mut params = ParamSet::default();
        let mut init = Init::new(&mut params, noise, device);
        let head = Head::new(
            &mut init,
            feat_size,
            config.layers,
            config.units,
            config.bins as i64,
            WeightInit::Zeros,
        );
        Critic {
            head,
            bins: TwoHot::new(config.bins, device),
            params,
        }
    }

    pub fn logits(&self, feat: &Tensor) -> Tensor {
        self.head.forward(feat)
    }

    pub fn value(&self, feat: &Tensor) -> Tensor {
        self.bins.decode(&self.logits(feat))
    }

    /// See `Mlp::share_tail`: `tail` is the input from column `start` on.
    pub fn share_tail(&self, tail: &Tensor, start: i64) -> SharedTail {
        self.head.share_tail(tail, start)
    }

    /// `logits(cat([head, tail], -1))` with a shared tail (`Mlp::forward_shared`).
    pub fn logits_shared(&self, head: &Tensor, tail: &SharedTail) -> Tensor {
        self.head.forward_shared(head, tail)
    }
}

/// Actor, critic, slow critic and return normaliser of the flat agent.
pub struct ActorCritic {
    imagination: ImaginationConfig,
    critic_config: CriticConfig,
    entropy_scale: f64,
    pub actor: Actor,
    pub critic: Critic,
    /// EMA of the critic (not trained by gradients).
    pub slow_critic: Critic,
    pub return_norm: ReturnNorm,
    /// Critic updates so far (drives the slow critic's schedule).
    pub critic_updates: u64,
}

/// Which parts of the actor-critic an update trains (absent: frozen).
pub struct ActorCriticOptimizers<'a> {
    pub actor: Option<&'a mut Adam>,
    pub critic: Option<&'a mut Adam>,
}

impl ActorCritic {
    pub fn new(config: &AgentConfig, feat_size: i64, noise: &mut Noise) -> ActorCritic {
        let device = config
            .tch_device()
            .expect("device checked by AgentConfig::validate");
        let a = config.action_size as i64;
        let actor = Actor::new(&config.actor, feat_size, a, noise, device);
        let critic = Critic::new(&config.critic, feat_size, noise, device);
        let slow_critic = Critic::new(&config.critic, feat_size, noise, device);
        slow_critic.params.copy_from(&critic.params);
        for t in slow_critic.params.tensors() {
            let _ = t.shallow_clone().set_requires_grad(false);
        }
        ActorCritic {
            imagination: config.imagination.clone(),
            critic_config: config.critic.clone(),
            entropy_scale: config.actor.entropy,
            actor,
            critic,
            slow_critic,
            return_norm: ReturnNorm::new(config.return_norm.clone(), device),
            critic_updates: 0,
        }
    }

    /// The action for acting: a sample, or the mode (`tanh(mean)`) when `greedy`; clipped to
    /// [-1, 1]. `normal` is standard normal noise of the action's shape.
    pub fn act(&self, latent: &Latent, normal: &Tensor, greedy: bool) -> Tensor {
        let (mean, std) = self.actor.dist(&latent.feat());
        let action = if greedy { mean } else { mean + std * normal };
        action.clamp(-1.0, 1.0)
    }

    /// One actor and one critic update on imagined rollouts from `start` (`[N, ..]`,
    /// detached posterior states) with continue flags `start_cont` (`[N]`). Returns the
    /// gradient norms of the updates made.
    pub fn train(
        &mut self,
        wm: &WorldModel,
        start: &Latent,
        start_cont: &Tensor,
        noise: &mut Noise,
        optimizers: ActorCriticOptimizers,
        log: &mut ScalarLog,
    ) -> Vec<(&'static str, Tensor)> {
        let mut grad_norms = Vec::new();
        let horizon = self.imagination.horizon;
        let discount = self.imagination.discount;
        let n = start.deter.size()[0];
        let a = self.actor.mean.outputs();
        let device = start.deter.device();
        let normal = noise.normal(&[horizon as i64 + 1, n, a], device);
        let train_actor = optimizers.actor.is_some();
        // Without an actor update nothing needs the graph through the rollout.
        let grad_guard = (!train_actor).then(tch::no_grad_guard);

        let mut stds = Vec::with_capacity(horizon + 1);
        let actor = &self.actor;
        let mut policy = |_: &Latent, feat: &Tensor| {
            let (mean, std) = actor.dist(&feat.detach());
            let action = &mean + &std * normal.get(stds.len() as i64);
            stds.push(std);
            action
        };
        let traj = wm.imagine(&mut policy, start, start_cont, horizon, discount, noise);
        let h = horizon as i64;
        let reward = wm.reward(&traj.feat.narrow(0, 1, h));
        drop(grad_guard);
        // One critic forward serves both the returns (with the graph through the rollout,
        // for the actor) and the critic's own loss (gradients to the critic only).
        let critic_logits = self.critic.logits(&traj.feat);
        let value = self.critic.bins.decode(&critic_logits);
        let disc = traj.cont.narrow(0, 1, h) * discount;
        let ret = lambda_returns(&reward, &value, &disc, self.imagination.lambda);
        let (_, scale) = self.return_norm.update(&ret);
        let weight = traj.weight.narrow(0, 0, h);
        let entropy = Actor::entropy(&Tensor::stack(&stds[..horizon], 0));
        log.mean("imag_reward", &reward);
        log.mean("imag_return", &ret);
        log.mean("imag_value", &value);
        log.mean("return_scale", &scale);
        log.mean("imag_weight", &weight);
        log.mean("policy_entropy", &entropy);

        let train_critic = optimizers.critic.is_some();
        if let Some(opt) = optimizers.actor {
            let advantage = (&ret - value.narrow(0, 0, h)) / &scale;
            let actor_loss =
                ((-&advantage - &entropy * self.entropy_scale) * &weight).mean(Kind::Float);
            log.mean("actor_loss", &actor_loss);
            log.mean_std("advantage", &advantage);
            let step = opt.minimize(&actor_loss, train_critic);
            grad_norms.push(("actor_grad_norm", step.grad_norm));
        }

        if let Some(opt) = optimizers.critic {
            let states = traj.feat.narrow(0, 0, h).detach();
            let logits = critic_logits.narrow(0, 0, h);
            let critic_loss = critic_loss(
                &self.critic,
                &self.slow_critic,
                &logits,
                &states,
                &ret,
                &weight,
                self.critic_config.slow_regularizer,
            );
            log.mean("critic_loss", &critic_loss);
            let step = opt.minimize(&critic_loss, false);
            grad_norms.push(("critic_grad_norm", step.grad_norm));
            self.update_slow_critic();
        }
        grad_norms
    }

    /// The reference's `SlowUpdater`: a full copy on the first critic update, then
    /// `slow += fraction * (critic - slow)` every `slow_period` updates.
    fn update_slow_critic(&mut self) {
        follow_critic(
            &self.slow_critic,
            &self.critic,
            self.critic_updates,
            &self.critic_config,
        );
        self.critic_updates += 1;
    }
}

/// The critic's loss on states `[T, N, F]` (detached) with logits `logits` (`[T, N, bins]`):
/// two-hot regression on `target` (`[T, N]`, detached here) plus the regulariser toward the
/// slow critic's mean, weighted per state by `weight` (detached here) and averaged.
pub fn critic_loss(
    critic: &Critic,
    slow_critic: &Critic,
    logits: &Tensor,
    states: &Tensor,
    target: &Tensor,
    weight: &Tensor,
    slow_regularizer: f64,
) -> Tensor {
    let slow_mean = tch::no_grad(|| slow_critic.value(states));
    critic_loss_against(critic, logits, &slow_mean, target, weight, slow_regularizer)
}

/// `critic_loss` with the slow critic's values of the states already computed.
pub fn critic_loss_against(
    critic: &Critic,
    logits: &Tensor,
    slow_mean: &Tensor,
    target: &Tensor,
    weight: &Tensor,
    slow_regularizer: f64,
) -> Tensor {
    let bins = &critic.bins;
    let target = target.detach();
    let slow_mean = slow_mean.detach();
    let per_state = bins.loss(logits, &target) + bins.loss(logits, &slow_mean) * slow_regularizer;
    (per_state * weight.detach()).mean(Kind::Float)
}

/// Moves `slow` after the critic update number `updates` (0-based): a full copy on the
/// first, then `slow += fraction * (critic - slow)` every `slow_period` updates.
pub fn follow_critic(slow: &Critic, critic: &Critic, updates: u64, config: &CriticConfig) {
    if updates == 0 {
        slow.params.copy_from(&critic.params);
    } else if updates.is_multiple_of(config.slow_period) {
        slow.params
            .lerp_toward(&critic.params, config.slow_fraction);
    }
}
