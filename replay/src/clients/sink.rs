//! The actor's side of inserting: [`ChunkSink`], one trait over the gRPC and the shm path.
//!
//! Why this exists: an actor should call `send` and get on with stepping its environments,
//! whatever happens to replay. Both implementations ([`crate::GrpcChunkSink`],
//! [`crate::ShmChunkSink`]) keep every chunk in a bounded buffer until replay acknowledges it
//! (the chunk is in replay's durable log), re-send what was not acknowledged when the
//! connection comes back, and on reconnect ask replay for the last sequence number it holds
//! per (table, actor) so chunks already stored are dropped instead of re-sent. A chunk sent
//! twice is still stored once: replay answers `Duplicate` for an (actor id, sequence) it has.
//!
//! Guarantees: a chunk is removed from the buffer only when replay said STORED, DUPLICATE or
//! REJECTED, or LastSequence showed it stored. `send` blocks while `max_unacked` chunks are
//! waiting (back-pressure from a slow or absent replay) and fails after `full_timeout`.
//! Dropping a sink loses what it still buffers: call [`ChunkSink::flush`] before exiting.
//! Rejected chunks are not retried (the same bytes would be rejected again); they are
//! counted, logged, and returned by [`ChunkSink::take_rejections`].

use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;
use std::time::Duration;

use thiserror::Error;

use crate::chunk::ChunkId;

/// How a sink buffers, retries and waits. The defaults suit an actor sending 64-step chunks.
#[derive(Clone, Debug, PartialEq)]
pub struct SinkOptions {
    /// Chunks kept until acknowledged; `send` blocks when this many are waiting.
    pub max_unacked: usize,
    /// Chunks sent ahead of their acknowledgements (pipelining).
    pub max_in_flight: usize,
    /// How long `send` waits for room in a full buffer before it fails.
    pub full_timeout: Duration,
    /// How long replay may stay silent about a chunk in flight (shm: no ack and no
    /// heartbeat) or a LastSequence call before the connection counts as lost.
    pub ack_timeout: Duration,
    /// First and largest wait between reconnection attempts (doubling in between).
    pub reconnect_min: Duration,
    pub reconnect_max: Duration,
    /// Largest gRPC message either way.
    pub max_message_bytes: usize,
    /// gRPC: the actor's job token, sent with every call (`hrl_proto::credential`).
    pub credential: hrl_proto::credential::Credential,
    /// gRPC: TLS to replay (`hrl_proto::tls`); `None`: plain HTTP/2.
    pub tls: Option<hrl_proto::tls::ClientTls>,
    /// shm: bytes each loaned request slice starts with; a larger chunk grows the pool.
    pub chunk_bytes_hint: usize,
}

impl Default for SinkOptions {
    fn default() -> Self {
        Self {
            max_unacked: 64,
            max_in_flight: 8,
            full_timeout: Duration::from_secs(60),
            ack_timeout: Duration::from_secs(2),
            reconnect_min: Duration::from_millis(50),
            reconnect_max: Duration::from_secs(2),
            max_message_bytes: 64 << 20,
            credential: hrl_proto::credential::Credential::none(),
            tls: None,
            chunk_bytes_hint: 1 << 20,
        }
    }
}

/// Counters of one sink since it was created.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct SinkStats {
    /// Chunks accepted by `send`.
    pub sent: u64,
    /// Acknowledged as newly stored.
    pub stored: u64,
    /// Acknowledged as already stored (a re-send after a lost acknowledgement).
    pub duplicates: u64,
    /// Refused by replay (see [`ChunkSink::take_rejections`]).
    pub rejected: u64,
    /// Transmissions of a chunk beyond its first.
    pub resent: u64,
    /// Connections lost (each followed by reconnection attempts).
    pub disconnects: u64,
    /// Chunks waiting for an acknowledgement now.
    pub unacked: usize,
    /// The sequence number of the oldest chunk waiting for an acknowledgement (`None`: none
    /// waits). Every chunk this sink was given before it has been answered, so an actor that
    /// numbers its chunks in order knows replay holds all of its chunks below this number
    /// (less any rejected ones, which `rejected` counts).
    pub oldest_unacked: Option<u64>,
    /// Whether the sink currently has a working connection.
    pub connected: bool,
    /// The last connection problem, if there was one (for logs and error messages).
    pub last_error: Option<String>,
}

impl SinkStats {
    /// Chunks replay is known to hold: stored or duplicate. Each is acknowledged by its own
    /// answer: after a reconnection a sink re-sends every chunk it holds (replay answers
    /// DUPLICATE for those it has) rather than dropping those at or below replay's
    /// LastSequence, below which a chunk lost in flight may be missing (issue 15; the test is
    /// `replay/tests/replay_crash.rs`'s `a_chunk_lost_with_a_killed_replay_...`).
    pub fn acknowledged(&self) -> u64 {
        self.stored + self.duplicates
    }
}

/// A chunk replay refused, with its reason (e.g. "chunk CRC32C mismatch ...").
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Rejection {
    pub table: String,
    pub actor_id: u64,
    pub sequence: u64,
    pub reason: String,
}

/// Why a sink call failed. Messages say what to do.
#[derive(Debug, Error)]
pub enum SinkError {
    #[error(
        "not an encoded chunk: {len} bytes without the \"HRLCHUNK\" header; encode chunks with Chunk::encode"
    )]
    NotAChunk { len: usize },
    #[error(
        "{unacked} chunks are still waiting for replay's acknowledgement after {waited:?} \
         (last problem: {last_error}); the chunk was not buffered. Is replay running and \
         reachable, or is its rate limiter waiting for the learner?"
    )]
    Backlog {
        unacked: usize,
        waited: Duration,
        last_error: String,
    },
    #[error(
        "flush: {unacked} chunks still unacknowledged after {waited:?} (last problem: {last_error}); \
         they stay buffered and are re-sent once replay is reachable"
    )]
    FlushTimeout {
        unacked: usize,
        waited: Duration,
        last_error: String,
    },
    #[error("no answer from replay within {waited:?} (last problem: {last_error})")]
    Timeout {
        waited: Duration,
        last_error: String,
    },
    #[error(
        "a chunk of {len} bytes does not fit in one gRPC message (max_message_bytes = {max}); \
         it was not buffered: send shorter chunks (fewer chunk_steps) or raise max_message_bytes \
         here and on replay"
    )]
    TooLarge { len: usize, max: usize },
    #[error("replay refused the request: {0}")]
    Refused(String),
    #[error("cannot set up the replay client: {0}")]
    Setup(String),
}

/// Where an actor's chunks go: replay over gRPC or over same-host shared memory.
pub trait ChunkSink: Send {
    /// Buffers the encoded chunk (see `chunk.rs`) for `table` and sends it as soon as the
    /// connection allows. Returns once it is buffered; blocks while the buffer is full.
    fn send(&mut self, table: &str, chunk: Vec<u8>) -> Result<(), SinkError>;

    /// Waits until every buffered chunk was acknowledged (or rejected), up to `timeout`.
    fn flush(&mut self, timeout: Duration) -> Result<(), SinkError>;

    /// The highest sequence number replay holds from `actor_id` in `table` (`None`: none),
    /// waiting up to `timeout` for replay. A restarted actor resumes after it.
    fn last_sequence(
        &mut self,
        table: &str,
        actor_id: u64,
        timeout: Duration,
    ) -> Result<Option<u64>, SinkError>;

    fn stats(&self) -> SinkStats;

    /// Chunks replay rejected since the last call; they are not retried.
    fn take_rejections(&mut self) -> Vec<Rejection>;
}

/// A buffered chunk.
#[derive(Debug)]
pub(crate) struct Entry {
    pub table: String,
    pub id: ChunkId,
    pub bytes: Arc<Vec<u8>>,
    pub in_flight: bool,
    pub transmissions: u32,
}

/// Ticket of a buffered chunk: its position in send order.
pub(crate) type Ticket = u64;

/// The bounded buffer of unacknowledged chunks both sinks share (see the module doc).
#[derive(Debug, Default)]
pub(crate) struct Unacked {
    entries: BTreeMap<Ticket, Entry>,
    next_ticket: Ticket,
    pub stats: SinkStats,
    pub rejections: Vec<Rejection>,
}

impl Unacked {
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    pub fn push(&mut self, table: &str, id: ChunkId, bytes: Vec<u8>) -> Ticket {
        let ticket = self.next_ticket;
        self.next_ticket += 1;
        self.entries.insert(
            ticket,
            Entry {
                table: table.to_string(),
                id,
                bytes: Arc::new(bytes),
                in_flight: false,
                transmissions: 0,
            },
        );
        self.stats.sent += 1;
        self.refresh();
        ticket
    }

    /// The oldest chunk not in flight (of `table`, if given); marks it in flight.
    pub fn take_next(&mut self, table: Option<&str>) -> Option<(Ticket, &Entry)> {
        let (&ticket, entry) = self
            .entries
            .iter_mut()
            .find(|(_, e)| !e.in_flight && table.is_none_or(|t| e.table == t))?;
        entry.in_flight = true;
        entry.transmissions += 1;
        if entry.transmissions > 1 {
            self.stats.resent += 1;
        }
        Some((ticket, entry))
    }

    /// Puts a chunk that was taken but could not be transmitted back, as if never taken.
    pub fn untake(&mut self, ticket: Ticket) {
        if let Some(entry) = self.entries.get_mut(&ticket) {
            entry.in_flight = false;
            entry.transmissions -= 1;
            if entry.transmissions > 0 {
                self.stats.resent -= 1;
            }
        }
    }

    #[cfg(test)]
    pub fn get(&self, ticket: Ticket) -> Option<&Entry> {
        self.entries.get(&ticket)
    }

    /// Records replay's answer for a chunk in flight and removes it from the buffer.
    pub fn resolve(&mut self, ticket: Ticket, answer: Answer) {
        let Some(entry) = self.entries.remove(&ticket) else {
            return;
        };
        match answer {
            Answer::Stored => self.stats.stored += 1,
            Answer::Duplicate => self.stats.duplicates += 1,
            Answer::Rejected(reason) => {
                tracing::warn!(
                    table = %entry.table,
                    actor_id = entry.id.actor_id,
                    sequence = entry.id.sequence,
                    %reason,
                    "replay rejected a chunk; it is not retried"
                );
                self.stats.rejected += 1;
                self.rejections.push(Rejection {
                    table: entry.table,
                    actor_id: entry.id.actor_id,
                    sequence: entry.id.sequence,
                    reason,
                });
            }
        }
        self.refresh();
    }

    fn refresh(&mut self) {
        self.stats.unacked = self.entries.len();
        self.stats.oldest_unacked = self.entries.values().next().map(|e| e.id.sequence);
    }

    /// The connection (to `table`'s service, or every connection) was lost: every chunk in
    /// flight there goes back to waiting for transmission.
    pub fn connection_lost(&mut self, table: Option<&str>, why: String) {
        for entry in self.entries.values_mut() {
            if table.is_none_or(|t| entry.table == t) {
                entry.in_flight = false;
            }
        }
        self.stats.disconnects += 1;
        self.stats.connected = false;
        self.stats.last_error = Some(why);
    }

    /// Distinct (table, actor id) pairs in the buffer (of `table`, if given).
    pub fn actors(&self, table: Option<&str>) -> BTreeSet<(String, u64)> {
        self.entries
            .values()
            .filter(|e| table.is_none_or(|t| e.table == t))
            .map(|e| (e.table.clone(), e.id.actor_id))
            .collect()
    }

    pub fn last_error(&self) -> String {
        self.stats
            .last_error
            .clone()
            .unwrap_or_else(|| "none recorded".into())
    }
}

/// What replay answered for one chunk.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Answer {
    Stored,
    Duplicate,
    Rejected(String),
}

/// Doubling waits between reconnection attempts.
#[derive(Debug, Clone)]
pub(crate) struct Backoff {
    min: Duration,
    max: Duration,
    next: Duration,
}

impl Backoff {
    pub fn new(min: Duration, max: Duration) -> Backoff {
        Backoff {
            min,
            max,
            next: min,
        }
    }

    /// The wait before the next attempt; doubles the one after.
    pub fn next_wait(&mut self) -> Duration {
        let wait = self.next;
        self.next = (self.next * 2).min(self.max);
        wait
    }

    pub fn reset(&mut self) {
        self.next = self.min;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn id(actor_id: u64, sequence: u64) -> ChunkId {
        ChunkId {
            actor_id,
            sequence,
            env_index: 0,
            steps: 4,
        }
    }

    #[test]
    fn chunks_go_out_in_order_come_back_after_a_lost_connection_and_count_resends() {
        let mut buffer = Unacked::default();
        for s in 0..3 {
            buffer.push("train", id(1, s), vec![s as u8]);
        }
        let (a, _) = buffer.take_next(None).unwrap();
        let (b, _) = buffer.take_next(None).unwrap();
        assert_eq!(buffer.get(a).unwrap().id.sequence, 0);
        assert_eq!(buffer.get(b).unwrap().id.sequence, 1);
        buffer.resolve(a, Answer::Stored);
        buffer.connection_lost(None, "reset".into());
        let (again, entry) = buffer.take_next(None).unwrap();
        assert_eq!(
            (again, entry.id.sequence),
            (b, 1),
            "the unacked chunk goes first"
        );
        let stats = buffer.stats.clone();
        assert_eq!(
            (stats.sent, stats.stored, stats.resent, stats.disconnects),
            (3, 1, 1, 1)
        );
        assert_eq!((stats.unacked, stats.oldest_unacked), (2, Some(1)));
        buffer.resolve(again, Answer::Stored);
        assert_eq!(buffer.stats.oldest_unacked, Some(2));
        let (last, _) = buffer.take_next(None).unwrap();
        buffer.resolve(last, Answer::Stored);
        assert_eq!(
            (buffer.stats.unacked, buffer.stats.oldest_unacked),
            (0, None)
        );
    }

    #[test]
    fn rejected_chunks_are_recorded_with_their_reason_and_not_retried() {
        let mut buffer = Unacked::default();
        buffer.push("train", id(3, 9), vec![]);
        let (t, _) = buffer.take_next(None).unwrap();
        buffer.resolve(t, Answer::Rejected("bad CRC".into()));
        assert!(buffer.is_empty());
        assert_eq!(
            buffer.rejections,
            vec![Rejection {
                table: "train".into(),
                actor_id: 3,
                sequence: 9,
                reason: "bad CRC".into()
            }]
        );
        assert!(buffer.take_next(None).is_none());
    }

    #[test]
    fn backoff_doubles_up_to_the_maximum_and_resets() {
        let mut backoff = Backoff::new(Duration::from_millis(10), Duration::from_millis(35));
        let waits: Vec<_> = (0..4).map(|_| backoff.next_wait().as_millis()).collect();
        assert_eq!(waits, [10, 20, 35, 35]);
        backoff.reset();
        assert_eq!(backoff.next_wait().as_millis(), 10);
    }
}
