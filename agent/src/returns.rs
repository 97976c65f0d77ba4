//! Lambda-returns over an imagined trajectory and their percentile normalisation.

use tch::{Kind, Tensor};

use crate::config::ReturnNormConfig;

/// Lambda-returns `R_t = r_t + d_t ((1 - lambda) V_{t+1} + lambda R_{t+1})` with `R_H = V_H`.
///
/// `reward[t]` and `disc[t]` (continue flag times discount) belong to the transition from
/// state t to t+1, `value` has one more entry than `reward` (states 0..=H). Returns `[H, ..]`.
pub fn lambda_returns(reward: &Tensor, value: &Tensor, disc: &Tensor, lambda: f64) -> Tensor {
    let horizon = reward.size()[0];
    debug_assert_eq!(value.size()[0], horizon + 1);
    debug_assert_eq!(disc.size(), reward.size());
    let interm = reward + disc * value.narrow(0, 1, horizon) * (1.0 - lambda);
    let mut next = value.get(horizon);
    let mut out = Vec::with_capacity(horizon as usize);
    for t in (0..horizon).rev() {
        next = interm.get(t) + disc.get(t) * lambda * &next;
        out.push(next.shallow_clone());
    }
    out.reverse();
    Tensor::stack(&out, 0)
}

/// EMA of the low and high percentiles of the returns; returns are divided by
/// `max(min_range, high - low)`. The statistics are tensors on the agent's device, so that an
/// update does not wait for the device.
pub struct ReturnNorm {
    config: ReturnNormConfig,
    pub low: Tensor,
    pub high: Tensor,
}

impl ReturnNorm {
    pub fn new(config: ReturnNormConfig, device: tch::Device) -> ReturnNorm {
        ReturnNorm {
            config,
            low: Tensor::zeros([], (Kind::Float, device)),
            high: Tensor::zeros([], (Kind::Float, device)),
        }
    }

    /// Folds the percentiles of `returns` into the EMA and returns `(offset, scale)`.
    pub fn update(&mut self, returns: &Tensor) -> (Tensor, Tensor) {
        let _guard = tch::no_grad_guard();
        let flat = returns.detach().flatten(0, -1).to_kind(Kind::Float);
        let low = percentile(&flat, self.config.low_percentile);
        let high = percentile(&flat, self.config.high_percentile);
        let m = self.config.decay;
        self.low = &self.low * m + low * (1.0 - m);
        self.high = &self.high * m + high * (1.0 - m);
        self.stats()
    }

    /// `(offset, scale)`: normalised return = `(R - offset) / scale`.
    pub fn stats(&self) -> (Tensor, Tensor) {
        let scale = (&self.high - &self.low).clamp_min(self.config.min_range);
        (self.low.shallow_clone(), scale)
    }
}

/// EMA of the mean and the mean square of advantages (the reference's `Normalize`,
/// `impl: mean_std`), bias-corrected for its start at zero; advantages become
/// `(A - mean) / std`. Switched off, it passes advantages through and keeps its statistics
/// at zero. The statistics are tensors on the agent's device.
pub struct AdvantageNorm {
    enabled: bool,
    decay: f64,
    pub mean: Tensor,
    pub mean_square: Tensor,
    /// Updates folded in so far (a float tensor, for the bias correction).
    pub count: Tensor,
}

impl AdvantageNorm {
    pub fn new(enabled: bool, decay: f64, device: tch::Device) -> AdvantageNorm {
        let zero = || Tensor::zeros([], (Kind::Float, device));
        AdvantageNorm {
            enabled,
            decay,
            mean: zero(),
            mean_square: zero(),
            count: zero(),
        }
    }

    /// Folds `advantage`'s mean and mean square into the EMA and returns it normalised
    /// (the statistics carry no gradient; the advantage keeps its own).
    pub fn normalise(&mut self, advantage: &Tensor) -> Tensor {
        if !self.enabled {
            return advantage.shallow_clone();
        }
        let (offset, scale) = tch::no_grad(|| {
            let x = advantage.detach().to_kind(Kind::Float);
            let m = self.decay;
            self.mean = &self.mean * m + x.mean(Kind::Float) * (1.0 - m);
            self.mean_square = &self.mean_square * m + x.square().mean(Kind::Float) * (1.0 - m);
            self.count = &self.count + 1.0;
            let correction = 1.0 - (&self.count * m.ln()).exp();
            let mean = &self.mean / &correction;
            let var = (&self.mean_square / &correction - mean.square()).clamp_min(0.0);
            (mean, var.sqrt().clamp_min(1e-8))
        });
        (advantage - offset) / scale
    }
}

/// The `q`-th percentile (0..100) with linear interpolation between order statistics, as
/// numpy's default.
pub fn percentile(values: &Tensor, q: f64) -> Tensor {
    values.quantile_scalar(q / 100.0, None, false, "linear")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scalar(t: &Tensor) -> f64 {
        t.double_value(&[])
    }

    #[test]
    fn lambda_returns_match_a_hand_computed_three_step_example() {
        // r = [1, 2, 3], V = [0.5, 1, 2, 4], d = [0.9, 0.9, 0] (episode ends after step 3),
        // lambda = 0.5:
        // R3 = V3                                       = 4 (cut by d2 = 0)
        // R2 = 3 + 0   * (0.5 * V3 + 0.5 * R3)          = 3
        // R1 = 2 + 0.9 * (0.5 * V2 + 0.5 * R2) = 2 + 0.9 * 2.5   = 4.25
        // R0 = 1 + 0.9 * (0.5 * V1 + 0.5 * R1) = 1 + 0.9 * 2.625 = 3.3625
        let r = Tensor::from_slice(&[1.0f32, 2.0, 3.0]);
        let v = Tensor::from_slice(&[0.5f32, 1.0, 2.0, 4.0]);
        let d = Tensor::from_slice(&[0.9f32, 0.9, 0.0]);
        let ret = Vec::<f32>::try_from(lambda_returns(&r, &v, &d, 0.5)).unwrap();
        let expected = [3.3625f32, 4.25, 3.0];
        for (a, b) in ret.iter().zip(expected) {
            assert!((a - b).abs() < 1e-5, "{ret:?} vs {expected:?}");
        }
    }

    #[test]
    fn lambda_one_is_the_discounted_sum_bootstrapped_by_the_last_value() {
        let r = Tensor::from_slice(&[1.0f32, 1.0]).view([2, 1]);
        let v = Tensor::from_slice(&[9.0f32, 9.0, 10.0]).view([3, 1]);
        let d = Tensor::from_slice(&[0.5f32, 0.5]).view([2, 1]);
        let ret = lambda_returns(&r, &v, &d, 1.0);
        // R0 = 1 + 0.5 * (1 + 0.5 * 10) = 4
        assert!((ret.double_value(&[0, 0]) - 4.0).abs() < 1e-6);
    }

    #[test]
    fn percentile_normalisation_matches_a_hand_computed_example() {
        // Returns 0, 1, ..., 20: 5th percentile = 1.0, 95th = 19.0 (linear interpolation at
        // positions 0.05 * 20 = 1 and 0.95 * 20 = 19).
        let config = ReturnNormConfig {
            decay: 0.5,
            low_percentile: 5.0,
            high_percentile: 95.0,
            min_range: 1.0,
        };
        let mut norm = ReturnNorm::new(config, tch::Device::Cpu);
        let returns = Tensor::arange(21, (Kind::Float, tch::Device::Cpu));
        let (offset, scale) = norm.update(&returns);
        // EMA from zero with decay 0.5: low = 0.5, high = 9.5, scale = 9.
        assert!((scalar(&offset) - 0.5).abs() < 1e-6);
        assert!((scalar(&scale) - 9.0).abs() < 1e-5);
        let (offset, scale) = norm.update(&returns);
        // low = 0.75, high = 14.25, scale = 13.5.
        assert!((scalar(&offset) - 0.75).abs() < 1e-6);
        assert!((scalar(&scale) - 13.5).abs() < 1e-5);
        // Percentile with interpolation between order statistics: 10th of 0..=20 at 2.0,
        // of [0, 10] at 1.0.
        assert!((scalar(&percentile(&returns, 10.0)) - 2.0).abs() < 1e-6);
        let two = Tensor::from_slice(&[10.0f32, 0.0]);
        assert!((scalar(&percentile(&two, 10.0)) - 1.0).abs() < 1e-6);
    }

    #[test]
    fn advantage_norm_is_the_bias_corrected_ema_of_mean_and_std() {
        let mut norm = AdvantageNorm::new(true, 0.5, tch::Device::Cpu);
        // First update: the corrected EMA is this batch's own mean 2 and std 1.
        let a = Tensor::from_slice(&[1.0f32, 3.0]);
        let out = Vec::<f32>::try_from(norm.normalise(&a)).unwrap();
        assert_eq!(out, [-1.0, 1.0]);
        // Second: mean EMA (0.5 * 1 + 0.5 * 10) / 0.75 = 7.333, mean square
        // (0.5 * 2.5 + 0.5 * 116) / 0.75 = 79, std sqrt(79 - 53.78) = 5.022.
        let b = Tensor::from_slice(&[6.0f32, 14.0]);
        let out = Vec::<f32>::try_from(norm.normalise(&b)).unwrap();
        let (mean, std) = (22.0f32 / 3.0, (79.0f32 - (22.0f32 / 3.0).powi(2)).sqrt());
        for (got, want) in out.iter().zip([(6.0 - mean) / std, (14.0 - mean) / std]) {
            assert!((got - want).abs() < 1e-4, "{out:?}");
        }
        assert_eq!(norm.count.double_value(&[]), 2.0);
    }

    #[test]
    fn narrow_returns_are_divided_by_at_least_min_range() {
        let config = ReturnNormConfig {
            decay: 0.0,
            low_percentile: 5.0,
            high_percentile: 95.0,
            min_range: 1.0,
        };
        let mut norm = ReturnNorm::new(config, tch::Device::Cpu);
        let (_, scale) = norm.update(&Tensor::from_slice(&[0.1f32, 0.2, 0.3]));
        assert_eq!(scalar(&scale), 1.0);
    }
}
