//! A loss weight that steers the mean of the term it weighs toward a target (the reference's
//! `tfutils.AutoAdapt`, `impl: mult`): the goal autoencoder's KL weight (toward 10 nats) and
//! the manager's entropy weight (toward half the maximum entropy).
//!
//! Once per update the weight is multiplied by `1 + rate` when the term is too large and
//! divided by `1 + rate` when it is too small (outside a `tolerance` band around the
//! target), then clipped to `[min, max]`. For a bonus (`inverse`, e.g. entropy: the loss is
//! `-weight * term`) the directions swap: too much entropy lowers its weight.

use tch::{Kind, Tensor};

use crate::config::AutoAdaptConfig;

pub struct AutoAdapt {
    config: AutoAdaptConfig,
    inverse: bool,
    /// The current weight, one per element of the term's trailing shape; starts at 1.
    pub weight: Tensor,
}

impl AutoAdapt {
    /// A weight of `shape` (e.g. `[]`, or `[latents]` for one weight per latent).
    pub fn new(
        config: &AutoAdaptConfig,
        shape: &[i64],
        inverse: bool,
        device: tch::Device,
    ) -> AutoAdapt {
        AutoAdapt {
            config: config.clone(),
            inverse,
            weight: Tensor::ones(shape, (Kind::Float, device)),
        }
    }

    /// The same, starting at `initial` instead of 1 (clipped to `[min, max]`).
    pub fn starting_at(
        config: &AutoAdaptConfig,
        shape: &[i64],
        inverse: bool,
        initial: f64,
        device: tch::Device,
    ) -> AutoAdapt {
        let mut adapt = AutoAdapt::new(config, shape, inverse, device);
        adapt.weight = adapt.weight * initial.clamp(config.min, config.max);
        adapt
    }

    /// Moves the weight one step given this update's term `[.., shape]` (averaged over the
    /// leading axes) and returns the new weight (detached).
    pub fn update(&mut self, term: &Tensor) -> Tensor {
        let _guard = tch::no_grad_guard();
        let c = &self.config;
        let lead = term.dim() - self.weight.dim();
        let mean = if lead == 0 {
            term.detach().to_kind(Kind::Float)
        } else {
            let axes: Vec<i64> = (0..lead as i64).collect();
            term.detach()
                .to_kind(Kind::Float)
                .mean_dim(axes.as_slice(), false, Kind::Float)
        };
        let mut above = mean.gt(c.target * (1.0 + c.tolerance));
        let mut below = mean.lt(c.target / (1.0 + c.tolerance));
        if self.inverse {
            std::mem::swap(&mut above, &mut below);
        }
        let up = above.to_kind(Kind::Float) * c.rate;
        let down = below.to_kind(Kind::Float) * (1.0 / (1.0 + c.rate) - 1.0);
        self.weight = (&self.weight * (up + down + 1.0)).clamp(c.min, c.max);
        self.weight.shallow_clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> AutoAdaptConfig {
        AutoAdaptConfig {
            target: 10.0,
            min: 1e-5,
            max: 1.0,
            rate: 0.1,
            tolerance: 0.1,
        }
    }

    fn adapt(start: f32, term: f32, inverse: bool) -> f64 {
        let mut a = AutoAdapt::new(&config(), &[], inverse, tch::Device::Cpu);
        a.weight = Tensor::from(start);
        a.update(&Tensor::from_slice(&[term, term]))
            .double_value(&[])
    }

    #[test]
    fn kl_weight_rises_above_the_target_falls_below_and_is_clipped() {
        // KL 20 nats > 11 (target 10 + 10% tolerance): 0.5 * 1.1.
        assert!((adapt(0.5, 20.0, false) - 0.55).abs() < 1e-6);
        // KL 2 nats < 10 / 1.1: 0.5 / 1.1.
        assert!((adapt(0.5, 2.0, false) - 0.5 / 1.1).abs() < 1e-6);
        // Inside the tolerance band: unchanged.
        assert_eq!(adapt(0.5, 10.5, false), 0.5);
        // Clipped to [1e-5, 1].
        assert_eq!(adapt(1.0, 20.0, false), 1.0);
        assert!((adapt(1e-5, 0.0, false) - 1e-5).abs() < 1e-12);
    }

    #[test]
    fn inverse_weight_of_a_bonus_moves_the_other_way() {
        // Entropy above target: its bonus weight falls; below: rises.
        assert!((adapt(0.5, 20.0, true) - 0.5 / 1.1).abs() < 1e-6);
        assert!((adapt(0.5, 2.0, true) - 0.55).abs() < 1e-6);
    }

    #[test]
    fn per_element_weights_follow_their_own_mean() {
        let mut a = AutoAdapt::new(&config(), &[2], false, tch::Device::Cpu);
        a.weight = Tensor::from_slice(&[0.5f32, 0.5]);
        // Column means 20 and 1.
        let term = Tensor::from_slice(&[30.0f32, 0.0, 10.0, 2.0]).view([2, 2]);
        let w = Vec::<f32>::try_from(a.update(&term)).unwrap();
        assert!(
            (w[0] - 0.55).abs() < 1e-6 && (w[1] - 0.5 / 1.1).abs() < 1e-6,
            "{w:?}"
        );
    }
}
