//! The learner's side of sampling: [`BatchSource`], one trait over the gRPC and the shm path.
//!
//! Why this exists: the learner asks for the next batch and trains; where the batch came from
//! (a remote replay over a gRPC server stream, or a same-host one over iceoryx2) is a config
//! choice, not code. Both implementations ([`crate::GrpcBatchSource`],
//! [`crate::ShmBatchSource`]) keep a small number of batches requested ahead (`prefetch`), so
//! sampling and copying overlap with training, and reconnect on their own when replay
//! restarts. Replay samples a batch only for a request that is still open, so batches
//! nobody reads are not counted by the rate limiter.
//!
//! `next_batch` waiting is normal: the rate limiter holds the learner back until actors have
//! inserted enough (the train ratio). A timeout is therefore an ordinary outcome to retry.

use std::time::Duration;

use hrl_agent::Batch;
use thiserror::Error;

use crate::batch_layout::BatchLayoutError;

/// Why no batch was returned. Messages say what to do.
#[derive(Debug, Error)]
pub enum SourceError {
    #[error(
        "no batch within {waited:?} (last problem: {last_error}); replay's rate limiter may be \
         waiting for actors to insert, or replay is unreachable; call next_batch again"
    )]
    Timeout {
        waited: Duration,
        last_error: String,
    },
    #[error("replay refused the sample request: {0}")]
    Refused(String),
    #[error("replay sent a batch that does not decode: {0}")]
    Corrupt(#[from] BatchLayoutError),
    #[error("cannot set up the replay client: {0}")]
    Setup(String),
}

/// Where a learner's batches come from.
pub trait BatchSource: Send {
    /// Fills `out` with the next batch (reusing its allocations), waiting up to `timeout`.
    fn next_batch_into(&mut self, out: &mut Batch, timeout: Duration) -> Result<(), SourceError>;

    /// The next batch, waiting up to `timeout`.
    fn next_batch(&mut self, timeout: Duration) -> Result<Batch, SourceError> {
        let mut batch = Batch::zeros(0, 0, 0, 0);
        self.next_batch_into(&mut batch, timeout)?;
        Ok(batch)
    }
}

/// What to ask replay for: the table and the batch shape (0: the table's configured size).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SourceOptions {
    pub table: String,
    pub batch_size: usize,
    pub seq_len: usize,
    /// Batches requested ahead of the one being read (at least 1).
    pub prefetch: usize,
    /// shm: how long replay may stay silent (no batch, no heartbeat) before the connection
    /// counts as lost.
    pub liveness_timeout: Duration,
    pub reconnect_min: Duration,
    pub reconnect_max: Duration,
    /// gRPC: largest message (a 16 x 64 batch is ~13 MB).
    pub max_message_bytes: usize,
    /// gRPC: the learner's job token, sent with every call (`hrl_proto::credential`).
    pub credential: hrl_proto::credential::Credential,
    /// gRPC: TLS to replay (`hrl_proto::tls`); `None`: plain HTTP/2.
    pub tls: Option<hrl_proto::tls::ClientTls>,
}

impl SourceOptions {
    /// The table's configured batch shape, two batches ahead.
    pub fn new(table: impl Into<String>) -> SourceOptions {
        SourceOptions {
            table: table.into(),
            batch_size: 0,
            seq_len: 0,
            prefetch: 2,
            liveness_timeout: Duration::from_secs(2),
            reconnect_min: Duration::from_millis(50),
            reconnect_max: Duration::from_secs(2),
            max_message_bytes: 64 << 20,
            credential: hrl_proto::credential::Credential::none(),
            tls: None,
        }
    }

    /// Asks for `batch_size` sequences of `seq_len` steps instead of the table's sizes.
    pub fn shape(mut self, batch_size: usize, seq_len: usize) -> SourceOptions {
        self.batch_size = batch_size;
        self.seq_len = seq_len;
        self
    }
}
