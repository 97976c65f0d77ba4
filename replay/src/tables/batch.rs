//! Assembling sampled sequences into the agent's [`Batch`].
//!
//! Why this exists: a batch is B x T steps of struct-of-arrays; chunks are struct-of-arrays
//! too, so every sequence is a few contiguous spans (one per chunk it crosses) and each field
//! of a span is one `copy_from_slice`. That is the whole cost of a batch: a memcpy per span
//! and field, never a loop per pixel. The batch type is `hrl_agent::Batch`, the one the
//! learner trains on, so replay's output needs no conversion.

use hrl_agent::{Batch, IMAGE_CHANNELS, IMAGE_SIZE};

use crate::chunk::IMAGE_BYTES;
use crate::store::Span;

const _: () = assert!(
    IMAGE_BYTES == IMAGE_SIZE * IMAGE_SIZE * IMAGE_CHANNELS,
    "chunk and batch images differ"
);

/// Fills `out` (reusing its allocations) with `sequences`, each a list of spans adding up to
/// `seq_len` steps of chunks with the given proprio and action sizes.
pub(crate) fn fill_batch(
    out: &mut Batch,
    sequences: &[Vec<Span>],
    seq_len: usize,
    proprio_size: usize,
    action_size: usize,
) {
    let b = sequences.len();
    let steps = b * seq_len;
    out.b = b;
    out.t = seq_len;
    out.proprio_size = proprio_size;
    out.action_size = action_size;
    out.image.resize(steps * IMAGE_BYTES, 0);
    out.proprio.resize(steps * proprio_size, 0.0);
    out.action.resize(steps * action_size, 0.0);
    out.reward.resize(steps, 0.0);
    out.is_first.resize(steps, 0);
    out.is_last.resize(steps, 0);
    out.is_terminal.resize(steps, 0);

    for (row, spans) in sequences.iter().enumerate() {
        let mut at = row * seq_len;
        for span in spans {
            let (c, from, n) = (&span.chunk, span.offset, span.len);
            copy(&mut out.image, at, &c.image, from, n, IMAGE_BYTES);
            copy(&mut out.proprio, at, &c.proprio, from, n, proprio_size);
            copy(&mut out.action, at, &c.action, from, n, action_size);
            copy(&mut out.reward, at, &c.reward, from, n, 1);
            copy(&mut out.is_first, at, &c.is_first, from, n, 1);
            copy(&mut out.is_last, at, &c.is_last, from, n, 1);
            copy(&mut out.is_terminal, at, &c.is_terminal, from, n, 1);
            at += n;
        }
        debug_assert_eq!(
            at,
            (row + 1) * seq_len,
            "spans of row {row} do not add up to seq_len"
        );
    }
}

/// Copies `n` steps of `width` values each from step `from` of `src` to step `at` of `dst`.
fn copy<T: Copy>(dst: &mut [T], at: usize, src: &[T], from: usize, n: usize, width: usize) {
    dst[at * width..(at + n) * width].copy_from_slice(&src[from * width..(from + n) * width]);
}
