//! The chunk: C consecutive steps of one environment, and the single byte layout that carries
//! it everywhere.
//!
//! Why this exists: an actor writes a chunk once and the same bytes are the iceoryx2 shm
//! payload, the gRPC `bytes` field and the on-disk log record (DESIGN.md section 4). One
//! layout means no re-encoding on the hot path, one checksum end to end (a chunk corrupted in
//! shared memory, on the wire or on disk fails the same CRC32C), and one decoder that turns
//! untrusted bytes into a validated [`Chunk`] or a [`ChunkError`] that names the problem.
//!
//! # Layout, version 1
//!
//! All integers and floats are little-endian. Offsets are in bytes from the start of the chunk.
//!
//! ```text
//! offset  size  field
//!      0     8  magic, the ASCII bytes "HRLCHUNK"
//!      8     4  u32 layout version (1)
//!     12     4  u32 CRC32C (Castagnoli) of bytes [16, total_len)
//!     16     8  u64 total_len: the whole chunk, this header included
//!     24     8  u64 actor_id
//!     32     8  u64 sequence: per actor, strictly increasing over the actor's chunks
//!     40     8  u64 first_env_step: index of this chunk's first step in its env's stream
//!     48     4  u32 env_index: which env of the actor's env vector
//!     52     4  u32 steps C (>= 1)
//!     56    12  u32 x 3 image shape (height, width, channels), must be (64, 64, 3)
//!     68     4  u32 proprio_size P (may be 0)
//!     72     4  u32 action_size A
//!     76     4  u32 task_len: bytes of the task section
//!     80  task_len  task section:
//!                 u32 name_len, name (UTF-8), u32 param_count,
//!                 param_count x (u32 key_len, key (UTF-8), f64 value), keys ascending
//! ```
//!
//! The bodies follow, struct-of-arrays, each starting at the next multiple of 8 (zero
//! padding), in this order, so every offset follows from C, P, A and task_len alone:
//!
//! ```text
//! image          u8  [C, 64, 64, 3]
//! proprio        f32 [C, P]
//! action         f32 [C, A]    each in [-1, 1]; the action that led to the step (zeros
//!                              where is_first), the convention of `hrl_agent::Batch`
//! reward         f32 [C]       received on arriving at the step
//! is_first       u8  [C]       0 or 1
//! is_last        u8  [C]       0 or 1
//! is_terminal    u8  [C]       0 or 1
//! episode_id     u64 [C]
//! policy_version u64 [C]
//! ```
//!
//! The 8-byte alignment lets a reader view the float and u64 arrays in place (shm, mmap).
//!
//! `first_env_step` is not in DESIGN.md's header list; it is here because the sampler
//! stitches sequences across chunk boundaries and must know that chunk B directly follows
//! chunk A of the same env (`B.first_env_step == A.first_env_step + A.steps`) rather than
//! guess it from arrival order, which a lost or rejected chunk would make wrong.

use crate::envelope::{
    get_f32s_into, get_u32, get_u64, get_u64s, put_f32s, put_u32, put_u64, put_u64s, Envelope,
    EnvelopeError,
};
#[cfg(test)]
use crate::envelope::{CRC_COVERS_FROM, CRC_OFFSET};
use std::collections::BTreeMap;

use thiserror::Error;

/// The first 8 bytes of every chunk.
pub const MAGIC: [u8; 8] = *b"HRLCHUNK";
/// The layout version this build writes and reads.
pub const LAYOUT_VERSION: u32 = 1;
/// Image shape (height, width, channels) of every step.
pub const IMAGE_SHAPE: [usize; 3] = [64, 64, 3];
/// Bytes of one step's image.
pub const IMAGE_BYTES: usize = IMAGE_SHAPE[0] * IMAGE_SHAPE[1] * IMAGE_SHAPE[2];
/// Bytes of the fixed part of the header; the task section starts here.
pub const FIXED_HEADER_BYTES: usize = 80;

/// The chunk's envelope (`crate::envelope`): magic, version, CRC, length.
const ENVELOPE: Envelope = Envelope {
    magic: MAGIC,
    version: LAYOUT_VERSION,
    header_bytes: FIXED_HEADER_BYTES,
};
const BODY_ALIGN: u64 = 8;

/// The task a chunk's steps were collected on: its name and parameters (e.g. `v_target`).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Task {
    pub name: String,
    pub params: BTreeMap<String, f64>,
}

/// C consecutive steps of one env, struct-of-arrays (DESIGN.md section 4).
///
/// Invariants, checked by [`Chunk::validate`] and by [`Chunk::decode`]: every per-step array
/// has C entries (`proprio` C x P, `action` C x A, `image` C x 64 x 64 x 3), floats are finite,
/// actions lie in [-1, 1], flags are 0 or 1, C >= 1.
#[derive(Clone, Debug, PartialEq)]
pub struct Chunk {
    pub actor_id: u64,
    pub env_index: u32,
    /// Per actor, strictly increasing; replay drops a (actor_id, sequence) it already has.
    pub sequence: u64,
    /// Index of this chunk's first step in its env's stream of steps.
    pub first_env_step: u64,
    pub task: Task,
    pub proprio_size: usize,
    pub action_size: usize,
    pub image: Vec<u8>,
    pub proprio: Vec<f32>,
    pub action: Vec<f32>,
    pub reward: Vec<f32>,
    pub is_first: Vec<u8>,
    pub is_last: Vec<u8>,
    pub is_terminal: Vec<u8>,
    pub episode_id: Vec<u64>,
    pub policy_version: Vec<u64>,
}

/// Why bytes are not a valid chunk. Every variant says what was found and what was expected.
#[derive(Debug, Clone, Error)]
pub enum ChunkError {
    #[error("chunk truncated: expected {expected} bytes, got {got}")]
    Truncated { expected: u64, got: u64 },
    #[error("bad magic {found:02x?}: not an hrl chunk (expected the bytes of \"HRLCHUNK\")")]
    BadMagic { found: [u8; 8] },
    #[error("unsupported chunk layout version {found}; this build reads version {supported}")]
    UnsupportedVersion { found: u32, supported: u32 },
    #[error(
        "chunk CRC32C mismatch: header says {expected:#010x}, bytes give {got:#010x} \
         (corrupted in memory, in transit or on disk; resend the chunk)"
    )]
    CrcMismatch { expected: u32, got: u32 },
    #[error("chunk sizes inconsistent: {detail}")]
    SizesInconsistent { detail: String },
    #[error(
        "unsupported image shape {found:?}; chunks carry {expected:?} (height, width, channels)"
    )]
    UnsupportedImageShape { found: [u64; 3], expected: [u64; 3] },
    #[error("invalid task section: {detail}")]
    InvalidTask { detail: String },
    #[error("{field}[step {step}, index {index}] is {value}: floats must be finite")]
    NonFinite {
        field: &'static str,
        step: usize,
        index: usize,
        value: f32,
    },
    #[error("{field}[step {step}] is {value}: flags must be 0 or 1")]
    BadFlag {
        field: &'static str,
        step: usize,
        value: u8,
    },
    #[error("action[step {step}, index {index}] is {value}: actions must lie in [-1, 1]")]
    ActionOutOfRange {
        step: usize,
        index: usize,
        value: f32,
    },
}

impl From<EnvelopeError> for ChunkError {
    fn from(e: EnvelopeError) -> ChunkError {
        match e {
            EnvelopeError::Truncated { expected, got } => ChunkError::Truncated { expected, got },
            EnvelopeError::BadMagic { found } => ChunkError::BadMagic { found },
            EnvelopeError::UnsupportedVersion { found, supported } => {
                ChunkError::UnsupportedVersion { found, supported }
            }
            EnvelopeError::TrailingBytes { total_len, got } => ChunkError::SizesInconsistent {
                detail: format!("header says total_len {total_len} but {got} bytes were given"),
            },
            EnvelopeError::CrcMismatch { expected, got } => {
                ChunkError::CrcMismatch { expected, got }
            }
        }
    }
}

/// Byte offsets of one chunk's parts, computed from C, P, A and the task section length.
///
/// Exists so that the encoder, the decoder and (later) zero-copy readers of shm payloads
/// compute offsets in exactly one place.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ChunkLayout {
    pub steps: usize,
    pub proprio_size: usize,
    pub action_size: usize,
    pub task_len: usize,
    pub image: usize,
    pub proprio: usize,
    pub action: usize,
    pub reward: usize,
    pub is_first: usize,
    pub is_last: usize,
    pub is_terminal: usize,
    pub episode_id: usize,
    pub policy_version: usize,
    /// Total bytes of the chunk.
    pub total: usize,
}

impl ChunkLayout {
    /// The layout for these sizes, or `None` if it would not fit in memory (overflow).
    pub fn new(steps: u64, proprio_size: u64, action_size: u64, task_len: u64) -> Option<Self> {
        let align = |x: u64| {
            x.checked_add(BODY_ALIGN - 1)
                .map(|y| y / BODY_ALIGN * BODY_ALIGN)
        };
        let mut cursor = (FIXED_HEADER_BYTES as u64).checked_add(task_len)?;
        let mut next = |bytes: u64| -> Option<u64> {
            let start = align(cursor)?;
            cursor = start.checked_add(bytes)?;
            Some(start)
        };
        let image = next(steps.checked_mul(IMAGE_BYTES as u64)?)?;
        let proprio = next(steps.checked_mul(proprio_size)?.checked_mul(4)?)?;
        let action = next(steps.checked_mul(action_size)?.checked_mul(4)?)?;
        let reward = next(steps.checked_mul(4)?)?;
        let is_first = next(steps)?;
        let is_last = next(steps)?;
        let is_terminal = next(steps)?;
        let episode_id = next(steps.checked_mul(8)?)?;
        let policy_version = next(steps.checked_mul(8)?)?;
        let total = cursor;
        let us = |x: u64| usize::try_from(x).ok();
        Some(Self {
            steps: us(steps)?,
            proprio_size: us(proprio_size)?,
            action_size: us(action_size)?,
            task_len: us(task_len)?,
            image: us(image)?,
            proprio: us(proprio)?,
            action: us(action)?,
            reward: us(reward)?,
            is_first: us(is_first)?,
            is_last: us(is_last)?,
            is_terminal: us(is_terminal)?,
            episode_id: us(episode_id)?,
            policy_version: us(policy_version)?,
            total: us(total)?,
        })
    }
}

/// Who sent a chunk and which one it is: the header fields a front end or a client needs to
/// match acknowledgements, read without decoding the chunk.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ChunkId {
    pub actor_id: u64,
    pub sequence: u64,
    pub env_index: u32,
    pub steps: u32,
}

impl ChunkId {
    /// Reads the identity fields of encoded chunk bytes, or `None` if they are too short or
    /// lack the magic. Nothing else is checked (not even the CRC): this names a chunk in an
    /// acknowledgement or a client's buffer; [`Chunk::decode`] decides whether it is valid.
    pub fn peek(bytes: &[u8]) -> Option<ChunkId> {
        if bytes.len() < FIXED_HEADER_BYTES || bytes[..MAGIC.len()] != MAGIC {
            return None;
        }
        Some(ChunkId {
            actor_id: get_u64(bytes, 24),
            sequence: get_u64(bytes, 32),
            env_index: get_u32(bytes, 48),
            steps: get_u32(bytes, 52),
        })
    }
}

impl Chunk {
    /// Number of steps C.
    pub fn steps(&self) -> usize {
        self.reward.len()
    }

    /// Encodes into the layout above. The CRC is computed here.
    ///
    /// Values are not checked (an actor may call [`Chunk::validate`] first; replay checks
    /// on decode), but the array lengths must agree with `steps()`, `proprio_size` and
    /// `action_size`: a disagreement is a bug in the caller and panics with the mismatch.
    pub fn encode(&self) -> Vec<u8> {
        if let Err(e) = self.check_lengths() {
            panic!("Chunk::encode called on a malformed chunk: {e}");
        }
        let task = encode_task(&self.task);
        let layout = ChunkLayout::new(
            self.steps() as u64,
            self.proprio_size as u64,
            self.action_size as u64,
            task.len() as u64,
        )
        .expect("chunk sizes overflow the address space");
        let mut out = vec![0u8; layout.total];
        ENVELOPE.open(&mut out);
        put_u64(&mut out, 24, self.actor_id);
        put_u64(&mut out, 32, self.sequence);
        put_u64(&mut out, 40, self.first_env_step);
        put_u32(&mut out, 48, self.env_index);
        put_u32(&mut out, 52, self.steps() as u32);
        put_u32(&mut out, 56, IMAGE_SHAPE[0] as u32);
        put_u32(&mut out, 60, IMAGE_SHAPE[1] as u32);
        put_u32(&mut out, 64, IMAGE_SHAPE[2] as u32);
        put_u32(&mut out, 68, self.proprio_size as u32);
        put_u32(&mut out, 72, self.action_size as u32);
        put_u32(&mut out, 76, task.len() as u32);
        out[FIXED_HEADER_BYTES..FIXED_HEADER_BYTES + task.len()].copy_from_slice(&task);
        out[layout.image..layout.image + self.image.len()].copy_from_slice(&self.image);
        put_f32s(&mut out[layout.proprio..], &self.proprio);
        put_f32s(&mut out[layout.action..], &self.action);
        put_f32s(&mut out[layout.reward..], &self.reward);
        let c = self.steps();
        out[layout.is_first..layout.is_first + c].copy_from_slice(&self.is_first);
        out[layout.is_last..layout.is_last + c].copy_from_slice(&self.is_last);
        out[layout.is_terminal..layout.is_terminal + c].copy_from_slice(&self.is_terminal);
        put_u64s(&mut out[layout.episode_id..], &self.episode_id);
        put_u64s(&mut out[layout.policy_version..], &self.policy_version);
        ENVELOPE.seal(&mut out);
        out
    }

    /// Decodes and validates untrusted bytes. Never panics; every failure is a [`ChunkError`].
    ///
    /// Order of checks: length of the fixed header, magic, version, `total_len` against the
    /// input length, CRC, sizes, task section, then values ([`Chunk::validate`]).
    pub fn decode(bytes: &[u8]) -> Result<Chunk, ChunkError> {
        ENVELOPE.check(bytes)?;
        let total_len = bytes.len() as u64;

        let steps = get_u32(bytes, 52) as u64;
        let shape = [
            get_u32(bytes, 56) as u64,
            get_u32(bytes, 60) as u64,
            get_u32(bytes, 64) as u64,
        ];
        let proprio_size = get_u32(bytes, 68) as u64;
        let action_size = get_u32(bytes, 72) as u64;
        let task_len = get_u32(bytes, 76) as u64;
        if steps == 0 {
            return Err(ChunkError::SizesInconsistent {
                detail: "steps is 0; a chunk holds at least one step".into(),
            });
        }
        let expected_shape = IMAGE_SHAPE.map(|x| x as u64);
        if shape != expected_shape {
            return Err(ChunkError::UnsupportedImageShape {
                found: shape,
                expected: expected_shape,
            });
        }
        let layout = ChunkLayout::new(steps, proprio_size, action_size, task_len)
            .filter(|l| l.total as u64 == total_len)
            .ok_or_else(|| ChunkError::SizesInconsistent {
                detail: format!(
                    "header says total_len {total_len} but steps {steps}, proprio_size {proprio_size}, \
                     action_size {action_size} and task_len {task_len} give {}",
                    ChunkLayout::new(steps, proprio_size, action_size, task_len)
                        .map_or("more than fits in memory".to_string(), |l| l.total.to_string())
                ),
            })?;
        let task = decode_task(&bytes[FIXED_HEADER_BYTES..FIXED_HEADER_BYTES + layout.task_len])?;

        let c = layout.steps;
        let chunk = Chunk {
            actor_id: get_u64(bytes, 24),
            env_index: get_u32(bytes, 48),
            sequence: get_u64(bytes, 32),
            first_env_step: get_u64(bytes, 40),
            task,
            proprio_size: layout.proprio_size,
            action_size: layout.action_size,
            image: bytes[layout.image..layout.image + c * IMAGE_BYTES].to_vec(),
            proprio: get_f32s(&bytes[layout.proprio..], c * layout.proprio_size),
            action: get_f32s(&bytes[layout.action..], c * layout.action_size),
            reward: get_f32s(&bytes[layout.reward..], c),
            is_first: bytes[layout.is_first..layout.is_first + c].to_vec(),
            is_last: bytes[layout.is_last..layout.is_last + c].to_vec(),
            is_terminal: bytes[layout.is_terminal..layout.is_terminal + c].to_vec(),
            episode_id: get_u64s(&bytes[layout.episode_id..], c),
            policy_version: get_u64s(&bytes[layout.policy_version..], c),
        };
        chunk.validate()?;
        Ok(chunk)
    }

    /// Checks the invariants listed on [`Chunk`].
    pub fn validate(&self) -> Result<(), ChunkError> {
        self.check_lengths()?;
        for (name, value) in &self.task.params {
            if !value.is_finite() {
                return Err(ChunkError::InvalidTask {
                    detail: format!("parameter '{name}' is {value}; parameters must be finite"),
                });
            }
        }
        check_finite("proprio", &self.proprio, self.proprio_size)?;
        check_finite("action", &self.action, self.action_size)?;
        check_finite("reward", &self.reward, 1)?;
        if let Some(i) = self.action.iter().position(|a| !(-1.0..=1.0).contains(a)) {
            let a = self.action_size.max(1);
            return Err(ChunkError::ActionOutOfRange {
                step: i / a,
                index: i % a,
                value: self.action[i],
            });
        }
        for (field, flags) in [
            ("is_first", &self.is_first),
            ("is_last", &self.is_last),
            ("is_terminal", &self.is_terminal),
        ] {
            if let Some(step) = flags.iter().position(|&f| f > 1) {
                return Err(ChunkError::BadFlag {
                    field,
                    step,
                    value: flags[step],
                });
            }
        }
        Ok(())
    }

    fn check_lengths(&self) -> Result<(), ChunkError> {
        let c = self.steps();
        if c == 0 {
            return Err(ChunkError::SizesInconsistent {
                detail: "steps is 0; a chunk holds at least one step".into(),
            });
        }
        if u32::try_from(c).is_err()
            || u32::try_from(self.proprio_size).is_err()
            || u32::try_from(self.action_size).is_err()
        {
            return Err(ChunkError::SizesInconsistent {
                detail: format!(
                    "steps {c}, proprio_size {} or action_size {} does not fit the u32 header field",
                    self.proprio_size, self.action_size
                ),
            });
        }
        let expect = [
            ("image", self.image.len(), c * IMAGE_BYTES),
            ("proprio", self.proprio.len(), c * self.proprio_size),
            ("action", self.action.len(), c * self.action_size),
            ("is_first", self.is_first.len(), c),
            ("is_last", self.is_last.len(), c),
            ("is_terminal", self.is_terminal.len(), c),
            ("episode_id", self.episode_id.len(), c),
            ("policy_version", self.policy_version.len(), c),
        ];
        for (field, got, want) in expect {
            if got != want {
                return Err(ChunkError::SizesInconsistent {
                    detail: format!(
                        "{field} has {got} entries, expected {want} for {c} steps (from reward)"
                    ),
                });
            }
        }
        Ok(())
    }
}

fn check_finite(field: &'static str, values: &[f32], per_step: usize) -> Result<(), ChunkError> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => {
            let per_step = per_step.max(1);
            Err(ChunkError::NonFinite {
                field,
                step: i / per_step,
                index: i % per_step,
                value: values[i],
            })
        }
    }
}

fn encode_task(task: &Task) -> Vec<u8> {
    let mut out = Vec::with_capacity(8 + task.name.len() + task.params.len() * 24);
    out.extend_from_slice(&(task.name.len() as u32).to_le_bytes());
    out.extend_from_slice(task.name.as_bytes());
    out.extend_from_slice(&(task.params.len() as u32).to_le_bytes());
    for (key, value) in &task.params {
        out.extend_from_slice(&(key.len() as u32).to_le_bytes());
        out.extend_from_slice(key.as_bytes());
        out.extend_from_slice(&value.to_le_bytes());
    }
    out
}

/// Parses the task section; bounds-checked throughout since the bytes are untrusted.
fn decode_task(section: &[u8]) -> Result<Task, ChunkError> {
    let mut cursor = Cursor {
        bytes: section,
        at: 0,
    };
    let name_len = cursor.u32("task name length")? as usize;
    let name = cursor.utf8(name_len, "task name")?;
    let count = cursor.u32("task parameter count")?;
    let mut params = BTreeMap::new();
    for i in 0..count {
        let key_len = cursor.u32("task parameter name length")? as usize;
        let key = cursor.utf8(key_len, "task parameter name")?;
        let value = f64::from_le_bytes(
            cursor
                .take(8, "task parameter value")?
                .try_into()
                .unwrap_or([0; 8]),
        );
        if params.insert(key.clone(), value).is_some() {
            return Err(ChunkError::InvalidTask {
                detail: format!("parameter '{key}' (number {i}) appears twice"),
            });
        }
    }
    if cursor.at != section.len() {
        return Err(ChunkError::InvalidTask {
            detail: format!(
                "{} bytes left over after {count} parameters",
                section.len() - cursor.at
            ),
        });
    }
    Ok(Task { name, params })
}

struct Cursor<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], ChunkError> {
        let end = self
            .at
            .checked_add(n)
            .filter(|&e| e <= self.bytes.len())
            .ok_or_else(|| ChunkError::InvalidTask {
                detail: format!(
                    "{what} needs {n} bytes at offset {} of a {}-byte task section",
                    self.at,
                    self.bytes.len()
                ),
            })?;
        let out = &self.bytes[self.at..end];
        self.at = end;
        Ok(out)
    }

    fn u32(&mut self, what: &str) -> Result<u32, ChunkError> {
        Ok(u32::from_le_bytes(
            self.take(4, what)?.try_into().unwrap_or([0; 4]),
        ))
    }

    fn utf8(&mut self, n: usize, what: &str) -> Result<String, ChunkError> {
        let raw = self.take(n, what)?;
        String::from_utf8(raw.to_vec()).map_err(|e| ChunkError::InvalidTask {
            detail: format!("{what} is not UTF-8: {e}"),
        })
    }
}

/// The first `n` little-endian f32 of `bytes`.
fn get_f32s(bytes: &[u8], n: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(n);
    get_f32s_into(&mut out, bytes, n);
    out
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A small valid chunk whose step k has reward `first_reward + k` and a pixel pattern
    /// derived from the sequence number, so tests can check content after copies.
    pub(crate) fn test_chunk(
        actor_id: u64,
        sequence: u64,
        steps: usize,
        proprio_size: usize,
        action_size: usize,
    ) -> Chunk {
        let mut params = BTreeMap::new();
        params.insert("v_target".to_string(), 2.5);
        Chunk {
            actor_id,
            env_index: 0,
            sequence,
            first_env_step: sequence * steps as u64,
            task: Task {
                name: "walker_speed".into(),
                params,
            },
            proprio_size,
            action_size,
            image: (0..steps * IMAGE_BYTES)
                .map(|i| (i as u64 + sequence * 7) as u8)
                .collect(),
            proprio: (0..steps * proprio_size).map(|i| i as f32 * 0.5).collect(),
            action: (0..steps * action_size)
                .map(|i| ((i % 5) as f32 - 2.0) / 2.0)
                .collect(),
            reward: (0..steps)
                .map(|k| (sequence * steps as u64 + k as u64) as f32)
                .collect(),
            is_first: vec![0; steps],
            is_last: vec![0; steps],
            is_terminal: vec![0; steps],
            episode_id: vec![0; steps],
            policy_version: vec![3; steps],
        }
    }

    #[test]
    fn encode_decode_round_trip_is_bit_exact() {
        let mut chunk = test_chunk(7, 11, 4, 5, 3);
        chunk.is_first[0] = 1;
        chunk.is_last[3] = 1;
        chunk.is_terminal[3] = 1;
        chunk.episode_id = vec![9, 9, 9, 9];
        chunk.proprio[2] = -0.0;
        chunk.reward[1] = f32::MIN_POSITIVE / 4.0; // subnormal survives
        let bytes = chunk.encode();
        let decoded = Chunk::decode(&bytes).unwrap();
        assert_eq!(decoded, chunk);
        assert_eq!(decoded.proprio[2].to_bits(), (-0.0f32).to_bits());
        assert_eq!(decoded.reward[1].to_bits(), chunk.reward[1].to_bits());
        assert_eq!(decoded.encode(), bytes);
    }

    #[test]
    fn peek_reads_the_identity_without_decoding_and_refuses_non_chunks() {
        let mut chunk = test_chunk(7, 11, 4, 5, 3);
        chunk.env_index = 2;
        let mut bytes = chunk.encode();
        let id = ChunkId {
            actor_id: 7,
            sequence: 11,
            env_index: 2,
            steps: 4,
        };
        assert_eq!(ChunkId::peek(&bytes), Some(id));
        bytes[500] ^= 1; // a bad CRC does not hide who sent it
        assert_eq!(ChunkId::peek(&bytes), Some(id));
        assert_eq!(ChunkId::peek(&bytes[..FIXED_HEADER_BYTES - 1]), None);
        bytes[0] = b'X';
        assert_eq!(ChunkId::peek(&bytes), None);
    }

    #[test]
    fn layout_offsets_are_eight_aligned_and_match_encoded_length() {
        let chunk = test_chunk(1, 2, 3, 5, 1);
        let bytes = chunk.encode();
        let task_len = get_u32(&bytes, 76) as u64;
        let layout = ChunkLayout::new(3, 5, 1, task_len).unwrap();
        assert_eq!(layout.total, bytes.len());
        for off in [
            layout.image,
            layout.proprio,
            layout.action,
            layout.reward,
            layout.episode_id,
            layout.policy_version,
        ] {
            assert_eq!(off % 8, 0);
        }
        assert_eq!(
            &bytes[layout.reward..layout.reward + 4],
            &chunk.reward[0].to_le_bytes()
        );
        assert_eq!(
            &bytes[layout.policy_version..layout.policy_version + 8],
            &3u64.to_le_bytes()
        );
    }

    #[test]
    fn empty_proprio_and_no_task_params_round_trip() {
        let mut chunk = test_chunk(1, 0, 2, 0, 2);
        chunk.task = Task {
            name: String::new(),
            params: BTreeMap::new(),
        };
        assert_eq!(Chunk::decode(&chunk.encode()).unwrap(), chunk);
    }

    #[test]
    fn every_truncation_of_a_small_chunk_is_a_truncated_error() {
        let bytes = test_chunk(1, 2, 1, 2, 1).encode();
        for len in 0..bytes.len() {
            match Chunk::decode(&bytes[..len]) {
                Err(ChunkError::Truncated { expected, got }) => {
                    assert_eq!(got, len as u64);
                    assert!(expected > len as u64);
                }
                other => panic!("truncation to {len} bytes gave {other:?}"),
            }
        }
    }

    #[test]
    fn every_single_bit_flip_is_an_error() {
        let mut bytes = test_chunk(1, 2, 1, 2, 1).encode();
        for i in 0..bytes.len() {
            for bit in 0..8 {
                bytes[i] ^= 1 << bit;
                assert!(
                    Chunk::decode(&bytes).is_err(),
                    "flip of bit {bit} of byte {i} was accepted"
                );
                bytes[i] ^= 1 << bit;
            }
        }
        assert!(Chunk::decode(&bytes).is_ok());
    }

    #[test]
    fn flipped_payload_bit_reports_crc_mismatch_with_both_values() {
        let mut bytes = test_chunk(1, 2, 1, 0, 1).encode();
        let stored = get_u32(&bytes, CRC_OFFSET);
        bytes[FIXED_HEADER_BYTES + 100] ^= 0x10;
        match Chunk::decode(&bytes) {
            Err(ChunkError::CrcMismatch { expected, got }) => {
                assert_eq!(expected, stored);
                assert_eq!(got, crc32c::crc32c(&bytes[CRC_COVERS_FROM..]));
            }
            other => panic!("expected CrcMismatch, got {other:?}"),
        }
    }

    /// Rewrites header fields with random values and a fixed-up CRC, so the decoder's size
    /// logic (not just the CRC) sees hostile input; also feeds random garbage.
    #[test]
    fn random_headers_with_valid_crc_and_random_garbage_never_panic() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let base = test_chunk(1, 2, 2, 3, 2).encode();
        let fields: [(usize, usize); 12] = [
            (16, 8),
            (24, 8),
            (32, 8),
            (40, 8),
            (48, 4),
            (52, 4),
            (56, 4),
            (60, 4),
            (64, 4),
            (68, 4),
            (72, 4),
            (76, 4),
        ];
        for _ in 0..3000 {
            let mut bytes = base.clone();
            for _ in 0..rng.gen_range(1..4) {
                let (at, width) = fields[rng.gen_range(0..fields.len())];
                let value: u64 = match rng.gen_range(0..4) {
                    0 => rng.gen(),
                    1 => rng.gen_range(0..16),
                    2 => u64::MAX,
                    _ => rng.gen_range(0..bytes.len() as u64 * 2),
                };
                bytes[at..at + width].copy_from_slice(&value.to_le_bytes()[..width]);
            }
            if rng.gen_bool(0.3) {
                let i = rng.gen_range(FIXED_HEADER_BYTES..bytes.len());
                bytes[i] = rng.gen();
            }
            if rng.gen_bool(0.2) {
                let len = rng.gen_range(0..bytes.len());
                bytes.truncate(len);
            }
            if bytes.len() >= CRC_COVERS_FROM {
                let crc = crc32c::crc32c(&bytes[CRC_COVERS_FROM..]);
                put_u32(&mut bytes, CRC_OFFSET, crc);
            }
            let _ = Chunk::decode(&bytes);
        }
        for _ in 0..2000 {
            let len = rng.gen_range(0..300);
            let mut bytes: Vec<u8> = (0..len).map(|_| rng.gen()).collect();
            if len >= 8 && rng.gen_bool(0.5) {
                bytes[..8].copy_from_slice(&MAGIC);
            }
            assert!(Chunk::decode(&bytes).is_err());
        }
    }

    #[test]
    fn decode_names_bad_magic_version_and_trailing_bytes() {
        let bytes = test_chunk(1, 2, 1, 0, 1).encode();
        let mut bad = bytes.clone();
        bad[0] = b'X';
        assert!(
            matches!(Chunk::decode(&bad), Err(ChunkError::BadMagic { found }) if found[0] == b'X')
        );
        let mut bad = bytes.clone();
        put_u32(&mut bad, 8, 2);
        assert!(matches!(
            Chunk::decode(&bad),
            Err(ChunkError::UnsupportedVersion {
                found: 2,
                supported: 1
            })
        ));
        let mut bad = bytes.clone();
        bad.push(0);
        let err = Chunk::decode(&bad).unwrap_err();
        assert!(matches!(err, ChunkError::SizesInconsistent { .. }), "{err}");
        assert!(err.to_string().contains("total_len"), "{err}");
    }

    #[test]
    fn inconsistent_sizes_with_valid_crc_are_named() {
        let mut bytes = test_chunk(1, 2, 2, 3, 2).encode();
        put_u32(&mut bytes, 68, 4); // proprio_size 3 -> 4 without growing the bodies
        let crc = crc32c::crc32c(&bytes[CRC_COVERS_FROM..]);
        put_u32(&mut bytes, CRC_OFFSET, crc);
        let err = Chunk::decode(&bytes).unwrap_err();
        assert!(matches!(err, ChunkError::SizesInconsistent { .. }), "{err}");
        assert!(err.to_string().contains("proprio_size 4"), "{err}");
    }

    #[test]
    fn invalid_values_behind_a_valid_crc_get_their_own_errors() {
        let mut nan = test_chunk(1, 2, 3, 2, 2);
        nan.proprio[3] = f32::NAN;
        match Chunk::decode(&nan.encode()) {
            Err(ChunkError::NonFinite {
                field: "proprio",
                step: 1,
                index: 1,
                ..
            }) => {}
            other => panic!("expected NonFinite proprio, got {other:?}"),
        }
        let mut inf = test_chunk(1, 2, 3, 2, 2);
        inf.reward[2] = f32::INFINITY;
        assert!(matches!(
            Chunk::decode(&inf.encode()),
            Err(ChunkError::NonFinite {
                field: "reward",
                step: 2,
                ..
            })
        ));
        let mut flag = test_chunk(1, 2, 3, 2, 2);
        flag.is_last[1] = 2;
        assert!(matches!(
            Chunk::decode(&flag.encode()),
            Err(ChunkError::BadFlag {
                field: "is_last",
                step: 1,
                value: 2
            })
        ));
        let mut action = test_chunk(1, 2, 3, 2, 2);
        action.action[5] = 1.5;
        assert!(matches!(
            Chunk::decode(&action.encode()),
            Err(ChunkError::ActionOutOfRange { step: 2, index: 1, value }) if value == 1.5
        ));
        let mut param = test_chunk(1, 2, 3, 2, 2);
        param.task.params.insert("v_target".into(), f64::NAN);
        assert!(matches!(
            Chunk::decode(&param.encode()),
            Err(ChunkError::InvalidTask { .. })
        ));
    }

    #[test]
    fn image_shape_other_than_64x64x3_is_rejected_by_name() {
        let mut bytes = test_chunk(1, 2, 1, 0, 1).encode();
        put_u32(&mut bytes, 56, 32);
        let crc = crc32c::crc32c(&bytes[CRC_COVERS_FROM..]);
        put_u32(&mut bytes, CRC_OFFSET, crc);
        assert!(matches!(
            Chunk::decode(&bytes),
            Err(ChunkError::UnsupportedImageShape {
                found: [32, 64, 3],
                expected: [64, 64, 3]
            })
        ));
    }

    #[test]
    fn validate_reports_array_length_mismatch() {
        let mut chunk = test_chunk(1, 2, 3, 2, 2);
        chunk.episode_id.pop();
        let err = chunk.validate().unwrap_err();
        assert!(
            err.to_string()
                .contains("episode_id has 2 entries, expected 3"),
            "{err}"
        );
    }
}
