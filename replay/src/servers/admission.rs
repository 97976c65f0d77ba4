//! Waiting for a table's rate limiter in short slices, so that no wait outlives a shutdown
//! or a client that went away.
//!
//! Why this exists: the rate limiter is back-pressure. An actor's insert waits while the
//! learner is behind the train ratio and a learner's sample waits for data, possibly for a
//! long time. The front ends (gRPC handlers on the blocking pool, shm threads) must still
//! notice a SIGTERM, a hung-up client, or (shm) send a heartbeat while they wait. So they wait
//! here in slices of [`WAIT_SLICE`] and ask `keep_waiting` in between.
//!
//! Each call first tries without waiting, so a duplicate or a malformed chunk is answered at
//! once, and the table's counters see one `rate_limited` per insert or sample that had to
//! wait, not one per slice.

use std::time::Duration;

use hrl_agent::Batch;
use rand::RngCore;

use crate::chunk::ChunkId;
use crate::replay::{Durability, Replay, ReplayError};
use crate::table::{InsertOutcome, Table, TableError};

/// The longest a front end waits before it checks for shutdown again.
pub const WAIT_SLICE: Duration = Duration::from_millis(50);

/// Inserts `bytes` into `table`, waiting as long as the rate limiter needs. Between slices of
/// waiting it calls `keep_waiting`; when that returns false it gives up and returns
/// `Ok(None)`: nothing was stored. The insert is not acknowledged until the returned
/// [`Durability`] (if any) is waited for ([`Replay::wait_durable`]).
pub fn insert_when_admitted(
    replay: &Replay,
    table: &str,
    bytes: &[u8],
    mut keep_waiting: impl FnMut() -> bool,
) -> Result<Option<(InsertOutcome, Option<Durability>)>, ReplayError> {
    match replay.insert_unsynced(table, bytes, Duration::ZERO) {
        Err(ReplayError::Table(TableError::RateLimited { .. })) => {}
        done => return done.map(Some),
    }
    let steps = ChunkId::peek(bytes).map_or(1, |id| u64::from(id.steps));
    let waiting_table = replay.table(table)?;
    loop {
        if !keep_waiting() {
            return Ok(None);
        }
        if waiting_table.wait_can_insert(steps, WAIT_SLICE) {
            match replay.insert_unsynced(table, bytes, WAIT_SLICE) {
                Err(ReplayError::Table(TableError::RateLimited { .. })) => {}
                done => return done.map(Some),
            }
        }
    }
}

/// Samples `batch_size` x `seq_len` into `out`, waiting as long as the rate limiter (or a
/// long enough episode) needs. Returns `Ok(false)` when `keep_waiting` said stop; nothing
/// was sampled then. Requests that can never be served (a batch larger than the limiter's
/// tolerance allows, a zero size) are errors at once.
pub fn sample_when_admitted(
    table: &Table,
    batch_size: usize,
    seq_len: usize,
    rng: &mut dyn RngCore,
    out: &mut Batch,
    mut keep_waiting: impl FnMut() -> bool,
) -> Result<bool, TableError> {
    let steps = (batch_size as u64).saturating_mul(seq_len as u64);
    match table.sample_into(out, batch_size, seq_len, rng, Duration::ZERO) {
        Err(TableError::RateLimited { .. } | TableError::NoValidSequence { .. }) => {}
        done => return done.map(|()| true),
    }
    loop {
        if !keep_waiting() {
            return Ok(false);
        }
        if table.wait_can_sample(steps, WAIT_SLICE) {
            match table.sample_into(out, batch_size, seq_len, rng, WAIT_SLICE) {
                Err(TableError::RateLimited { .. } | TableError::NoValidSequence { .. }) => {}
                done => return done.map(|()| true),
            }
        }
    }
}
