//! The batch byte layout: one [`Batch`] as one blob, for the iceoryx2 shm payload and the
//! gRPC `SampledBatch.batch` field.
//!
//! Why this exists: a learner on another host (gRPC) and one on the same host (shm) receive
//! the same bytes, and turning them back into a [`Batch`] is one bounds-checked copy per field
//! after one CRC pass, never a per-step parse. The layout mirrors the chunk layout
//! (`chunk.rs`): little-endian, a fixed header with a CRC32C, struct-of-arrays bodies each
//! starting at a multiple of 8 so a reader may view the floats in place.
//!
//! # Layout, version 1
//!
//! ```text
//! offset  size  field
//!      0     8  magic, the ASCII bytes "HRLBATCH"
//!      8     4  u32 layout version (1)
//!     12     4  u32 CRC32C (Castagnoli) of bytes [16, total_len)
//!     16     8  u64 total_len: the whole blob, this header included
//!     24     4  u32 B: sequences
//!     28     4  u32 T: steps per sequence
//!     32     4  u32 P: proprio size (may be 0)
//!     36     4  u32 A: action size
//!     40    12  u32 x 3 image shape (height, width, channels), must be (64, 64, 3)
//!     52     4  u32 reserved, 0
//!     56        bodies, row-major [B, T, ...], each at the next multiple of 8:
//!               image       u8  [B, T, 64, 64, 3]
//!               proprio     f32 [B, T, P]
//!               action      f32 [B, T, A]   the action that led to the step
//!               reward      f32 [B, T]      received on arriving at the step
//!               is_first    u8  [B, T]
//!               is_last     u8  [B, T]
//!               is_terminal u8  [B, T]
//! ```
//!
//! Decoding checks, in order: header length, magic, version, `total_len` against the input,
//! CRC, image shape and sizes, then the values ([`Batch::validate`]: finite floats, 0/1 flags).

use hrl_agent::{Batch, BatchError, IMAGE_CHANNELS, IMAGE_SIZE};
use thiserror::Error;

use crate::envelope::{get_f32s_into, get_u32, put_f32s, put_u32, Envelope, EnvelopeError};
#[cfg(test)]
use crate::envelope::{CRC_COVERS_FROM, CRC_OFFSET};

/// The first 8 bytes of every encoded batch.
pub const BATCH_MAGIC: [u8; 8] = *b"HRLBATCH";
/// The batch layout version this build writes and reads.
pub const BATCH_LAYOUT_VERSION: u32 = 1;
/// Bytes of the fixed header; the image body starts here.
pub const BATCH_HEADER_BYTES: usize = 56;

const PIXELS: usize = IMAGE_SIZE * IMAGE_SIZE * IMAGE_CHANNELS;
const BODY_ALIGN: u64 = 8;

/// Why bytes are not a valid batch. Every variant says what was found and what was expected.
#[derive(Debug, Error)]
pub enum BatchLayoutError {
    #[error("batch truncated: expected {expected} bytes, got {got}")]
    Truncated { expected: u64, got: u64 },
    #[error("bad magic {found:02x?}: not an hrl batch (expected the bytes of \"HRLBATCH\")")]
    BadMagic { found: [u8; 8] },
    #[error("unsupported batch layout version {found}; this build reads version {supported}")]
    UnsupportedVersion { found: u32, supported: u32 },
    #[error(
        "batch CRC32C mismatch: header says {expected:#010x}, bytes give {got:#010x} \
         (corrupted in memory or in transit; request another batch)"
    )]
    CrcMismatch { expected: u32, got: u32 },
    #[error("batch sizes inconsistent: {detail}")]
    SizesInconsistent { detail: String },
    #[error(transparent)]
    Invalid(#[from] BatchError),
}

impl From<EnvelopeError> for BatchLayoutError {
    fn from(e: EnvelopeError) -> BatchLayoutError {
        match e {
            EnvelopeError::Truncated { expected, got } => {
                BatchLayoutError::Truncated { expected, got }
            }
            EnvelopeError::BadMagic { found } => BatchLayoutError::BadMagic { found },
            EnvelopeError::UnsupportedVersion { found, supported } => {
                BatchLayoutError::UnsupportedVersion { found, supported }
            }
            EnvelopeError::TrailingBytes { total_len, got } => {
                BatchLayoutError::SizesInconsistent {
                    detail: format!("header says total_len {total_len} but {got} bytes were given"),
                }
            }
            EnvelopeError::CrcMismatch { expected, got } => {
                BatchLayoutError::CrcMismatch { expected, got }
            }
        }
    }
}

/// The batch's envelope (`crate::envelope`): magic, version, CRC, length.
const ENVELOPE: Envelope = Envelope {
    magic: BATCH_MAGIC,
    version: BATCH_LAYOUT_VERSION,
    header_bytes: BATCH_HEADER_BYTES,
};

/// Byte offsets of one encoded batch, computed from B, T, P and A in this one place.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BatchLayout {
    pub b: usize,
    pub t: usize,
    pub proprio_size: usize,
    pub action_size: usize,
    pub image: usize,
    pub proprio: usize,
    pub action: usize,
    pub reward: usize,
    pub is_first: usize,
    pub is_last: usize,
    pub is_terminal: usize,
    /// Total bytes of the blob.
    pub total: usize,
}

impl BatchLayout {
    /// The layout for these sizes, or `None` if it would not fit in memory (overflow).
    pub fn new(b: u64, t: u64, proprio_size: u64, action_size: u64) -> Option<BatchLayout> {
        let steps = b.checked_mul(t)?;
        let mut cursor = BATCH_HEADER_BYTES as u64;
        let mut next = |bytes: u64| -> Option<u64> {
            let start = cursor.checked_add(BODY_ALIGN - 1)? / BODY_ALIGN * BODY_ALIGN;
            cursor = start.checked_add(bytes)?;
            Some(start)
        };
        let image = next(steps.checked_mul(PIXELS as u64)?)?;
        let proprio = next(steps.checked_mul(proprio_size)?.checked_mul(4)?)?;
        let action = next(steps.checked_mul(action_size)?.checked_mul(4)?)?;
        let reward = next(steps.checked_mul(4)?)?;
        let is_first = next(steps)?;
        let is_last = next(steps)?;
        let is_terminal = next(steps)?;
        let us = |x: u64| usize::try_from(x).ok();
        Some(BatchLayout {
            b: us(b)?,
            t: us(t)?,
            proprio_size: us(proprio_size)?,
            action_size: us(action_size)?,
            image: us(image)?,
            proprio: us(proprio)?,
            action: us(action)?,
            reward: us(reward)?,
            is_first: us(is_first)?,
            is_last: us(is_last)?,
            is_terminal: us(is_terminal)?,
            total: us(cursor)?,
        })
    }

    /// The layout of `batch`'s declared sizes.
    pub fn of(batch: &Batch) -> BatchLayout {
        BatchLayout::new(
            batch.b as u64,
            batch.t as u64,
            batch.proprio_size as u64,
            batch.action_size as u64,
        )
        .expect("batch sizes overflow the address space")
    }
}

/// Bytes `batch` takes when encoded.
pub fn encoded_len(batch: &Batch) -> usize {
    BatchLayout::of(batch).total
}

/// Encodes `batch` into a new buffer (see the module doc for the layout).
pub fn encode_batch(batch: &Batch) -> Vec<u8> {
    let mut out = vec![0u8; encoded_len(batch)];
    encode_batch_into(batch, &mut out);
    out
}

/// Encodes `batch` into `out`, which must be exactly [`encoded_len`] bytes (a loaned shm
/// slice, say). Padding bytes are written as zeros.
///
/// Panics if `out` has another length or the batch's arrays disagree with its declared sizes:
/// both are bugs in the caller (replay's sampler fills batches consistently).
pub fn encode_batch_into(batch: &Batch, out: &mut [u8]) {
    let layout = BatchLayout::of(batch);
    assert_eq!(
        out.len(),
        layout.total,
        "encode_batch_into: buffer of {} bytes for a batch of {} bytes",
        out.len(),
        layout.total
    );
    let steps = batch.b * batch.t;
    for (field, got, want) in [
        ("image", batch.image.len(), steps * PIXELS),
        ("proprio", batch.proprio.len(), steps * batch.proprio_size),
        ("action", batch.action.len(), steps * batch.action_size),
        ("reward", batch.reward.len(), steps),
        ("is_first", batch.is_first.len(), steps),
        ("is_last", batch.is_last.len(), steps),
        ("is_terminal", batch.is_terminal.len(), steps),
    ] {
        assert_eq!(
            got, want,
            "encode_batch_into: batch field {field} has {got} values, its sizes say {want}"
        );
    }
    out[..BATCH_HEADER_BYTES].fill(0);
    ENVELOPE.open(out);
    put_u32(out, 24, batch.b as u32);
    put_u32(out, 28, batch.t as u32);
    put_u32(out, 32, batch.proprio_size as u32);
    put_u32(out, 36, batch.action_size as u32);
    put_u32(out, 40, IMAGE_SIZE as u32);
    put_u32(out, 44, IMAGE_SIZE as u32);
    put_u32(out, 48, IMAGE_CHANNELS as u32);
    let mut cursor = BATCH_HEADER_BYTES;
    let mut body = |out: &mut [u8], start: usize, bytes: usize| -> std::ops::Range<usize> {
        out[cursor..start].fill(0);
        cursor = start + bytes;
        start..cursor
    };
    let r = body(out, layout.image, batch.image.len());
    out[r].copy_from_slice(&batch.image);
    let r = body(out, layout.proprio, batch.proprio.len() * 4);
    put_f32s(&mut out[r], &batch.proprio);
    let r = body(out, layout.action, batch.action.len() * 4);
    put_f32s(&mut out[r], &batch.action);
    let r = body(out, layout.reward, batch.reward.len() * 4);
    put_f32s(&mut out[r], &batch.reward);
    let r = body(out, layout.is_first, steps);
    out[r].copy_from_slice(&batch.is_first);
    let r = body(out, layout.is_last, steps);
    out[r].copy_from_slice(&batch.is_last);
    let r = body(out, layout.is_terminal, steps);
    out[r].copy_from_slice(&batch.is_terminal);
    ENVELOPE.seal(out);
}

/// Decodes and validates untrusted bytes into a new batch. Never panics.
pub fn decode_batch(bytes: &[u8]) -> Result<Batch, BatchLayoutError> {
    let mut batch = Batch::zeros(0, 0, 0, 0);
    decode_batch_into(bytes, &mut batch)?;
    Ok(batch)
}

/// Like [`decode_batch`], reusing `out`'s allocations (a learner's steady state). On error
/// `out` holds unspecified (but consistent-length) contents.
pub fn decode_batch_into(bytes: &[u8], out: &mut Batch) -> Result<(), BatchLayoutError> {
    ENVELOPE.check(bytes)?;
    let total_len = bytes.len() as u64;
    let shape = [get_u32(bytes, 40), get_u32(bytes, 44), get_u32(bytes, 48)];
    let expected_shape = [IMAGE_SIZE as u32, IMAGE_SIZE as u32, IMAGE_CHANNELS as u32];
    if shape != expected_shape {
        return Err(BatchLayoutError::SizesInconsistent {
            detail: format!(
                "image shape {shape:?}; batches carry {expected_shape:?} (height, width, channels)"
            ),
        });
    }
    let (b, t) = (get_u32(bytes, 24) as u64, get_u32(bytes, 28) as u64);
    let (p, a) = (get_u32(bytes, 32) as u64, get_u32(bytes, 36) as u64);
    let layout = BatchLayout::new(b, t, p, a)
        .filter(|l| l.total as u64 == total_len)
        .ok_or_else(|| BatchLayoutError::SizesInconsistent {
            detail: format!("B={b}, T={t}, P={p}, A={a} do not add up to total_len {total_len}"),
        })?;
    let steps = layout.b * layout.t;
    out.b = layout.b;
    out.t = layout.t;
    out.proprio_size = layout.proprio_size;
    out.action_size = layout.action_size;
    copy_bytes(
        &mut out.image,
        &bytes[layout.image..layout.image + steps * PIXELS],
    );
    get_f32s_into(
        &mut out.proprio,
        &bytes[layout.proprio..],
        steps * layout.proprio_size,
    );
    get_f32s_into(
        &mut out.action,
        &bytes[layout.action..],
        steps * layout.action_size,
    );
    get_f32s_into(&mut out.reward, &bytes[layout.reward..], steps);
    copy_bytes(
        &mut out.is_first,
        &bytes[layout.is_first..layout.is_first + steps],
    );
    copy_bytes(
        &mut out.is_last,
        &bytes[layout.is_last..layout.is_last + steps],
    );
    copy_bytes(
        &mut out.is_terminal,
        &bytes[layout.is_terminal..layout.is_terminal + steps],
    );
    out.validate()?;
    Ok(())
}

fn copy_bytes(dst: &mut Vec<u8>, src: &[u8]) {
    dst.clear();
    dst.extend_from_slice(src);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A batch whose every field holds distinct, recognisable values.
    fn batch(b: usize, t: usize, p: usize, a: usize) -> Batch {
        let mut batch = Batch::zeros(b, t, p, a);
        for (i, v) in batch.image.iter_mut().enumerate() {
            *v = (i * 31 % 251) as u8;
        }
        for (i, v) in batch.proprio.iter_mut().enumerate() {
            *v = i as f32 * 0.25 - 3.0;
        }
        for (i, v) in batch.action.iter_mut().enumerate() {
            *v = ((i % 9) as f32 - 4.0) / 4.0;
        }
        for (i, v) in batch.reward.iter_mut().enumerate() {
            *v = i as f32;
        }
        batch.is_last[t - 1] = 1;
        batch.is_terminal[t - 1] = 1;
        batch
    }

    #[test]
    fn encode_decode_round_trip_is_bit_exact_for_odd_sizes() {
        let mut original = batch(3, 5, 7, 3);
        original.proprio[1] = -0.0;
        original.reward[2] = f32::MIN_POSITIVE / 8.0; // subnormal survives
        let bytes = encode_batch(&original);
        assert_eq!(bytes.len(), encoded_len(&original));
        let decoded = decode_batch(&bytes).unwrap();
        assert_eq!(decoded, original);
        assert_eq!(decoded.proprio[1].to_bits(), (-0.0f32).to_bits());
        assert_eq!(encode_batch(&decoded), bytes);
    }

    #[test]
    fn empty_proprio_round_trips_and_offsets_are_eight_aligned() {
        let original = batch(2, 3, 0, 1);
        let layout = BatchLayout::of(&original);
        for offset in [
            layout.image,
            layout.proprio,
            layout.action,
            layout.reward,
            layout.is_first,
            layout.is_last,
            layout.is_terminal,
        ] {
            assert_eq!(offset % 8, 0, "{layout:?}");
        }
        assert_eq!(layout.image, BATCH_HEADER_BYTES);
        assert_eq!(decode_batch(&encode_batch(&original)).unwrap(), original);
    }

    #[test]
    fn decode_into_reuses_a_batch_of_another_shape() {
        let mut out = batch(4, 4, 2, 2);
        let small = batch(1, 2, 1, 1);
        decode_batch_into(&encode_batch(&small), &mut out).unwrap();
        assert_eq!(out, small);
    }

    #[test]
    fn a_flipped_bit_after_the_length_field_is_a_crc_mismatch() {
        let bytes = encode_batch(&batch(2, 3, 4, 2));
        for at in [24, 30, BATCH_HEADER_BYTES + 100, bytes.len() - 1] {
            let mut corrupt = bytes.clone();
            corrupt[at] ^= 0x10;
            let err = decode_batch(&corrupt).unwrap_err();
            assert!(
                matches!(err, BatchLayoutError::CrcMismatch { .. }),
                "byte {at}: {err}"
            );
            assert!(
                err.to_string().starts_with("batch CRC32C mismatch"),
                "{err}"
            );
        }
    }

    #[test]
    fn truncation_magic_version_and_length_errors_name_the_problem() {
        let bytes = encode_batch(&batch(2, 3, 4, 2));
        let err = decode_batch(&bytes[..bytes.len() - 1]).unwrap_err();
        assert_eq!(
            err.to_string(),
            format!(
                "batch truncated: expected {} bytes, got {}",
                bytes.len(),
                bytes.len() - 1
            )
        );
        assert!(matches!(
            decode_batch(&bytes[..20]).unwrap_err(),
            BatchLayoutError::Truncated {
                expected: 56,
                got: 20
            }
        ));

        let mut chunk_bytes = bytes.clone();
        chunk_bytes[..8].copy_from_slice(b"HRLCHUNK");
        assert!(decode_batch(&chunk_bytes)
            .unwrap_err()
            .to_string()
            .contains("not an hrl batch"));

        let mut future = bytes.clone();
        future[8] = 2;
        assert!(matches!(
            decode_batch(&future).unwrap_err(),
            BatchLayoutError::UnsupportedVersion {
                found: 2,
                supported: 1
            }
        ));

        let mut longer = bytes.clone();
        longer.push(0);
        assert!(matches!(
            decode_batch(&longer).unwrap_err(),
            BatchLayoutError::SizesInconsistent { .. }
        ));
    }

    #[test]
    fn sizes_that_disagree_with_total_len_are_refused_even_with_a_valid_crc() {
        let mut bytes = encode_batch(&batch(2, 3, 4, 2));
        put_u32(&mut bytes, 32, 5); // P = 5, but the bodies were laid out for 4
        let crc = crc32c::crc32c(&bytes[CRC_COVERS_FROM..]);
        put_u32(&mut bytes, CRC_OFFSET, crc);
        let err = decode_batch(&bytes).unwrap_err();
        assert!(
            err.to_string().contains("B=2, T=3, P=5, A=2 do not add up"),
            "{err}"
        );
    }

    #[test]
    fn a_non_finite_value_with_a_valid_crc_is_refused_by_field() {
        let mut original = batch(1, 2, 1, 1);
        original.reward[1] = f32::NAN;
        let err = decode_batch(&encode_batch(&original)).unwrap_err();
        assert!(
            matches!(
                err,
                BatchLayoutError::Invalid(BatchError::NonFinite {
                    field: "reward",
                    index: 1,
                    ..
                })
            ),
            "{err}"
        );
    }
}
