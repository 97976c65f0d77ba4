//! One critic per reward stream (reference `agent.py: VFunction`, one per key of
//! `manager_rews` / `worker_rews`): the two-hot critic, its slow EMA copy, its own return
//! normaliser and optimizer. Director has three: the manager's extrinsic and exploration
//! streams and the worker's goal stream.

use tch::Tensor;

use crate::actor_critic::{critic_loss_against, follow_critic, Critic};
use crate::config::{AgentConfig, CriticConfig};
use crate::noise::Noise;
use crate::optim::Adam;
use crate::returns::ReturnNorm;

pub struct ValueStream {
    config: CriticConfig,
    pub critic: Critic,
    /// EMA of `critic` (not trained by gradients).
    pub slow_critic: Critic,
    pub return_norm: ReturnNorm,
    pub opt: Adam,
    /// Critic updates so far (the slow critic's schedule).
    pub updates: u64,
}

impl ValueStream {
    pub fn new(
        config: &AgentConfig,
        inputs: i64,
        noise: &mut Noise,
        device: tch::Device,
    ) -> ValueStream {
        let critic = Critic::new(&config.critic, inputs, noise, device);
        let slow_critic = Critic::new(&config.critic, inputs, noise, device);
        slow_critic.params.copy_from(&critic.params);
        for t in slow_critic.params.tensors() {
            let _ = t.set_requires_grad(false);
        }
        ValueStream {
            config: config.critic.clone(),
            opt: Adam::new(&config.critic_opt, &critic.params),
            critic,
            slow_critic,
            return_norm: ReturnNorm::new(config.return_norm.clone(), device),
            updates: 0,
        }
    }

    /// One critic update: regress `logits` (`[T, N, bins]`, of the critic on `states`) on the
    /// returns, weighted per state. Returns the gradient norm.
    pub fn train(
        &mut self,
        logits: &Tensor,
        states: &Tensor,
        ret: &Tensor,
        weight: &Tensor,
    ) -> (Tensor, Tensor) {
        let slow_mean = tch::no_grad(|| self.slow_critic.value(&states.detach()));
        self.train_against(logits, &slow_mean, ret, weight)
    }

    /// `train` with the slow critic's values of the states already computed (`slow_mean`,
    /// `[T, N]`).
    pub fn train_against(
        &mut self,
        logits: &Tensor,
        slow_mean: &Tensor,
        ret: &Tensor,
        weight: &Tensor,
    ) -> (Tensor, Tensor) {
        let loss = critic_loss_against(
            &self.critic,
            logits,
            slow_mean,
            ret,
            weight,
            self.config.slow_regularizer,
        );
        let step = self.opt.minimize(&loss, false);
        follow_critic(&self.slow_critic, &self.critic, self.updates, &self.config);
        self.updates += 1;
        (loss, step.grad_norm)
    }
}
