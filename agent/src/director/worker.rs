//! The worker (reference `hierarchy.py: worker`, `worker_inputs: [deter, stoch, goal]`,
//! `worker_rews: {goal: 1}`): the flat agent's bounded Gaussian actor on `[deter, stoch,
//! goal]`, rewarded by `cosine_max(goal, deter)` and trained like the flat actor, by
//! backpropagating normalised lambda-returns through the dynamics, with its own critic.
//!
//! Each goal block of the rollout is its own sub-trajectory: the returns of block j are
//! computed against goal j only, and bootstrap from the value of the block's last state under
//! goal j (the reference's "bootstrap sub trajectory against current not next goal").

use tch::{Kind, Tensor};

use crate::actor_critic::Actor;
use crate::config::AgentConfig;
use crate::director::auto_adapt::AutoAdapt;
use crate::director::cosine::cosine_max;
use crate::director::imagination::HierarchyRollout;
use crate::director::value::ValueStream;
use crate::metrics::ScalarLog;
use crate::nets::SharedTail;
use crate::noise::Noise;
use crate::optim::Adam;
use crate::returns::{lambda_returns, AdvantageNorm};

pub struct Worker {
    entropy_scale: f64,
    /// `(ln min_std, ln max_std)`: the bounds of the normalised entropy per dimension.
    log_std_bounds: (f64, f64),
    /// `director.adapt_worker_entropy`: one weight per action dimension.
    pub entropy_weight: Option<AutoAdapt>,
    action_size: i64,
    /// Width of `[deter, stoch]`: the goal's columns of the actor's and critic's inputs start
    /// here.
    feat_size: i64,
    pub actor: Actor,
    pub actor_opt: Adam,
    /// The goal-reward critic on `[deter, stoch, goal]`.
    pub value: ValueStream,
    /// Normalises the advantage when `director.normalise_advantage`.
    pub advantage_norm: AdvantageNorm,
}

impl Worker {
    pub fn new(
        config: &AgentConfig,
        feat_size: i64,
        goal_size: i64,
        noise: &mut Noise,
        device: tch::Device,
    ) -> Worker {
        let inputs = feat_size + goal_size;
        let actor = Actor::new(
            &config.actor,
            inputs,
            config.action_size as i64,
            noise,
            device,
        );
        let d = &config.director;
        Worker {
            entropy_scale: config.actor.entropy,
            log_std_bounds: (config.actor.min_std.ln(), config.actor.max_std.ln()),
            entropy_weight: d.adapt_worker_entropy.then(|| {
                AutoAdapt::starting_at(
                    &d.worker_entropy,
                    &[config.action_size as i64],
                    true,
                    config.actor.entropy,
                    device,
                )
            }),
            action_size: config.action_size as i64,
            feat_size,
            actor_opt: Adam::new(&config.actor_opt, &actor.params),
            value: ValueStream::new(config, inputs, noise, device),
            advantage_norm: AdvantageNorm::new(
                config.director.normalise_advantage,
                config.director.advantage_decay,
                device,
            ),
            actor,
        }
    }

    pub fn actor_action_size(&self) -> i64 {
        self.action_size
    }

    /// `(mean, std)` of the action for features `[.., F]` and goals `[.., D]` (both taken as
    /// inputs only: no gradient flows into them).
    pub fn dist(&self, feat: &Tensor, goal: &Tensor) -> (Tensor, Tensor) {
        self.actor
            .dist(&Tensor::cat(&[feat.detach(), goal.detach()], -1))
    }

    /// A goal `[N, D]` held over several steps, prepared for `dist_toward` (no gradient
    /// flows into it).
    pub fn hold_goal(&self, goal: &Tensor) -> SharedTail {
        self.actor.share_tail(&goal.detach(), self.feat_size)
    }

    /// `dist(feat, goal)` for a goal prepared by `hold_goal`: the actor's first layer
    /// multiplies the goal once per goal, not once per step.
    pub fn dist_toward(&self, feat: &Tensor, goal: &SharedTail) -> (Tensor, Tensor) {
        self.actor.dist_shared(&feat.detach(), goal)
    }

    /// One actor and one critic update on a rollout whose graph reaches the worker's
    /// actions (the rollout ran with gradients). Returns the gradient norms.
    pub fn train(
        &mut self,
        rollout: &HierarchyRollout,
        discount: f64,
        lambda: f64,
        log: &mut ScalarLog,
    ) -> Vec<(&'static str, Tensor)> {
        let traj = &rollout.traj;
        let deter = traj.deter();
        let (mut rets, mut values, mut logits, mut slow_values, mut rewards) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for &(start, len) in &rollout.blocks {
            // The critic's inputs are `[feat, goal]` with one goal per block: its first
            // layer multiplies the goal once (`Mlp::forward_shared`).
            let goal = rollout.goals.get(start).detach();
            let feat = traj.feat.narrow(0, start, len + 1);
            let critic = &self.value.critic;
            let block_logits =
                critic.logits_shared(&feat, &critic.share_tail(&goal, self.feat_size));
            let value = critic.bins.decode(&block_logits);
            let reward = cosine_max(
                &goal.unsqueeze(0).expand([len, -1, -1], false),
                &deter.narrow(0, start + 1, len),
            );
            let disc = traj.cont.narrow(0, start + 1, len) * discount;
            rets.push(lambda_returns(&reward, &value, &disc, lambda));
            values.push(value.narrow(0, 0, len));
            logits.push(block_logits.narrow(0, 0, len));
            slow_values.push(tch::no_grad(|| {
                let slow = &self.value.slow_critic;
                slow.bins.decode(&slow.logits_shared(
                    &feat.narrow(0, 0, len).detach(),
                    &slow.share_tail(&goal, self.feat_size),
                ))
            }));
            rewards.push(reward);
        }
        let horizon = traj.feat.size()[0] - 1;
        let ret = Tensor::cat(&rets, 0);
        let value = Tensor::cat(&values, 0);
        let (_, scale) = self.value.return_norm.update(&ret);
        let weight = traj.weight.narrow(0, 0, horizon);
        let std = rollout.worker_std.narrow(0, 0, horizon);
        let entropy = Actor::entropy(&std);
        let advantage = (&ret - &value) / &scale;
        let advantage = self.advantage_norm.normalise(&advantage);
        let bonus = match self.entropy_weight.as_mut() {
            None => &entropy * self.entropy_scale,
            Some(adapt) => {
                let (lo, hi) = self.log_std_bounds;
                // Per dimension, the Gaussian's entropy minus that at min_std, over the range.
                let normalised = (std.log() - lo) / (hi - lo);
                let weight = adapt.update(&normalised);
                log.mean("worker_entropy_normalised", &normalised);
                log.mean("worker_entropy_weight", &weight);
                (&normalised * &weight).sum_dim_intlist(-1, false, Kind::Float)
            }
        };
        let actor_loss = ((-&advantage - bonus) * &weight).mean(Kind::Float);
        log.mean("worker_reward", &Tensor::cat(&rewards, 0));
        log.mean("worker_return", &ret);
        log.mean("worker_value", &value);
        log.mean("worker_return_scale", &scale);
        log.mean("worker_entropy", &entropy);
        log.mean_std("worker_advantage", &advantage);
        log.mean("worker_actor_loss", &actor_loss);
        let actor_step = self.actor_opt.minimize(&actor_loss, true);
        let (critic_loss, critic_norm) = self.value.train_against(
            &Tensor::cat(&logits, 0),
            &Tensor::cat(&slow_values, 0),
            &ret,
            &weight,
        );
        log.mean("worker_critic_loss", &critic_loss);
        vec![
            ("worker_actor_grad_norm", actor_step.grad_norm),
            ("worker_critic_grad_norm", critic_norm),
        ]
    }
}
