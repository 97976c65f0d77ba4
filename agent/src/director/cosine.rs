//! The worker's reward: how far the state has come toward the goal.
//!
//! `cosine_max(g, s) = (g / m) . (s / m)` with `m = max(|g|, |s|)` (reference `goal_reward:
//! cosine_max`). Unlike the plain cosine it is 1 only when the state matches the goal in
//! direction *and* magnitude: a state that points the right way but is shorter or longer
//! than the goal earns `min(|g|, |s|) / max(|g|, |s|)` of the reward.

use tch::{Kind, Tensor};

/// Added to the norms, as in the reference, so that zero vectors give 0 rather than NaN.
const NORM_EPS: f64 = 1e-12;

/// `cosine_max` of goals and states `[.., D]`, reduced over the last axis: `[..]`.
pub fn cosine_max(goal: &Tensor, state: &Tensor) -> Tensor {
    let norm = |x: &Tensor| x.square().sum_dim_intlist(-1, true, Kind::Float).sqrt() + NORM_EPS;
    let m = norm(goal).maximum(&norm(state));
    ((goal / &m) * (state / &m)).sum_dim_intlist(-1, false, Kind::Float)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reward(goal: &[f32], state: &[f32]) -> f64 {
        cosine_max(&Tensor::from_slice(goal), &Tensor::from_slice(state)).double_value(&[])
    }

    #[test]
    fn cosine_max_on_hand_made_vectors() {
        // Equal: |v|^2 / m^2 with m = |v| = 5.
        assert!((reward(&[3.0, 4.0], &[3.0, 4.0]) - 1.0).abs() < 1e-6);
        // Orthogonal: 0.
        assert!(reward(&[3.0, 4.0], &[-4.0, 3.0]).abs() < 1e-6);
        // Goal twice the state: m = |g| = 10, g.s = 18 + 32 = 50, 50 / 100 = 0.5.
        assert!((reward(&[6.0, 8.0], &[3.0, 4.0]) - 0.5).abs() < 1e-6);
        // ... and symmetric in which one is longer.
        assert!((reward(&[3.0, 4.0], &[6.0, 8.0]) - 0.5).abs() < 1e-6);
        // Opposite: -1.
        assert!((reward(&[1.0, 0.0, 0.0], &[-1.0, 0.0, 0.0]) + 1.0).abs() < 1e-6);
        // g = (1, 1), s = (2, 0): m = 2, g.s = 2, 2 / 4 = 0.5.
        assert!((reward(&[1.0, 1.0], &[2.0, 0.0]) - 0.5).abs() < 1e-6);
        // A zero state earns nothing (and no NaN).
        assert_eq!(reward(&[1.0, 2.0], &[0.0, 0.0]), 0.0);
    }

    #[test]
    fn cosine_max_reduces_the_last_axis_of_batches() {
        let goal = Tensor::from_slice(&[3.0f32, 4.0, 6.0, 8.0]).view([2, 2]);
        let state = Tensor::from_slice(&[3.0f32, 4.0, 3.0, 4.0]).view([2, 2]);
        let r = Vec::<f32>::try_from(cosine_max(&goal, &state)).unwrap();
        assert!(
            (r[0] - 1.0).abs() < 1e-6 && (r[1] - 0.5).abs() < 1e-6,
            "{r:?}"
        );
    }
}
