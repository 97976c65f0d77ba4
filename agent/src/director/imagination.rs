//! Imagination under the hierarchy (reference `agent.py: imagine_carry` with
//! `hierarchy.py: policy(imag=True)`): from every start state, the manager picks a skill at
//! steps 0, K, 2K, .. (K = `goal_horizon`), the goal autoencoder decodes it to a goal, and
//! the worker acts toward the current goal at every step. Acting in the environment runs the
//! same rule on the policy state's step counter (`Director::policy`).
//!
//! The rollout is cut into goal blocks `[start, start + len]` with `start = 0, K, 2K, .. < H`
//! and `len = min(K, H - start)`: the worker learns on each block against its goal, the
//! manager on the abstract trajectory of block starts (`abstract_rewards`).

use tch::{Kind, Tensor};

use crate::director::goal_vae::GoalVae;
use crate::director::manager::SkillPolicy;
use crate::director::worker::Worker;
use crate::noise::Noise;
use crate::rssm::Latent;
use crate::world_model::{Trajectory, WorldModel};

/// Whether the manager picks a new skill at step `step` of a goal block sequence.
pub fn manager_decides(step: i64, goal_horizon: i64) -> bool {
    step % goal_horizon == 0
}

/// The goal blocks `(start, len)` of a rollout of `horizon` steps.
pub fn blocks(horizon: i64, goal_horizon: i64) -> Vec<(i64, i64)> {
    (0..horizon)
        .step_by(goal_horizon as usize)
        .map(|start| (start, goal_horizon.min(horizon - start)))
        .collect()
}

/// An imagined rollout of `H + 1` states under the hierarchy.
pub struct HierarchyRollout {
    pub traj: Trajectory,
    /// `[H+1, N, D]`: the goal the worker pursued in each state.
    pub goals: Tensor,
    /// Steps at which the manager picked a skill (0, K, .. <= H).
    pub decisions: Vec<i64>,
    /// `[len(decisions), N, L*C]`: the skill picked at each decision.
    pub skills: Tensor,
    /// `[H+1, N, A]`: the worker's action std in each state.
    pub worker_std: Tensor,
    /// Goal blocks of the rollout (see `blocks`).
    pub blocks: Vec<(i64, i64)>,
}

pub struct Imagine<'a> {
    pub wm: &'a WorldModel,
    pub vae: &'a GoalVae,
    pub manager: &'a SkillPolicy,
    pub worker: &'a Worker,
    pub goal_horizon: i64,
    pub horizon: i64,
    pub discount: f64,
}

impl Imagine<'_> {
    /// Rolls out from `start` (`[N, ..]`, detached posterior states) with continue flags
    /// `start_cont` (`[N]`). The graph reaches the worker's actions unless run under
    /// `no_grad`; skills and goals never carry gradients.
    pub fn rollout(
        &self,
        start: &Latent,
        start_cont: &Tensor,
        noise: &mut Noise,
    ) -> HierarchyRollout {
        let n = start.deter.size()[0];
        let device = start.deter.device();
        let a = self.worker.actor_action_size();
        let normal = noise.normal(&[self.horizon + 1, n, a], device);
        let decisions: Vec<i64> = (0..=self.horizon)
            .filter(|t| manager_decides(*t, self.goal_horizon))
            .collect();
        let mut skill_shape = vec![decisions.len() as i64];
        skill_shape.extend(self.manager.noise_shape(n));
        let skill_uniform = noise.uniform(&skill_shape, device);

        let (mut goals, mut skills, mut stds) = (Vec::new(), Vec::new(), Vec::new());
        let mut goal = Tensor::zeros([n, self.wm.rssm.deter_size()], (Kind::Float, device));
        let mut held = None;
        let mut policy = |s: &Latent, feat: &Tensor| {
            let t = stds.len() as i64;
            let feat = feat.detach();
            if manager_decides(t, self.goal_horizon) {
                let uniform = skill_uniform.get(skills.len() as i64);
                let skill = self.manager.act(&feat, &uniform, false);
                goal = tch::no_grad(|| self.vae.decode(&skill, &s.deter));
                held = Some(self.worker.hold_goal(&goal));
                skills.push(skill);
            }
            goals.push(goal.shallow_clone());
            let held = held.as_ref().expect("the manager decides at step 0");
            let (mean, std) = self.worker.dist_toward(&feat, held);
            let action = &mean + &std * normal.get(t);
            stds.push(std);
            action
        };
        let traj = self.wm.imagine(
            &mut policy,
            start,
            start_cont,
            self.horizon as usize,
            self.discount,
            noise,
        );
        HierarchyRollout {
            traj,
            goals: Tensor::stack(&goals, 0),
            decisions,
            skills: Tensor::stack(&skills, 0),
            worker_std: Tensor::stack(&stds, 0),
            blocks: blocks(self.horizon, self.goal_horizon),
        }
    }
}

/// The abstract trajectory's rewards (reference `abstract_traj`): per goal block, the mean
/// over its `len` transitions of `reward` (`[H, N]`, reward on arriving at state t + 1),
/// each weighted by the product of the continue flags before it within the block.
/// Returns `[blocks, N]`.
pub fn abstract_rewards(reward: &Tensor, cont: &Tensor, blocks: &[(i64, i64)]) -> Tensor {
    let per_block: Vec<Tensor> = blocks
        .iter()
        .map(|&(start, len)| {
            let alive = cont.narrow(0, start, len).cumprod(0, Kind::Float);
            (reward.narrow(0, start, len) * alive).mean_dim(0, false, Kind::Float)
        })
        .collect();
    Tensor::stack(&per_block, 0)
}

/// The abstract trajectory's continue flags `[blocks + 1, N]`: the start's, then the product
/// of each block's continue flags (`cont` is `[H+1, N]`).
pub fn abstract_cont(cont: &Tensor, blocks: &[(i64, i64)]) -> Tensor {
    let mut out = vec![cont.get(0)];
    for &(start, len) in blocks {
        out.push(
            cont.narrow(0, start + 1, len)
                .prod_dim_int(0, false, Kind::Float),
        );
    }
    Tensor::stack(&out, 0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocks_cover_the_horizon_in_goal_horizon_steps() {
        assert_eq!(blocks(16, 8), [(0, 8), (8, 8)]);
        assert_eq!(blocks(16, 1).len(), 16);
        assert_eq!(blocks(16, 5), [(0, 5), (5, 5), (10, 5), (15, 1)]);
        assert_eq!(blocks(16, 100), [(0, 16)]);
    }

    #[test]
    fn abstract_rewards_average_each_block_until_the_episode_ends() {
        // H = 4, K = 2, one trajectory; rewards 1, 2, 3, 4; the episode ends on arriving at
        // state 3 (cont[3] = 0): block 1 counts reward 3 (weight cont[2] = 1) but not reward
        // 4 (weight cont[2] * cont[3] = 0).
        let reward = Tensor::from_slice(&[1.0f32, 2.0, 3.0, 4.0]).view([4, 1]);
        let cont = Tensor::from_slice(&[1.0f32, 1.0, 1.0, 0.0, 1.0]).view([5, 1]);
        let b = blocks(4, 2);
        let r = Vec::<f32>::try_from(abstract_rewards(&reward, &cont, &b).flatten(0, -1)).unwrap();
        assert_eq!(r, [1.5, 1.5]);
        let c = Vec::<f32>::try_from(abstract_cont(&cont, &b).flatten(0, -1)).unwrap();
        assert_eq!(c, [1.0, 1.0, 0.0]);
    }
}
