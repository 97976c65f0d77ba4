//! hrl-replay: replay tables for hrl, built from separable parts as in Reverb.
//!
//! - [`chunk`]: the one byte layout of a chunk (shm payload, gRPC bytes, log record).
//! - [`log`]: the append-only, CRC32C-checked segment log that makes an acknowledged chunk
//!   survive a crash.
//! - [`table`]: a [`Table`] composes a [`Sampler`] ([`UniformSampler`]), a [`Remover`]
//!   ([`FifoRemover`]) and a [`RateLimiter`] ([`SampleToInsertRatio`]) over a [`ChunkStore`].
//! - [`replay`]: [`Replay`] holds the configured tables and their logs and is the insert path
//!   (decode, validate, dedupe, log, store, acknowledge) that front ends call.
//!
//! Batches come out as [`hrl_agent::Batch`], the type the learner trains on.
//! No model code, no networking: the iceoryx2 and gRPC front ends build on this crate.

pub mod batch;
pub mod chunk;
pub mod config;
pub mod log;
pub mod rate_limiter;
pub mod remover;
pub mod replay;
pub mod sampler;
pub mod sequences;
pub mod stats;
pub mod store;
pub mod table;

pub use chunk::{
    Chunk, ChunkError, ChunkLayout, Task, IMAGE_BYTES, IMAGE_SHAPE, LAYOUT_VERSION, MAGIC,
};
pub use config::{ConfigError, LogConfig, ReplayConfig, TableConfig};
pub use log::{FsyncPolicy, LogError, LogOptions, RecordId, Recovery, SegmentInfo, SegmentLog};
pub use rate_limiter::{RateLimiter, SampleToInsertRatio};
pub use remover::{FifoRemover, Remover};
pub use replay::{LogStats, Replay, ReplayError, ReplayStats};
pub use sampler::{Sampler, UniformSampler};
pub use stats::{Rejections, TableStats};
pub use store::{ChunkStore, Span, StepRef, StoredChunk};
pub use table::{InsertOutcome, Table, TableError};
