//! Symlog squashing and the two-hot symlog distribution of the reward head and the critic.
//!
//! `symlog(x) = sign(x) ln(1 + |x|)` compresses large magnitudes; `symexp` inverts it. A
//! two-hot target puts the weight of a value on the two bins (in symlog space) that bracket
//! it, so that the expectation over bins recovers the value exactly; the loss is the cross
//! entropy of the predicted bin distribution against that target.

use tch::{Kind, Tensor};

/// Lower and upper end of the bins, in symlog space (the reference's -20 .. 20).
pub const BIN_LOW: f64 = -20.0;
pub const BIN_HIGH: f64 = 20.0;

pub fn symlog(x: &Tensor) -> Tensor {
    x.sign() * x.abs().log1p()
}

pub fn symexp(x: &Tensor) -> Tensor {
    x.sign() * x.abs().expm1()
}

/// `bins` equally spaced bins in [BIN_LOW, BIN_HIGH] on one device.
pub struct TwoHot {
    bins: Tensor,
}

impl TwoHot {
    pub fn new(bins: usize, device: tch::Device) -> TwoHot {
        TwoHot {
            bins: Tensor::linspace(BIN_LOW, BIN_HIGH, bins as i64, (Kind::Float, device)),
        }
    }

    pub fn num_bins(&self) -> i64 {
        self.bins.size()[0]
    }

    /// Bracketing bin indices `[.., 2]` (int64) and their weights `[.., 2]` for values `[..]`.
    fn bracket(&self, value: &Tensor) -> (Tensor, Tensor) {
        let k = self.num_bins();
        let x = symlog(value).unsqueeze(-1);
        let below = (self
            .bins
            .le_tensor(&x)
            .sum_dim_intlist(-1, false, Kind::Int64)
            - 1)
        .clamp(0, k - 1);
        let above = (k - self
            .bins
            .gt_tensor(&x)
            .sum_dim_intlist(-1, false, Kind::Int64))
        .clamp(0, k - 1);
        let x = x.squeeze_dim(-1);
        let equal = below.eq_tensor(&above);
        let one = Tensor::ones_like(&x);
        let to_below = one.where_self(
            &equal,
            &(self.bins.index_select(0, &below.flatten(0, -1)).view_as(&x) - &x).abs(),
        );
        let to_above = one.where_self(
            &equal,
            &(self.bins.index_select(0, &above.flatten(0, -1)).view_as(&x) - &x).abs(),
        );
        let total = &to_below + &to_above;
        let weights = Tensor::stack(&[&to_above / &total, &to_below / &total], -1);
        (Tensor::stack(&[below, above], -1), weights)
    }

    /// The two-hot target distribution `[.., bins]` of values `[..]`.
    pub fn encode(&self, value: &Tensor) -> Tensor {
        let (index, weight) = self.bracket(value);
        let mut shape = value.size();
        shape.push(self.num_bins());
        Tensor::zeros(&shape, (Kind::Float, value.device())).scatter_add(-1, &index, &weight)
    }

    /// The expected value of the bin distribution given by `logits` `[.., bins]`.
    pub fn decode(&self, logits: &Tensor) -> Tensor {
        let probs = logits.softmax(-1, Kind::Float);
        symexp(&(probs * &self.bins).sum_dim_intlist(-1, false, Kind::Float))
    }

    /// `-log p(value)` under the two-hot distribution: cross entropy against the target.
    pub fn loss(&self, logits: &Tensor, value: &Tensor) -> Tensor {
        let (index, weight) = self.bracket(value);
        let log_probs = logits.log_softmax(-1, Kind::Float);
        -(log_probs.gather(-1, &index, false) * weight).sum_dim_intlist(-1, false, Kind::Float)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(t: &Tensor) -> Vec<f32> {
        Vec::<f32>::try_from(t.flatten(0, -1)).unwrap()
    }

    #[test]
    fn symexp_inverts_symlog() {
        let x = Tensor::from_slice(&[-1000.0f32, -3.5, -1.0, 0.0, 0.25, 1.0, 42.0, 1e4]);
        let back = symexp(&symlog(&x));
        for (a, b) in values(&back).iter().zip(values(&x)) {
            assert!((a - b).abs() <= 1e-5 * b.abs().max(1.0), "{a} vs {b}");
        }
        assert!((values(&symlog(&x))[5] - 2f32.ln()).abs() < 1e-6);
    }

    #[test]
    fn two_hot_encode_then_decode_returns_the_value() {
        let twohot = TwoHot::new(255, tch::Device::Cpu);
        let x = Tensor::from_slice(&[-250.0f32, -1.3, 0.0, 0.7, 3.0, 99.0]);
        let target = twohot.encode(&x);
        // At most two bins are non-zero and the weights sum to one.
        let nonzero = values(&target.gt(0.0).sum_dim_intlist(-1, false, Kind::Float));
        assert!(
            nonzero.iter().all(|n| *n >= 1.0 && *n <= 2.0),
            "{nonzero:?}"
        );
        let sums = values(&target.sum_dim_intlist(-1, false, Kind::Float));
        assert!(sums.iter().all(|s| (s - 1.0).abs() < 1e-6));
        // Decoding the target (as probabilities) gives the value back.
        let decoded = values(&twohot.decode(&target.log()));
        for (d, v) in decoded.iter().zip(values(&x)) {
            assert!((d - v).abs() <= 1e-3 * v.abs().max(1.0), "{d} vs {v}");
        }
    }

    #[test]
    fn two_hot_loss_is_the_cross_entropy_against_the_target() {
        let twohot = TwoHot::new(5, tch::Device::Cpu);
        let logits = Tensor::from_slice(&[0.1f32, -0.3, 0.5, 2.0, -1.0]).view([1, 5]);
        let x = Tensor::from_slice(&[1.7f32]);
        let expected = -(twohot.encode(&x) * logits.log_softmax(-1, Kind::Float)).sum(Kind::Float);
        let loss = twohot.loss(&logits, &x);
        assert!((loss.double_value(&[0]) - expected.double_value(&[])).abs() < 1e-6);
    }

    #[test]
    fn values_beyond_the_bins_go_to_the_edge_bin() {
        let twohot = TwoHot::new(5, tch::Device::Cpu);
        let target = twohot.encode(&Tensor::from_slice(&[1e30f32]));
        assert_eq!(values(&target), vec![0.0, 0.0, 0.0, 0.0, 1.0]);
    }
}
