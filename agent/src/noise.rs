//! The agent's own random numbers: a counter-based ChaCha stream, so that randomness is
//! reproducible per agent (no process-global torch RNG), survives a checkpoint and does not
//! depend on what else runs in the process.
//!
//! Training draws from the stream `(seed, update index)`, so an update's randomness is a
//! function of the seed and the step counter alone and a resumed run continues the same
//! curve. Acting draws from its own stream, whose position is saved in checkpoints.

use rand_chacha::rand_core::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::{Device, Tensor};

/// Stream index reserved for acting; training uses `update index + 1`.
const ACT_STREAM: u64 = 0;
/// Stream index of parameter initialisation.
const INIT_STREAM: u64 = u64::MAX;

pub struct Noise {
    rng: ChaCha8Rng,
}

impl Noise {
    /// The noise of training update `update` (0-based) of a run seeded with `seed`.
    pub fn for_update(seed: u64, update: u64) -> Noise {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(update + 1);
        Noise { rng }
    }

    /// The acting stream of `seed`, at `position` (words drawn so far).
    pub fn for_acting(seed: u64, position: u128) -> Noise {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(ACT_STREAM);
        rng.set_word_pos(position);
        Noise { rng }
    }

    /// The stream that initialises the parameters of an agent seeded with `seed`.
    pub fn for_init(seed: u64) -> Noise {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(INIT_STREAM);
        Noise { rng }
    }

    /// Words drawn so far (restores the stream with `for_acting`).
    pub fn position(&self) -> u128 {
        self.rng.get_word_pos()
    }

    /// A uniform float in the open interval (0, 1).
    fn open_unit(&mut self) -> f32 {
        ((self.rng.next_u32() >> 8) as f32 + 0.5) * (1.0 / (1u32 << 24) as f32)
    }

    /// Uniform values in (0, 1) of `shape`, on `device`.
    pub fn uniform(&mut self, shape: &[i64], device: Device) -> Tensor {
        let n: i64 = shape.iter().product();
        let values: Vec<f32> = (0..n).map(|_| self.open_unit()).collect();
        Tensor::from_slice(&values).view(shape).to_device(device)
    }

    /// A pair of independent standard normal values (Box-Muller).
    fn normal_pair(&mut self) -> (f32, f32) {
        let radius = (-2.0 * self.open_unit().ln()).sqrt();
        let angle = std::f32::consts::TAU * self.open_unit();
        (radius * angle.cos(), radius * angle.sin())
    }

    /// Standard normal values of `shape`, on `device`.
    pub fn normal(&mut self, shape: &[i64], device: Device) -> Tensor {
        let n = shape.iter().product::<i64>() as usize;
        let mut values = Vec::with_capacity(n + 1);
        while values.len() < n {
            let (a, b) = self.normal_pair();
            values.extend([a, b]);
        }
        values.truncate(n);
        Tensor::from_slice(&values).view(shape).to_device(device)
    }

    /// Standard normal values conditioned on [-2, 2] (rejection), of `shape`, on the CPU.
    pub fn truncated_normal(&mut self, shape: &[i64]) -> Tensor {
        let n = shape.iter().product::<i64>() as usize;
        let mut values = Vec::with_capacity(n + 1);
        while values.len() < n {
            let (a, b) = self.normal_pair();
            values.extend([a, b].into_iter().filter(|v| v.abs() <= 2.0));
        }
        values.truncate(n);
        Tensor::from_slice(&values).view(shape)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn update_noise_depends_only_on_seed_and_update_index() {
        let a = Noise::for_update(7, 3).uniform(&[4], Device::Cpu);
        let b = Noise::for_update(7, 3).uniform(&[4], Device::Cpu);
        let c = Noise::for_update(7, 4).uniform(&[4], Device::Cpu);
        assert!(a.equal(&b));
        assert!(!a.equal(&c));
    }

    #[test]
    fn acting_stream_resumes_from_its_position() {
        let mut first = Noise::for_acting(1, 0);
        let _ = first.uniform(&[5], Device::Cpu);
        let mut resumed = Noise::for_acting(1, first.position());
        assert!(first
            .normal(&[3], Device::Cpu)
            .equal(&resumed.normal(&[3], Device::Cpu)));
    }

    #[test]
    fn uniform_is_strictly_inside_zero_one_and_normal_is_standard() {
        let mut noise = Noise::for_update(0, 0);
        let u = noise.uniform(&[10000], Device::Cpu);
        assert!(u.min().double_value(&[]) > 0.0 && u.max().double_value(&[]) < 1.0);
        let z = noise.normal(&[20000], Device::Cpu);
        assert!(z.mean(tch::Kind::Float).double_value(&[]).abs() < 0.03);
        assert!((z.std(true).double_value(&[]) - 1.0).abs() < 0.03);
    }
}
