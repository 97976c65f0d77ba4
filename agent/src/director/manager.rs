//! The manager's skill policy (reference `hierarchy.py: manager`, `actor_grad_disc:
//! reinforce`): `[deter, stoch]` -> `latents` categoricals of `classes` classes (with uniform
//! mixing), sampled one-hot every `goal_horizon` steps. Its action is a skill code; the goal
//! autoencoder's decoder turns it into a goal state for the worker.
//!
//! Trained by REINFORCE on the block-averaged rewards of the abstract trajectory, with an
//! entropy bonus on the normalised entropy (0 deterministic, 1 uniform, per latent) whose
//! weight steers that entropy toward `manager_entropy.target` (see `director/mod.rs`).

use tch::{Kind, Tensor};

use crate::categorical::{mode, sample_straight_through, unimix_log_probs};
use crate::config::AgentConfig;
use crate::director::auto_adapt::AutoAdapt;
use crate::director::imagination::{abstract_cont, abstract_rewards, HierarchyRollout};
use crate::director::value::ValueStream;
use crate::metrics::ScalarLog;
use crate::noise::Noise;
use crate::optim::Adam;
use crate::params::{Init, ParamSet, WeightInit};
use crate::returns::{lambda_returns, AdvantageNorm};
use crate::world_model::Head;

/// The manager: skill policy, its optimizer, entropy weight and one critic per reward
/// stream (the `manager` component).
pub struct Manager {
    extrinsic_weight: f64,
    exploration_weight: f64,
    pub policy: SkillPolicy,
    pub policy_opt: Adam,
    /// One weight per skill latent (`manager_entropy`).
    pub entropy_weight: AutoAdapt,
    /// Critic of the task reward (`extr`).
    pub extrinsic: ValueStream,
    /// Critic of the exploration reward (`expl`).
    pub exploration: ValueStream,
    /// Normalises the summed advantage when `director.normalise_advantage`.
    pub advantage_norm: AdvantageNorm,
}

/// The manager's rewards along a rollout, `[H, N]` each (reward on arriving at state t + 1).
pub struct ManagerRewards {
    pub extrinsic: Tensor,
    pub exploration: Tensor,
}

impl Manager {
    pub fn new(
        config: &AgentConfig,
        feat_size: i64,
        noise: &mut Noise,
        device: tch::Device,
    ) -> Manager {
        let d = &config.director;
        let policy = SkillPolicy::new(config, feat_size, noise, device);
        Manager {
            extrinsic_weight: d.extrinsic_weight,
            exploration_weight: d.exploration_weight,
            policy_opt: Adam::new(&d.manager_opt, &policy.params),
            entropy_weight: AutoAdapt::new(&d.manager_entropy, &[policy.latents()], true, device),
            extrinsic: ValueStream::new(config, feat_size, noise, device),
            exploration: ValueStream::new(config, feat_size, noise, device),
            advantage_norm: AdvantageNorm::new(d.normalise_advantage, d.advantage_decay, device),
            policy,
        }
    }

    /// One policy update (REINFORCE on the abstract trajectory) and one update of each
    /// critic. Returns the gradient norms.
    pub fn train(
        &mut self,
        rollout: &HierarchyRollout,
        rewards: &ManagerRewards,
        discount: f64,
        lambda: f64,
        log: &mut ScalarLog,
    ) -> Vec<(&'static str, Tensor)> {
        let traj = &rollout.traj;
        let blocks = &rollout.blocks;
        let m = blocks.len() as i64;
        let horizon = traj.feat.size()[0] - 1;
        // Abstract states: every block start, then the last state.
        let mut index: Vec<i64> = blocks.iter().map(|(start, _)| *start).collect();
        index.push(horizon);
        let index = Tensor::from_slice(&index).to_device(traj.feat.device());
        let feat = traj.feat.detach().index_select(0, &index);
        let cont = abstract_cont(&traj.cont.detach(), blocks);
        let disc = cont.narrow(0, 1, m) * discount;
        let weight = ((&cont * discount).cumprod(0, Kind::Float) / discount).narrow(0, 0, m);

        let mut norms = Vec::new();
        let mut advantage = Tensor::zeros_like(&weight);
        for (name, stream, reward, scale) in [
            (
                "extrinsic",
                &mut self.extrinsic,
                &rewards.extrinsic,
                self.extrinsic_weight,
            ),
            (
                "exploration",
                &mut self.exploration,
                &rewards.exploration,
                self.exploration_weight,
            ),
        ] {
            let reward = abstract_rewards(&reward.detach(), &traj.cont.detach(), blocks);
            let logits = stream.critic.logits(&feat);
            let value = stream.critic.bins.decode(&logits);
            let ret = lambda_returns(&reward, &value.detach(), &disc, lambda);
            let (_, ret_scale) = stream.return_norm.update(&ret);
            let stream_advantage = (&ret - value.narrow(0, 0, m).detach()) / &ret_scale;
            log.mean_std(&format!("manager_{name}_advantage"), &stream_advantage);
            advantage += stream_advantage * scale;
            let (critic_loss, norm) = stream.train(
                &logits.narrow(0, 0, m),
                &feat.narrow(0, 0, m),
                &ret,
                &weight,
            );
            log.mean(&format!("manager_{name}_reward"), &reward);
            log.mean(&format!("manager_{name}_return"), &ret);
            log.mean(&format!("manager_{name}_return_scale"), &ret_scale);
            log.mean(&format!("manager_{name}_critic_loss"), &critic_loss);
            norms.push(norm);
        }

        let advantage = self.advantage_norm.normalise(&advantage);
        let skills = rollout.skills.narrow(0, 0, m);
        let log_probs = self.policy.log_probs(&feat.narrow(0, 0, m));
        let log_pi = self.policy.log_prob(&log_probs, &skills);
        let entropy = self.policy.normalised_entropy(&log_probs);
        let entropy_weight = self.entropy_weight.update(&entropy);
        let entropy_bonus = (&entropy * &entropy_weight).sum_dim_intlist(-1, false, Kind::Float);
        let policy_loss =
            ((-&log_pi * advantage.detach() - entropy_bonus) * &weight).mean(Kind::Float);
        log.mean_std("manager_advantage", &advantage);
        log.mean("manager_entropy", &entropy);
        log.mean("manager_entropy_weight", &entropy_weight);
        log.mean("manager_policy_loss", &policy_loss);
        let step = self.policy_opt.minimize(&policy_loss, false);
        vec![
            ("manager_policy_grad_norm", step.grad_norm),
            (
                "manager_extrinsic_critic_grad_norm",
                norms[0].shallow_clone(),
            ),
            (
                "manager_exploration_critic_grad_norm",
                norms[1].shallow_clone(),
            ),
        ]
    }
}

pub struct SkillPolicy {
    latents: i64,
    classes: i64,
    unimix: f64,
    head: Head,
    pub params: ParamSet,
}

impl SkillPolicy {
    pub fn new(
        config: &AgentConfig,
        feat_size: i64,
        noise: &mut Noise,
        device: tch::Device,
    ) -> SkillPolicy {
        let d = &config.director;
        let (latents, classes) = (d.skill_latents as i64, d.skill_classes as i64);
        let mut params = ParamSet::default();
        let mut init = Init::new(&mut params, noise, device);
        let head = Head::new(
            &mut init,
            feat_size,
            d.manager.layers,
            d.manager.units,
            latents * classes,
            WeightInit::Uniform,
        );
        SkillPolicy {
            latents,
            classes,
            unimix: d.manager_unimix,
            head,
            params,
        }
    }

    /// Log-probabilities `[.., L, C]` of the skill for features `[.., F]`.
    pub fn log_probs(&self, feat: &Tensor) -> Tensor {
        let mut shape = feat.size();
        shape.pop();
        shape.extend([self.latents, self.classes]);
        unimix_log_probs(&self.head.forward(feat).view(shape.as_slice()), self.unimix)
    }

    /// A skill `[N, L*C]` (one-hot per latent, no gradient): a sample drawn with `uniform`
    /// (`[N, L]`), or the most likely class of each latent when `greedy`.
    pub fn act(&self, feat: &Tensor, uniform: &Tensor, greedy: bool) -> Tensor {
        tch::no_grad(|| {
            let log_probs = self.log_probs(feat);
            let skill = if greedy {
                mode(&log_probs)
            } else {
                sample_straight_through(&log_probs, uniform)
            };
            skill.flatten(-2, -1).detach()
        })
    }

    /// `log pi(skill)`, summed over the latents: `[..]` for `log_probs [.., L, C]` and flat
    /// one-hot skills `[.., L*C]`.
    pub fn log_prob(&self, log_probs: &Tensor, skill: &Tensor) -> Tensor {
        (log_probs.flatten(-2, -1) * skill.detach()).sum_dim_intlist(-1, false, Kind::Float)
    }

    /// Entropy of each latent divided by its maximum `ln C`: `[.., L]` in [0, 1].
    pub fn normalised_entropy(&self, log_probs: &Tensor) -> Tensor {
        -(log_probs.exp() * log_probs).sum_dim_intlist(-1, false, Kind::Float)
            / (self.classes as f64).ln()
    }

    /// Shape of the uniforms one decision for `n` states consumes.
    pub fn noise_shape(&self, n: i64) -> [i64; 2] {
        [n, self.latents]
    }

    pub fn latents(&self) -> i64 {
        self.latents
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn skills_are_one_hot_per_latent_and_their_log_prob_sums_the_latents() {
        let config = AgentConfig::preset("tiny", &["action_size=2"]).unwrap();
        let policy = SkillPolicy::new(&config, 128, &mut Noise::for_init(0), Device::Cpu);
        let feat = Noise::for_update(0, 0).normal(&[3, 128], Device::Cpu);
        let uniform = Noise::for_update(0, 1).uniform(&policy.noise_shape(3), Device::Cpu);
        let skill = policy.act(&feat, &uniform, false);
        assert_eq!(skill.size(), [3, 64]);
        let per_latent = skill
            .view([3, 8, 8])
            .sum_dim_intlist(-1, false, Kind::Float);
        assert!((per_latent - 1.0).abs().max().double_value(&[]) < 1e-6);
        let log_probs = policy.log_probs(&feat);
        let lp = policy.log_prob(&log_probs, &skill);
        let by_hand = log_probs
            .view([3, 64])
            .gather(1, &skill.argmax(-1, true), false);
        // One latent's pick alone is less likely than none: a sum of 8 negative terms.
        assert!(lp.double_value(&[0]) < by_hand.double_value(&[0, 0]));
        let ent = policy.normalised_entropy(&log_probs);
        assert_eq!(ent.size(), [3, 8]);
        assert!(ent.max().double_value(&[]) <= 1.0 + 1e-6 && ent.min().double_value(&[]) > 0.5);
        let greedy = policy.act(&feat, &uniform, true);
        assert!(greedy.equal(&policy.act(&feat, &uniform.ones_like(), true)));
    }
}
