//! The data an agent consumes: `Batch` (B sequences of T steps, for training) and `Obs` (one
//! step of N environments, for acting). Both are plain CPU struct-of-arrays without tch types,
//! so that replay and actors build them cheaply; each field becomes one tensor with one copy.
//!
//! Step convention (DESIGN.md section 4): `action[t]` is the action that led to step t (the
//! reference's `prev_action`; zeros where `is_first`), `reward[t]` the reward received on
//! arriving at step t. DreamerV3 stores the action chosen *at* a step and shifts it by one in
//! the world model loss; storing it already shifted means a sequence that starts mid-episode
//! still has its first action.

use tch::{Device, Kind, Tensor};

use crate::config::AgentConfig;
use crate::error::BatchError;

/// Height and width of every image (DESIGN.md: 64x64 RGB).
pub const IMAGE_SIZE: usize = 64;
/// Channels of every image.
pub const IMAGE_CHANNELS: usize = 3;
const PIXELS: usize = IMAGE_SIZE * IMAGE_SIZE * IMAGE_CHANNELS;

/// B sequences of T consecutive steps, row-major `[B, T, ...]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    pub b: usize,
    pub t: usize,
    pub proprio_size: usize,
    pub action_size: usize,
    /// `[B, T, 64, 64, 3]`, HWC.
    pub image: Vec<u8>,
    /// `[B, T, P]`.
    pub proprio: Vec<f32>,
    /// `[B, T, A]`: the action that led to the step; zeros where `is_first`.
    pub action: Vec<f32>,
    /// `[B, T]`: the reward received on arriving at the step.
    pub reward: Vec<f32>,
    /// `[B, T]`, 0 or 1.
    pub is_first: Vec<u8>,
    /// `[B, T]`, 0 or 1.
    pub is_last: Vec<u8>,
    /// `[B, T]`, 0 or 1: the episode ended for good (not a time limit).
    pub is_terminal: Vec<u8>,
}

/// A batch on the agent's device: images stay u8 until the encoder.
pub struct BatchTensors {
    pub image: Tensor,
    pub proprio: Tensor,
    pub action: Tensor,
    pub reward: Tensor,
    pub is_first: Tensor,
    pub is_terminal: Tensor,
    /// `[T]`, read on the host from the batch itself: whether any sequence has `is_first` at
    /// step t. `observe` skips the reset arithmetic where none has, without reading the
    /// device tensor back.
    pub starts: Vec<bool>,
}

impl Batch {
    /// An all-zero batch (every `is_first` at t = 0 set) of the given shape.
    pub fn zeros(b: usize, t: usize, proprio_size: usize, action_size: usize) -> Batch {
        let mut is_first = vec![0u8; b * t];
        for row in 0..b {
            is_first[row * t] = 1;
        }
        Batch {
            b,
            t,
            proprio_size,
            action_size,
            image: vec![0; b * t * PIXELS],
            proprio: vec![0.0; b * t * proprio_size],
            action: vec![0.0; b * t * action_size],
            reward: vec![0.0; b * t],
            is_first,
            is_last: vec![0; b * t],
            is_terminal: vec![0; b * t],
        }
    }

    /// Checks every field's length against `b`, `t` and the sizes, that float fields are
    /// finite and flags are 0 or 1.
    pub fn validate(&self) -> Result<(), BatchError> {
        if self.b == 0 {
            return Err(BatchError::Empty { field: "b" });
        }
        if self.t == 0 {
            return Err(BatchError::Empty { field: "t" });
        }
        let (b, t) = (self.b, self.t);
        let steps = format!("B={b} x T={t}");
        check_len("image", self.image.len(), b * t * PIXELS, || {
            format!("{steps} x {IMAGE_SIZE} x {IMAGE_SIZE} x {IMAGE_CHANNELS}")
        })?;
        check_len(
            "proprio",
            self.proprio.len(),
            b * t * self.proprio_size,
            || format!("{steps} x proprio_size={}", self.proprio_size),
        )?;
        check_len(
            "action",
            self.action.len(),
            b * t * self.action_size,
            || format!("{steps} x action_size={}", self.action_size),
        )?;
        check_len("reward", self.reward.len(), b * t, || steps.clone())?;
        check_len("is_first", self.is_first.len(), b * t, || steps.clone())?;
        check_len("is_last", self.is_last.len(), b * t, || steps.clone())?;
        check_len("is_terminal", self.is_terminal.len(), b * t, || {
            steps.clone()
        })?;
        check_finite("proprio", &self.proprio)?;
        check_finite("action", &self.action)?;
        check_finite("reward", &self.reward)?;
        check_binary("is_first", &self.is_first)?;
        check_binary("is_last", &self.is_last)?;
        check_binary("is_terminal", &self.is_terminal)?;
        Ok(())
    }

    /// `validate` plus the sizes the agent was configured with.
    pub fn validate_for(&self, config: &AgentConfig) -> Result<(), BatchError> {
        check_size("proprio_size", self.proprio_size, config.proprio_size)?;
        check_size("action_size", self.action_size, config.action_size)?;
        self.validate()
    }

    /// One copy per field onto `device`; call `validate` first.
    pub fn to_tensors(&self, device: Device) -> BatchTensors {
        let (b, t) = (self.b as i64, self.t as i64);
        let s = IMAGE_SIZE as i64;
        let flags = |v: &[u8]| {
            Tensor::from_slice(v)
                .view([b, t])
                .to_device(device)
                .to_kind(Kind::Float)
        };
        BatchTensors {
            image: Tensor::from_slice(&self.image)
                .view([b, t, s, s, IMAGE_CHANNELS as i64])
                .to_device(device),
            proprio: Tensor::from_slice(&self.proprio)
                .view([b, t, self.proprio_size as i64])
                .to_device(device),
            action: Tensor::from_slice(&self.action)
                .view([b, t, self.action_size as i64])
                .to_device(device),
            reward: Tensor::from_slice(&self.reward)
                .view([b, t])
                .to_device(device),
            is_first: flags(&self.is_first),
            is_terminal: flags(&self.is_terminal),
            starts: (0..self.t)
                .map(|step| (0..self.b).any(|row| self.is_first[row * self.t + step] != 0))
                .collect(),
        }
    }
}

/// One step of N environments, for `Agent::policy`.
#[derive(Debug, Clone, PartialEq)]
pub struct Obs {
    pub n: usize,
    /// `[N, 64, 64, 3]`, HWC.
    pub image: Vec<u8>,
    /// `[N, P]`.
    pub proprio: Vec<f32>,
    /// `[N]`: the reward received on arriving at this step (an input under task conditioning).
    pub reward: Vec<f32>,
    /// `[N]`, 0 or 1: the env was reset; its policy state starts over.
    pub is_first: Vec<u8>,
}

impl Obs {
    /// Checks lengths against `n` and the agent's proprio size, finiteness and flags.
    pub fn validate_for(&self, config: &AgentConfig) -> Result<(), BatchError> {
        let n = self.n;
        if n == 0 {
            return Err(BatchError::Empty { field: "n" });
        }
        let p = config.proprio_size;
        check_len("image", self.image.len(), n * PIXELS, || {
            format!("N={n} x {IMAGE_SIZE} x {IMAGE_SIZE} x {IMAGE_CHANNELS}")
        })?;
        check_len("proprio", self.proprio.len(), n * p, || {
            format!("N={n} x proprio_size={p}")
        })?;
        check_len("reward", self.reward.len(), n, || format!("N={n}"))?;
        check_len("is_first", self.is_first.len(), n, || format!("N={n}"))?;
        check_finite("proprio", &self.proprio)?;
        check_finite("reward", &self.reward)?;
        check_binary("is_first", &self.is_first)?;
        Ok(())
    }

    /// One copy per field onto `device`; call `validate_for` first.
    pub fn to_tensors(&self, device: Device) -> ObsTensors {
        let (n, s) = (self.n as i64, IMAGE_SIZE as i64);
        ObsTensors {
            image: Tensor::from_slice(&self.image)
                .view([n, s, s, IMAGE_CHANNELS as i64])
                .to_device(device),
            proprio: Tensor::from_slice(&self.proprio)
                .view([n, self.proprio.len() as i64 / n])
                .to_device(device),
            reward: Tensor::from_slice(&self.reward).to_device(device),
            is_first: Tensor::from_slice(&self.is_first)
                .to_device(device)
                .to_kind(Kind::Float),
        }
    }
}

/// An `Obs` on the agent's device: images stay u8 until the encoder.
pub struct ObsTensors {
    /// `[N, 64, 64, 3]`, u8.
    pub image: Tensor,
    /// `[N, P]`.
    pub proprio: Tensor,
    /// `[N]`.
    pub reward: Tensor,
    /// `[N]`, 0/1 floats.
    pub is_first: Tensor,
}

fn check_len(
    field: &'static str,
    actual: usize,
    expected: usize,
    layout: impl FnOnce() -> String,
) -> Result<(), BatchError> {
    if actual == expected {
        Ok(())
    } else {
        Err(BatchError::Length {
            field,
            expected,
            actual,
            layout: layout(),
        })
    }
}

fn check_size(field: &'static str, actual: usize, expected: usize) -> Result<(), BatchError> {
    if actual == expected {
        Ok(())
    } else {
        Err(BatchError::Size {
            field,
            expected,
            actual,
        })
    }
}

fn check_finite(field: &'static str, values: &[f32]) -> Result<(), BatchError> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(index) => Err(BatchError::NonFinite {
            field,
            index,
            value: values[index],
        }),
    }
}

fn check_binary(field: &'static str, values: &[u8]) -> Result<(), BatchError> {
    match values.iter().position(|v| *v > 1) {
        None => Ok(()),
        Some(index) => Err(BatchError::NotBinary {
            field,
            index,
            value: values[index],
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_batch_is_valid_and_converts_to_the_declared_shapes() {
        let batch = Batch::zeros(2, 3, 4, 5);
        batch.validate().unwrap();
        let t = batch.to_tensors(Device::Cpu);
        assert_eq!(t.image.size(), [2, 3, 64, 64, 3]);
        assert_eq!(t.image.kind(), Kind::Uint8);
        assert_eq!(t.proprio.size(), [2, 3, 4]);
        assert_eq!(t.action.size(), [2, 3, 5]);
        assert_eq!(t.reward.size(), [2, 3]);
        assert_eq!(t.is_first.sum(Kind::Float).double_value(&[]), 2.0);
        assert_eq!(t.starts, [true, false, false]);
    }

    #[test]
    fn the_host_start_flags_are_the_columns_of_is_first_with_any_start() {
        let mut batch = Batch::zeros(3, 4, 0, 1);
        batch.is_first = vec![1, 0, 0, 0, 0, 0, 1, 0, 0, 0, 1, 0];
        let t = batch.to_tensors(Device::Cpu);
        let sums = Vec::<f32>::try_from(t.is_first.sum_dim_intlist(0, false, Kind::Float)).unwrap();
        assert_eq!(sums, [1.0, 0.0, 2.0, 0.0]);
        assert_eq!(t.starts, [true, false, true, false]);
    }

    #[test]
    fn short_field_names_the_field_and_both_lengths() {
        let mut batch = Batch::zeros(2, 3, 0, 2);
        batch.action.pop();
        let err = batch.validate().unwrap_err();
        assert_eq!(
            err.to_string(),
            "batch field 'action' has 11 values; expected 12 (B=2 x T=3 x action_size=2)"
        );
    }

    #[test]
    fn nan_reward_is_an_error_with_its_index() {
        let mut batch = Batch::zeros(2, 3, 0, 2);
        batch.reward[4] = f32::NAN;
        assert!(matches!(
            batch.validate(),
            Err(BatchError::NonFinite {
                field: "reward",
                index: 4,
                ..
            })
        ));
    }

    #[test]
    fn flag_other_than_zero_or_one_is_an_error() {
        let mut batch = Batch::zeros(1, 2, 0, 1);
        batch.is_terminal[1] = 7;
        assert!(matches!(
            batch.validate(),
            Err(BatchError::NotBinary {
                field: "is_terminal",
                index: 1,
                value: 7
            })
        ));
    }

    #[test]
    fn batch_for_another_action_size_is_an_error() {
        let config = AgentConfig::preset("tiny", &["action_size=3"]).unwrap();
        let err = Batch::zeros(1, 2, 0, 2).validate_for(&config).unwrap_err();
        assert_eq!(
            err.to_string(),
            "batch field 'action_size' is 2 but the agent was configured with 3"
        );
    }
}
