//! Adam with global-norm gradient clipping, as the reference's optax chain
//! `clip_by_global_norm(clip) -> scale_by_adam(eps) -> scale(-lr)`.
//!
//! Written out here (rather than tch's optimizer) so that its state (moments and step count)
//! can be checkpointed and a component can be left out entirely (a frozen component has no
//! gradients computed and no state touched). Gradients are taken with `run_backward` for this
//! optimizer's tensors only, so a loss that reaches other components' parameters (the actor
//! loss backpropagates through the world model and the critic) never leaks into them.

use tch::{Kind, Tensor};

use crate::config::OptimizerConfig;
use crate::params::ParamSet;

pub struct Adam {
    config: OptimizerConfig,
    params: Vec<Tensor>,
    /// First moments, one per parameter.
    pub m: Vec<Tensor>,
    /// Second moments, one per parameter.
    pub v: Vec<Tensor>,
    /// Updates applied (the bias-correction step).
    pub step: u64,
}

/// What one `minimize` call did.
pub struct Step {
    /// Global norm of the gradients before clipping.
    pub grad_norm: f64,
    /// False when the norm was not finite and the update was skipped.
    pub applied: bool,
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
        Adam {
            config: config.clone(),
            m: zeros(),
            v: zeros(),
            params,
            step: 0,
        }
    }

    /// Gradients of `loss` with respect to this optimizer's parameters (zeros for those the
    /// loss does not reach), then one clipped Adam update. `keep_graph` keeps the autograd
    /// graph for another loss that shares it.
    pub fn minimize(&mut self, loss: &Tensor, keep_graph: bool) -> Step {
        let grads = Tensor::run_backward(&[loss], &self.params, keep_graph, false);
        let grads: Vec<Tensor> = grads
            .into_iter()
            .zip(&self.params)
            .map(|(g, p)| if g.defined() { g } else { p.zeros_like() })
            .collect();
        self.apply(&grads)
    }

    fn apply(&mut self, grads: &[Tensor]) -> Step {
        let _guard = tch::no_grad_guard();
        let squares: Vec<Tensor> = grads.iter().map(|g| g.square().sum(Kind::Float)).collect();
        let grad_norm = Tensor::stack(&squares, 0)
            .sum(Kind::Float)
            .sqrt()
            .double_value(&[]);
        if !grad_norm.is_finite() {
            return Step {
                grad_norm,
                applied: false,
            };
        }
        let c = &self.config;
        let clip_scale = if c.clip > 0.0 && grad_norm > c.clip {
            c.clip / grad_norm
        } else {
            1.0
        };
        self.step += 1;
        let t = self.step as i32;
        let correction1 = 1.0 - c.beta1.powi(t);
        let correction2 = 1.0 - c.beta2.powi(t);
        // In place where torch allows it: three temporaries per tensor (g^2, the
        // denominator, the step) instead of seven.
        let (sqrt_c2, step_scale) = (correction2.sqrt(), -c.lr / correction1);
        for (((p, g), m), v) in self.params.iter().zip(grads).zip(&self.m).zip(&self.v) {
            let g = if clip_scale == 1.0 {
                g.shallow_clone()
            } else {
                g * clip_scale
            };
            let (mut p, mut m, mut v) = (p.shallow_clone(), m.shallow_clone(), v.shallow_clone());
            // m += (1 - b1)(g - m); v += (1 - b2)(g^2 - v).
            let _ = m.lerp_(&g, 1.0 - c.beta1);
            let _ = v.lerp_(&g.square(), 1.0 - c.beta2);
            let mut denom = v.sqrt();
            denom /= sqrt_c2;
            denom += c.eps;
            let mut step = &m / &denom;
            step *= step_scale;
            p += step;
        }
        Step {
            grad_norm,
            applied: true,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::noise::Noise;
    use crate::params::Init;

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
        assert!(step.applied);
        assert!((step.grad_norm - (4.0f64 + 16.0).sqrt()).abs() < 1e-5);
        // m_hat / sqrt(v_hat) = sign(g) on the first step; a zero gradient stays put.
        let moved = Vec::<f32>::try_from(&w.detach()).unwrap();
        assert!(
            (moved[0] - 0.1).abs() < 1e-5 && (moved[1] + 0.1).abs() < 1e-5 && moved[2] == 0.0,
            "{moved:?}"
        );
        assert_eq!(adam.step, 1);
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
        assert!(!step.applied);
        assert_eq!(adam.step, 0);
        assert_eq!(w.double_value(&[0]), 0.0);
    }
}
