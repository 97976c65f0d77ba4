//! Wire formats: the bytes a chunk and a batch are, the same on shared memory, gRPC and disk.
//!
//! - [`chunk`]: one actor's C steps of one env (an insert, a log record).
//! - [`batch_layout`]: B sampled sequences of T steps (what a learner reads).
//! - [`envelope`]: the framing both share (magic, version, CRC32C, length) and their byte
//!   helpers.

pub mod batch_layout;
pub mod chunk;
pub mod envelope;
