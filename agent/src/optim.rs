//! Adam with global-norm gradient clipping, as the reference's optax chain
//! `clip_by_global_norm(clip) -> scale_by_adam(eps) -> scale(-lr)`.
//!
//! Written out here (rather than tch's optimizer) so that its state (moments and step count)
//! can be checkpointed and a component can be left out entirely (a frozen component has no
//! gradients computed and no state touched). Gradients are taken with `run_backward` for this
//! optimizer's tensors only, so a loss that reaches other components' parameters (the actor
//! loss backpropagates through the world model and the critic) never leaks into them.

use tch::Tensor;

use crate::config::OptimizerConfig;
use crate::params::ParamSet;

pub struct Adam {
    config: OptimizerConfig,
    params: Vec<Tensor>,
    /// First moments, one per parameter.
    pub m: Vec<Tensor>,
    /// Second moments, one per parameter.
    pub v: Vec<Tensor>,
    /// Updates applied (the bias-correction step): a float64 scalar on the parameters'
    /// device, counted there, so that an update never waits to learn whether it was applied.
    steps: Tensor,
}

/// What one `minimize` call did, as scalar tensors on the parameters' device: reading them
/// (`grad_norm_value`, `was_applied`) waits for the device, logging them (`ScalarLog`) does
/// not until the log is read.
pub struct Step {
    /// Global norm of the gradients before clipping (float).
    pub grad_norm: Tensor,
    /// False when the norm was not finite and the update was skipped (bool).
    pub applied: Tensor,
}

impl Step {
    /// The gradient norm, read from the device.
    pub fn grad_norm_value(&self) -> f64 {
        self.grad_norm.double_value(&[])
    }

    /// Whether the update was applied, read from the device.
    pub fn was_applied(&self) -> bool {
        self.applied.int64_value(&[]) != 0
    }
}

impl Adam {
    pub fn new(config: &OptimizerConfig, params: &ParamSet) -> Adam {
        let params = params.tensors();
        let zeros = || {
            params
                .iter()
                .map(|p| p.zeros_like().detach())
                .collect::<Vec<_>>()
        };
        let device = params.first().map_or(tch::Device::Cpu, Tensor::device);
        Adam {
            config: config.clone(),
            m: zeros(),
            v: zeros(),
            steps: Tensor::zeros([], (tch::Kind::Double, device)),
            params,
        }
    }

    /// Updates applied so far (reads the counter from the device: for checkpoints and
    /// tests, not for the update loop).
    pub fn steps(&self) -> u64 {
        self.steps.double_value(&[]) as u64
    }

    /// Sets the count of updates applied (a checkpoint restored).
    pub fn set_steps(&mut self, steps: u64) {
        let _ = self.steps.fill_(steps as f64);
    }

    /// Gradients of `loss` with respect to this optimizer's parameters (zeros for those the
    /// loss does not reach), then one clipped Adam update. `keep_graph` keeps the autograd
    /// graph for another loss that shares it.
    pub fn minimize(&mut self, loss: &Tensor, keep_graph: bool) -> Step {
        // Backward passes and updates run outside an agent's autocast region (as PyTorch
        // recommends): the graph already records each forward op's precision.
        let device = self.params.first().map(Tensor::device);
        let _autocast_off = device
            .filter(|&d| crate::fused::Autocast::is_enabled(d))
            .map(|d| crate::fused::Autocast::enter(d, false));
        let grads = Tensor::run_backward(&[loss], &self.params, keep_graph, false);
        let grads: Vec<Tensor> = grads
            .into_iter()
            .zip(&self.params)
            .map(|(g, p)| if g.defined() { g } else { p.zeros_like() })
            .collect();
        self.apply(&grads)
    }

    /// One clipped Adam update with libtorch's fused kernel (`crate::fused::adam_step`): the
    /// global norm, the clip and the update of every tensor in one call, instead of eight
    /// small operations per tensor, and nothing read back to the host. The arithmetic is the
    /// reference's: `m += (1 - b1)(g - m)`, `v = b2 v + (1 - b2) g^2`,
    /// `p -= lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)`.
    fn apply(&mut self, grads: &[Tensor]) -> Step {
        let c = &self.config;
        crate::fused::adam_step(
            &self.params,
            grads,
            &self.m,
            &self.v,
            &self.steps,
            crate::fused::AdamStep {
                lr: c.lr,
                beta1: c.beta1,
                beta2: c.beta2,
                eps: c.eps,
                clip: c.clip,
            },
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::noise::Noise;
    use crate::params::Init;
    use tch::Kind;

    fn config(clip: f64) -> OptimizerConfig {
        OptimizerConfig {
            lr: 0.1,
            eps: 1e-8,
            clip,
            beta1: 0.9,
            beta2: 0.999,
        }
    }

    #[test]
    fn first_adam_step_moves_each_weight_by_lr_against_the_gradient_sign() {
        let mut params = ParamSet::default();
        let mut noise = Noise::for_init(0);
        let w = Init::new(&mut params, &mut noise, tch::Device::Cpu).zeros("w", &[3]);
        let mut adam = Adam::new(&config(0.0), &params);
        let target = Tensor::from_slice(&[1.0f32, -2.0, 0.0]);
        let loss = (&w - &target).square().sum(Kind::Float);
        let step = adam.minimize(&loss, false);
        assert!(step.was_applied());
        assert!((step.grad_norm_value() - (4.0f64 + 16.0).sqrt()).abs() < 1e-5);
        // m_hat / sqrt(v_hat) = sign(g) on the first step; a zero gradient stays put.
        let moved = Vec::<f32>::try_from(&w.detach()).unwrap();
        assert!(
            (moved[0] - 0.1).abs() < 1e-5 && (moved[1] + 0.1).abs() < 1e-5 && moved[2] == 0.0,
            "{moved:?}"
        );
        assert_eq!(adam.steps(), 1);
    }

    #[test]
    fn a_channels_last_convolution_gradient_moves_each_weight_against_its_own_gradient() {
        // autograd hands a convolution's weight gradient back channels-last when its input
        // is; the update must still pair each weight with its own gradient.
        let mut params = ParamSet::default();
        let mut noise = Noise::for_init(4);
        let w = Init::new(&mut params, &mut noise, tch::Device::Cpu).weight(
            "w",
            &[8, 3, 4, 4],
            48,
            128,
            crate::params::WeightInit::Normal,
            1.0,
        );
        let x = noise
            .normal(&[2, 8, 8, 3], tch::Device::Cpu)
            .permute([0, 3, 1, 2]);
        let loss = || {
            x.conv2d(&w, None::<&Tensor>, [2, 2], [1, 1], [1, 1], 1)
                .square()
                .sum(Kind::Float)
        };
        let grad = Tensor::run_backward(&[loss()], &[&w], false, false).remove(0);
        assert!(
            !grad.is_contiguous(),
            "the case under test: a channels-last gradient"
        );
        let before = w.detach().copy();
        let mut adam = Adam::new(&config(0.0), &params);
        adam.minimize(&loss(), false);
        // First step: m_hat / sqrt(v_hat) = sign(g).
        let expect = &before - grad.contiguous().sign() * 0.1;
        let diff = (w.detach() - expect).abs().max().double_value(&[]);
        assert!(diff < 1e-5, "{diff}");
    }

    #[test]
    fn clipping_scales_the_gradient_to_the_global_norm() {
        let mut params = ParamSet::default();
        let mut noise = Noise::for_init(0);
        let w = Init::new(&mut params, &mut noise, tch::Device::Cpu).zeros("w", &[2]);
        let mut adam = Adam::new(&config(1.0), &params);
        let loss = (&w * Tensor::from_slice(&[30.0f32, 40.0])).sum(Kind::Float);
        adam.minimize(&loss, false);
        // The first moment holds (1 - beta1) * clipped gradient = 0.1 * (0.6, 0.8).
        let m = Vec::<f32>::try_from(&adam.m[0]).unwrap();
        assert!(
            (m[0] - 0.06).abs() < 1e-6 && (m[1] - 0.08).abs() < 1e-6,
            "{m:?}"
        );
    }

    #[test]
    fn non_finite_gradient_skips_the_update() {
        let mut params = ParamSet::default();
        let mut noise = Noise::for_init(0);
        let w = Init::new(&mut params, &mut noise, tch::Device::Cpu).zeros("w", &[1]);
        let mut adam = Adam::new(&config(0.0), &params);
        let loss = (&w * f64::NAN).sum(Kind::Float);
        let step = adam.minimize(&loss, false);
        assert!(!step.was_applied());
        assert!(step.grad_norm_value().is_nan());
        assert_eq!(adam.steps(), 0);
        assert_eq!(w.double_value(&[0]), 0.0);
        // The skipped update did not count: the next finite one is the first Adam step
        // (m_hat / sqrt(v_hat) = sign(g), a move of lr), and the moments are untouched.
        let loss = (&w - 1.0).square().sum(Kind::Float);
        let step = adam.minimize(&loss, false);
        assert!(step.was_applied());
        assert_eq!(adam.steps(), 1);
        assert!(
            (w.double_value(&[0]) - 0.1).abs() < 1e-5,
            "{}",
            w.double_value(&[0])
        );
    }

    #[test]
    fn the_fused_update_matches_the_written_out_one_over_several_clipped_steps() {
        let mut params = ParamSet::default();
        let mut noise = Noise::for_init(3);
        let mut init = Init::new(&mut params, &mut noise, tch::Device::Cpu);
        let a = init.weight("a", &[5, 7], 7, 5, crate::params::WeightInit::Normal, 1.0);
        let b = init.weight("b", &[3], 1, 3, crate::params::WeightInit::Normal, 1.0);
        let c = config(0.5);
        let mut adam = Adam::new(&c, &params);
        // The reference written out with plain tensor operations on copies.
        let mut expect: Vec<Tensor> = vec![a.detach().copy(), b.detach().copy()];
        let mut m: Vec<Tensor> = expect.iter().map(|t| t.zeros_like()).collect();
        let mut v: Vec<Tensor> = expect.iter().map(|t| t.zeros_like()).collect();
        let target = Tensor::from_slice(&[0.5f32, -1.0, 2.0]);
        for t in 1..=4 {
            let loss = (a.square().sum(Kind::Float) * 3.0)
                + (&b - &target).square().sum(Kind::Float) * (t as f64);
            let grads = [a.detach() * 6.0, (b.detach() - &target) * (2.0 * t as f64)];
            let step = adam.minimize(&loss, false);
            let norm = grads
                .iter()
                .map(|g| g.square().sum(Kind::Float).double_value(&[]))
                .sum::<f64>()
                .sqrt();
            assert!(
                (step.grad_norm_value() - norm).abs() < 1e-4 * norm,
                "{} vs {norm}",
                step.grad_norm_value()
            );
            let scale = if norm > c.clip { c.clip / norm } else { 1.0 };
            for i in 0..2 {
                let g = &grads[i] * scale;
                m[i] = &m[i] * c.beta1 + &g * (1.0 - c.beta1);
                v[i] = &v[i] * c.beta2 + g.square() * (1.0 - c.beta2);
                let m_hat = &m[i] / (1.0 - c.beta1.powi(t));
                let v_hat = &v[i] / (1.0 - c.beta2.powi(t));
                expect[i] = &expect[i] - m_hat / (v_hat.sqrt() + c.eps) * c.lr;
            }
        }
        assert_eq!(adam.steps(), 4);
        for (got, want) in [&a, &b].into_iter().zip(&expect) {
            let diff = (got.detach() - want).abs().max().double_value(&[]);
            assert!(
                diff < 1e-5,
                "fused Adam is {diff} away from the written-out update"
            );
        }
    }
}
