//! The agent's own random numbers: a counter-based ChaCha stream, so that randomness is
//! reproducible per agent (no process-global torch RNG), survives a checkpoint and does not
//! depend on what else runs in the process.
//!
//! Training draws from the stream `(seed, update index)`, so an update's randomness is a
//! function of the seed and the step counter alone and a resumed run continues the same
//! curve. Acting draws from its own stream, whose position is saved in checkpoints.

use rand_chacha::rand_core::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::{Device, Kind, Tensor};

/// Stream index reserved for acting; training uses `update index + 1`.
const ACT_STREAM: u64 = 0;
/// Stream index of parameter initialisation.
const INIT_STREAM: u64 = u64::MAX;

pub struct Noise {
    rng: ChaCha8Rng,
    /// Draw `uniform` and `normal` tensors on their device (see [`Noise::on_device`]).
    on_device: bool,
}

/// One round of a 32-bit integer hash (Wellons' "lowbias32": xor-shifts and two odd
/// multipliers, a bijection of [0, 2^32)), on int64 tensors holding values in [0, 2^32).
/// The products are split in 16-bit halves so that no int64 product overflows.
fn hash32(x: &Tensor) -> Tensor {
    const LOW: i64 = 0xffff;
    const WORD: i64 = 0xffff_ffff;
    let mul = |x: &Tensor, c: i64| -> Tensor {
        let low = x.bitwise_and(LOW) * c;
        let high = (x.bitwise_right_shift_tensor_scalar(16) * c)
            .bitwise_and(LOW)
            .bitwise_left_shift_tensor_scalar(16);
        (low + high).bitwise_and(WORD)
    };
    let x = x.bitwise_xor_tensor(&x.bitwise_right_shift_tensor_scalar(16));
    let x = mul(&x, 0x7feb_352d);
    let x = x.bitwise_xor_tensor(&x.bitwise_right_shift_tensor_scalar(15));
    let x = mul(&x, 0x846c_a68b);
    x.bitwise_xor_tensor(&x.bitwise_right_shift_tensor_scalar(16))
}

impl Noise {
    /// The noise of training update `update` (0-based) of a run seeded with `seed`.
    pub fn for_update(seed: u64, update: u64) -> Noise {
        Noise::stream(seed, update + 1)
    }

    /// Stream `stream` of `seed`, at its start, drawn on the host.
    fn stream(seed: u64, stream: u64) -> Noise {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(stream);
        Noise {
            rng,
            on_device: false,
        }
    }

    /// The acting stream of `seed`, at `position` (words drawn so far).
    pub fn for_acting(seed: u64, position: u128) -> Noise {
        let mut noise = Noise::stream(seed, ACT_STREAM);
        noise.rng.set_word_pos(position);
        noise
    }

    /// The stream that initialises the parameters of an agent seeded with `seed`.
    pub fn for_init(seed: u64) -> Noise {
        Noise::stream(seed, INIT_STREAM)
    }

    /// With `on_device`, `uniform` and `normal` compute their values on the tensor's device
    /// (a counter-based hash of each element's index, keyed by two words of this stream per
    /// call) instead of drawing every value on the host and copying it: the same function of
    /// the stream's position, a different sequence of values. For a GPU, where the host
    /// draw and its copy would make every update wait; on a CPU the host draw is faster.
    pub fn on_device(mut self, on_device: bool) -> Noise {
        self.on_device = on_device;
        self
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
        if self.on_device {
            return self.device_uniform(n, device).view(shape);
        }
        let values: Vec<f32> = (0..n).map(|_| self.open_unit()).collect();
        Tensor::from_slice(&values).view(shape).to_device(device)
    }

    /// `n` uniform values in (0, 1) computed on `device`: element i is two keyed rounds of
    /// `hash32` of i, its top 24 bits centred in their cell (as `open_unit`).
    fn device_uniform(&mut self, n: i64, device: Device) -> Tensor {
        assert!(
            n < 1 << 32,
            "{n} values: more than one 32-bit counter space"
        );
        let (k1, k2) = (self.rng.next_u32() as i64, self.rng.next_u32() as i64);
        let index = Tensor::arange(n, (Kind::Int64, device));
        let bits = hash32(&(hash32(&index.bitwise_xor(k1)).bitwise_xor(k2)));
        (bits
            .bitwise_right_shift_tensor_scalar(8)
            .to_kind(Kind::Float)
            + 0.5)
            * (1.0 / (1u32 << 24) as f64)
    }

    /// A pair of independent standard normal values (Box-Muller).
    fn normal_pair(&mut self) -> (f32, f32) {
        let radius = (-2.0 * self.open_unit().ln()).sqrt();
        let angle = std::f32::consts::TAU * self.open_unit();
        (radius * angle.cos(), radius * angle.sin())
    }

    /// Standard normal values of `shape`, on `device`.
    pub fn normal(&mut self, shape: &[i64], device: Device) -> Tensor {
        if self.on_device {
            // Box-Muller on the device: radius from one uniform, angle from another.
            let n: i64 = shape.iter().product();
            let radius = (self.device_uniform(n, device).log() * -2.0).sqrt();
            let angle = self.device_uniform(n, device) * std::f64::consts::TAU;
            return (radius * angle.cos()).view(shape);
        }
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
    fn hash32_on_tensors_is_lowbias32_in_wrapping_u32_arithmetic() {
        fn lowbias32(mut x: u32) -> u32 {
            x ^= x >> 16;
            x = x.wrapping_mul(0x7feb_352d);
            x ^= x >> 15;
            x = x.wrapping_mul(0x846c_a68b);
            x ^ (x >> 16)
        }
        let inputs: Vec<u32> = [
            0u32,
            1,
            2,
            0xffff,
            0x1_0000,
            0x7fff_ffff,
            0x8000_0000,
            u32::MAX,
        ]
        .into_iter()
        .chain((0..1000u32).map(|i| i.wrapping_mul(0x9e37_79b9)))
        .collect();
        let tensor = Tensor::from_slice(&inputs.iter().map(|&x| x as i64).collect::<Vec<_>>());
        let got = Vec::<i64>::try_from(hash32(&tensor)).unwrap();
        let want: Vec<i64> = inputs.iter().map(|&x| lowbias32(x) as i64).collect();
        assert_eq!(got, want);
    }

    #[test]
    fn device_noise_is_a_function_of_the_stream_and_uniform_and_normal() {
        let draw = |seed, update| {
            let mut noise = Noise::for_update(seed, update).on_device(true);
            (
                noise.uniform(&[200, 250], Device::Cpu),
                noise.normal(&[200, 250], Device::Cpu),
            )
        };
        let (u, z) = draw(7, 3);
        let (u_again, z_again) = draw(7, 3);
        assert!(u.equal(&u_again) && z.equal(&z_again));
        assert!(!u.equal(&draw(7, 4).0) && !u.equal(&draw(8, 3).0));
        assert_eq!((u.size(), u.kind()), (vec![200, 250], Kind::Float));
        let value = |t: Tensor| t.double_value(&[]);
        assert!(value(u.min()) > 0.0 && value(u.max()) < 1.0);
        // 50k values: moments within a few standard errors, every tenth of (0, 1) filled
        // evenly, and neighbours uncorrelated (the counter is hashed, not stepped).
        let flat = u.flatten(0, -1);
        assert!((value(flat.mean(Kind::Float)) - 0.5).abs() < 0.005);
        assert!((value(flat.var(true)) - 1.0 / 12.0).abs() < 0.003);
        let deciles = (&flat * 10.0)
            .floor()
            .to_kind(Kind::Int64)
            .bincount::<Tensor>(None, 10);
        let counts = Vec::<i64>::try_from(deciles).unwrap();
        assert!(counts.iter().all(|c| (c - 5000).abs() < 300), "{counts:?}");
        let a = flat.narrow(0, 0, 49_999) - 0.5;
        let b = flat.narrow(0, 1, 49_999) - 0.5;
        let correlation = value((&a * &b).mean(Kind::Float)) * 12.0;
        assert!(correlation.abs() < 0.02, "lag-1 correlation {correlation}");
        let z = z.flatten(0, -1);
        assert!(value(z.mean(Kind::Float)).abs() < 0.02);
        assert!((value(z.std(true)) - 1.0).abs() < 0.02);
        let tail = value(z.abs().gt(1.96).to_kind(Kind::Float).mean(Kind::Float));
        assert!((tail - 0.05).abs() < 0.005, "P(|z| > 1.96) = {tail}");
        // Two calls of one stream draw different values.
        let mut noise = Noise::for_update(0, 0).on_device(true);
        let first = noise.uniform(&[64], Device::Cpu);
        assert!(!first.equal(&noise.uniform(&[64], Device::Cpu)));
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
