//! Named parameters of one component and the reference's initialisers.
//!
//! Modules keep shallow clones of their tensors (same storage), so an optimizer step or a
//! checkpoint load into the `ParamSet` is what the module computes with.

use tch::{Device, Kind, Tensor};

use crate::noise::Noise;

/// The trainable tensors of one component (`wm`, `actor`, ...), in creation order, with
/// `/`-separated names relative to the component.
#[derive(Default)]
pub struct ParamSet {
    entries: Vec<(String, Tensor)>,
}

impl ParamSet {
    pub fn named(&self) -> &[(String, Tensor)] {
        &self.entries
    }

    pub fn tensors(&self) -> Vec<Tensor> {
        self.entries
            .iter()
            .map(|(_, t)| t.shallow_clone())
            .collect()
    }

    /// Copies `other`'s values into these tensors (same names and shapes, e.g. a slow copy).
    pub fn copy_from(&self, other: &ParamSet) {
        let _guard = tch::no_grad_guard();
        for ((_, dst), (_, src)) in self.entries.iter().zip(&other.entries) {
            dst.shallow_clone().copy_(src);
        }
    }

    /// `self = (1 - fraction) * self + fraction * other`, tensor by tensor.
    pub fn lerp_toward(&self, other: &ParamSet, fraction: f64) {
        let _guard = tch::no_grad_guard();
        for ((_, dst), (_, src)) in self.entries.iter().zip(&other.entries) {
            let _ = dst.shallow_clone().lerp_(src, fraction);
        }
    }
}

/// How a weight is drawn, after `nets.py: Initializer` of the reference (fan = average of
/// fan-in and fan-out).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WeightInit {
    /// Truncated normal on [-2, 2] with std `sqrt(scale / fan) / 0.8796`.
    Normal,
    /// Uniform on `±sqrt(3 scale / fan)`.
    Uniform,
    /// All zeros (the reference's `outscale = 0`, e.g. reward head and critic outputs).
    Zeros,
}

/// Creates parameters under a name prefix, drawing from the initialisation stream.
pub struct Init<'a> {
    params: &'a mut ParamSet,
    noise: &'a mut Noise,
    prefix: String,
    device: Device,
}

impl<'a> Init<'a> {
    pub fn new(params: &'a mut ParamSet, noise: &'a mut Noise, device: Device) -> Init<'a> {
        Init {
            params,
            noise,
            prefix: String::new(),
            device,
        }
    }

    /// An initialiser whose names are prefixed with `name/`.
    pub fn sub(&mut self, name: &str) -> Init<'_> {
        Init {
            params: &mut *self.params,
            noise: &mut *self.noise,
            prefix: format!("{}{name}/", self.prefix),
            device: self.device,
        }
    }

    fn add(&mut self, name: &str, value: Tensor) -> Tensor {
        let tensor = value.to_device(self.device).set_requires_grad(true);
        self.params
            .entries
            .push((format!("{}{name}", self.prefix), tensor.shallow_clone()));
        tensor
    }

    /// A weight of `shape` with the given fans, drawn by `init` and multiplied by `scale`.
    pub fn weight(
        &mut self,
        name: &str,
        shape: &[i64],
        fan_in: i64,
        fan_out: i64,
        init: WeightInit,
        scale: f64,
    ) -> Tensor {
        let fan = (fan_in + fan_out) as f64 / 2.0;
        let value = match init {
            WeightInit::Zeros => Tensor::zeros(shape, (Kind::Float, Device::Cpu)),
            _ if scale == 0.0 => Tensor::zeros(shape, (Kind::Float, Device::Cpu)),
            WeightInit::Normal => {
                let std = (scale / fan).sqrt() / 0.879_625_661_034_239_8;
                self.noise.truncated_normal(shape) * std
            }
            WeightInit::Uniform => {
                let limit = (3.0 * scale / fan).sqrt();
                (self.noise.uniform(shape, Device::Cpu) * 2.0 - 1.0) * limit
            }
        };
        self.add(name, value)
    }

    pub fn zeros(&mut self, name: &str, shape: &[i64]) -> Tensor {
        self.add(name, Tensor::zeros(shape, (Kind::Float, Device::Cpu)))
    }

    pub fn ones(&mut self, name: &str, shape: &[i64]) -> Tensor {
        self.add(name, Tensor::ones(shape, (Kind::Float, Device::Cpu)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn initialisers_have_the_reference_scale_and_names() {
        let mut params = ParamSet::default();
        let mut noise = Noise::for_init(0);
        let mut init = Init::new(&mut params, &mut noise, Device::Cpu);
        let mut layer = init.sub("h0");
        let normal = layer.weight("weight", &[256, 512], 512, 256, WeightInit::Normal, 1.0);
        let uniform = layer.weight("out", &[256, 512], 512, 256, WeightInit::Uniform, 1.0);
        let zeros = layer.weight("zero", &[3, 3], 3, 3, WeightInit::Uniform, 0.0);
        let fan = (512.0f64 + 256.0) / 2.0;
        // Truncated at 2 std of the underlying normal; std of a [-2, 2] truncated normal is
        // 0.8796 times the underlying one, which the initialiser divides out.
        let std = normal.std(true).double_value(&[]);
        assert!((std - (1.0 / fan).sqrt()).abs() < 0.03 * std, "std {std}");
        let limit = (3.0 / fan).sqrt();
        assert!(uniform.abs().max().double_value(&[]) <= limit);
        assert_eq!(zeros.abs().sum(Kind::Float).double_value(&[]), 0.0);
        let names: Vec<_> = params.named().iter().map(|(n, _)| n.clone()).collect();
        assert_eq!(names, ["h0/weight", "h0/out", "h0/zero"]);
        assert!(params.named()[0].1.requires_grad());
    }
}
