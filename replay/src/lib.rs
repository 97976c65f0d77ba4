//! hrl-replay: replay tables for hrl, built from separable parts as in Reverb.
//!
//! - [`chunk`]: the one byte layout of a chunk (shm payload, gRPC bytes, log record); its
//!   framing (magic, version, length, CRC) is the [`envelope`] it shares with the
//!   [`batch_layout`].
//! - [`log`]: the append-only, CRC32C-checked segment log that makes an acknowledged chunk
//!   survive a crash.
//! - [`table`]: a [`Table`] composes a [`Sampler`] ([`UniformSampler`]), a [`Remover`]
//!   ([`FifoRemover`]) and a [`RateLimiter`] ([`SampleToInsertRatio`]) over a [`ChunkStore`].
//! - [`episodes`]: the episodes the actors finished, read from the steps a table receives
//!   (returns, lengths, tasks against env steps), for the learner's curves.
//! - [`replay`]: [`Replay`] holds the configured tables and their logs and is the insert path
//!   (decode, validate, dedupe, log, store, acknowledge) that front ends call.
//!
//! Batches come out as [`hrl_agent::Batch`], the type the learner trains on, and travel as
//! one blob in the [`batch_layout`].
//!
//! The service around the core:
//! - [`server`]: [`ReplayServer`] starts the [`grpc_server`] front end (`hrl.v1.Replay`,
//!   `hrl.v1.Health`) and the [`shm`] front end (iceoryx2) over one [`Replay`], and shuts
//!   them down gracefully; the `hrl-replay` binary is a thin wrapper around it.
//! - Client side, for actors and learners: [`ChunkSink`] ([`GrpcChunkSink`],
//!   [`ShmChunkSink`]) buffers chunks until acknowledged and re-sends after reconnecting;
//!   [`BatchSource`] ([`GrpcBatchSource`], [`ShmBatchSource`]) yields batches.
//!
//! No model code.

// The crate's layout is its architecture: wire formats, the durable store, tables, the
// library core (`replay`, `config`), the servers and the clients; `shm` is one transport with
// both sides. The modules are also re-exported here under their short names.
pub mod clients;
pub mod config;
pub mod durable;
pub mod replay;
pub mod servers;
pub mod shm;
pub mod tables;
pub mod wire;

pub use clients::{grpc_client, sink, source};
pub use durable::log;
pub use servers::{admission, grpc_server, server, service_config, shutdown};
pub use tables::{batch, episodes, rate_limiter, remover, sampler, sequences, stats, store, table};
pub use wire::{batch_layout, chunk, envelope};

pub use batch_layout::{
    decode_batch, decode_batch_into, encode_batch, encode_batch_into, BatchLayoutError,
};
pub use chunk::{
    Chunk, ChunkError, ChunkId, ChunkLayout, Task, IMAGE_BYTES, IMAGE_SHAPE, LAYOUT_VERSION, MAGIC,
};
pub use config::{ConfigError, LogConfig, ReplayConfig, TableConfig};
pub use episodes::{EpisodeLog, EpisodesSince, FinishedEpisode};
pub use grpc_client::{register_actor, GrpcBatchSource, GrpcChunkSink};
pub use log::{
    FsyncPolicy, LogError, LogOptions, RecordId, Recovery, SegmentInfo, SegmentLog, SyncTicket,
};
pub use rate_limiter::{RateLimiter, SampleToInsertRatio};
pub use remover::{FifoRemover, Remover};
pub use replay::{
    Durability, LogStats, Replay, ReplayError, ReplayStats, ACTOR_IDS_FILE, ASSIGNED_ACTOR_IDS_FROM,
};
pub use sampler::{Sampler, UniformSampler};
pub use server::{ReplayServer, ServerError};
pub use service_config::{ServerConfig, ServiceConfig};
pub use shm::{ShmBatchSource, ShmChunkSink};
pub use shutdown::Shutdown;
pub use sink::{ChunkSink, Rejection, SinkError, SinkOptions, SinkStats};
pub use source::{BatchSource, SourceError, SourceOptions};
pub use stats::{Rejections, TableStats};
pub use store::{ChunkStore, Span, StepRef, StoredChunk};
pub use table::{InsertOutcome, Table, TableError};
