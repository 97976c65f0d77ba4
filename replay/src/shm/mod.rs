//! The iceoryx2 shared-memory front end, for actors and learners on replay's host.
//!
//! Why this exists: a 64-step chunk is ~800 kB and a 16 x 64 batch ~13 MB; on one host they
//! should not go through a socket and a protobuf encoder. Over iceoryx2 the sender writes the
//! bytes once into a loaned shared-memory slice and replay reads them in place: the chunk
//! layout (`chunk.rs`) and the batch layout (`batch_layout.rs`) are the payloads, unchanged.
//!
//! # Services
//!
//! Per table, under a configurable prefix (`[server] shm_prefix`; tests use one per test so
//! they can run in parallel):
//!
//! - `<prefix>/<table>/insert`: request-response, request `[u8]` (one encoded chunk) with a
//!   [`InsertHeader`] user header, response [`InsertReply`].
//! - `<prefix>/<table>/sample`: request-response, request [`SampleRequest`], response `[u8]`
//!   (one encoded batch, or a heartbeat or error marker, see [`BatchReply`]).
//!
//! # Why request-response carries the acknowledgement
//!
//! An ack must say "this chunk is in the durable log", reach the one actor that sent it, and
//! never be confused with another chunk's. iceoryx2's request-response gives exactly that:
//! every request has its own response channel back to its client, routed by iceoryx2, so
//! replay answers the [`ActiveRequest`](iceoryx2::active_request::ActiveRequest) after
//! `Replay::insert` returned and the answer can only land at that request's
//! `PendingResponse`. The alternatives are worse: publish-subscribe of chunks plus a
//! per-actor ack publish-subscribe service needs one extra service per actor, ack-to-chunk
//! matching by hand, and still cannot tell "replay is waiting" from "replay is dead".
//! The request slice stays loaned while replay holds the request, so replay decodes and
//! logs straight out of shared memory (the one copy is the actor's write into the loan; the
//! actor keeps its own bytes for re-sending, since an unacknowledged chunk must survive
//! replay's death).
//!
//! Liveness: iceoryx2 cannot tell a client that the server process died (after `kill -9`
//! its port stays registered until a new node cleans up dead nodes). So while replay holds
//! requests it cannot answer yet (the rate limiter is holding inserts back, or the queue is
//! long), it sends each of them an interim [`InsertReply`] with status `WAITING` every
//! [`HEARTBEAT_INTERVAL`]. A client that hears nothing about a request for its ack timeout
//! (default 2 s, well above the heartbeat interval) treats replay as gone: it drops its
//! port, re-sends everything unacknowledged after reconnecting, and duplicates are dropped
//! by replay. The same holds for batches: replay heartbeats sample requests it is still
//! waiting to serve.
//!
//! Batches are request-response too, rather than replay publishing to a subscriber: sampling
//! counts against the rate limiter, so replay must sample only for a learner that is there
//! and has room. An open sample request is a credit; the learner keeps `prefetch` of them
//! open, which is the bounded buffer.

mod client;
mod server;

use iceoryx2::prelude::ZeroCopySend;

pub use client::{ShmBatchSource, ShmChunkSink};
pub use server::{ShmError, ShmFrontEnd, ShmOptions};

/// How often replay tells a client it still holds its request.
pub const HEARTBEAT_INTERVAL: std::time::Duration = std::time::Duration::from_millis(250);

/// Name of a table's insert service under `prefix`.
pub fn insert_service_name(prefix: &str, table: &str) -> String {
    format!("{prefix}/{table}/insert")
}

/// Name of a table's sample service under `prefix`.
pub fn sample_service_name(prefix: &str, table: &str) -> String {
    format!("{prefix}/{table}/sample")
}

/// Insert-service request kinds ([`InsertHeader::kind`]).
pub const KIND_INSERT: u32 = 1;
/// The payload is empty; answer with the highest sequence of `actor_id`.
pub const KIND_LAST_SEQUENCE: u32 = 2;

/// User header of an insert-service request.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("hrl_replay::shm::InsertHeader.v1")]
pub struct InsertHeader {
    pub kind: u32,
    pub reserved: u32,
    /// For [`KIND_LAST_SEQUENCE`]: whose last sequence.
    pub actor_id: u64,
}

/// [`InsertReply::status`] values.
pub mod status {
    /// Stored in the durable log and the table.
    pub const STORED: u32 = 1;
    /// Already stored (same actor id and sequence).
    pub const DUPLICATE: u32 = 2;
    /// Not stored; the message says why. Not to be retried.
    pub const REJECTED: u32 = 3;
    /// Not stored for a passing reason (shutting down, log write failed); send again later.
    pub const RETRY: u32 = 4;
    /// Interim: replay holds the request and will answer it (a heartbeat).
    pub const WAITING: u32 = 5;
    /// Answer to a last-sequence query: `sequence` is the highest stored.
    pub const SEQUENCE_KNOWN: u32 = 6;
    /// Answer to a last-sequence query: nothing stored from this actor.
    pub const SEQUENCE_UNKNOWN: u32 = 7;
}

/// Bytes of [`InsertReply::message`].
pub const REPLY_MESSAGE_BYTES: usize = 488;

/// Replay's answer on the insert service (512 bytes, fixed size).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("hrl_replay::shm::InsertReply.v1")]
pub struct InsertReply {
    pub status: u32,
    pub message_len: u32,
    pub actor_id: u64,
    pub sequence: u64,
    /// UTF-8, `message_len` bytes used (cut at a character boundary if longer).
    pub message: [u8; REPLY_MESSAGE_BYTES],
}

impl InsertReply {
    pub fn new(status: u32, actor_id: u64, sequence: u64, message: &str) -> InsertReply {
        let mut len = message.len().min(REPLY_MESSAGE_BYTES);
        while !message.is_char_boundary(len) {
            len -= 1;
        }
        let mut bytes = [0u8; REPLY_MESSAGE_BYTES];
        bytes[..len].copy_from_slice(&message.as_bytes()[..len]);
        InsertReply {
            status,
            message_len: len as u32,
            actor_id,
            sequence,
            message: bytes,
        }
    }

    /// The message, tolerating a damaged length.
    pub fn message(&self) -> String {
        let len = (self.message_len as usize).min(REPLY_MESSAGE_BYTES);
        String::from_utf8_lossy(&self.message[..len]).into_owned()
    }
}

/// A learner's request for one batch (0: the table's configured size).
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("hrl_replay::shm::SampleRequest.v1")]
pub struct SampleRequest {
    pub batch_size: u32,
    pub seq_len: u32,
}

/// What a sample-service response slice holds, told apart by its first 8 bytes.
#[derive(Debug, PartialEq, Eq)]
pub enum BatchReply<'a> {
    /// An encoded batch (starts with "HRLBATCH").
    Batch(&'a [u8]),
    /// Replay still holds the request ("HRLWAIT\0").
    Waiting,
    /// Replay cannot serve the request ("HRLERROR" then a UTF-8 message).
    Error(String),
}

pub(crate) const WAITING_MARKER: &[u8; 8] = b"HRLWAIT\0";
pub(crate) const ERROR_MARKER: &[u8; 8] = b"HRLERROR";

impl<'a> BatchReply<'a> {
    pub fn parse(bytes: &'a [u8]) -> BatchReply<'a> {
        if bytes == WAITING_MARKER {
            BatchReply::Waiting
        } else if let Some(message) = bytes.strip_prefix(ERROR_MARKER) {
            BatchReply::Error(String::from_utf8_lossy(message).into_owned())
        } else {
            BatchReply::Batch(bytes)
        }
    }
}

/// Waiting for shared memory to change without a busy loop: a few yields, then sleeps
/// doubling from 20 µs to 1 ms.
#[derive(Default)]
pub(crate) struct Idle {
    rounds: u32,
}

impl Idle {
    pub(crate) fn wait(&mut self) {
        self.rounds = self.rounds.saturating_add(1);
        if self.rounds <= 16 {
            std::thread::yield_now();
        } else {
            let micros = 20u64 << (self.rounds - 16).min(6);
            std::thread::sleep(std::time::Duration::from_micros(micros.min(1000)));
        }
    }

    pub(crate) fn reset(&mut self) {
        self.rounds = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reply_messages_are_cut_at_a_character_boundary() {
        let long = "é".repeat(300); // 600 bytes
        let reply = InsertReply::new(status::REJECTED, 1, 2, &long);
        assert_eq!(reply.message_len as usize, REPLY_MESSAGE_BYTES);
        assert_eq!(reply.message(), "é".repeat(REPLY_MESSAGE_BYTES / 2));
        assert_eq!(InsertReply::new(status::STORED, 1, 2, "ok").message(), "ok");
    }

    #[test]
    fn batch_replies_are_told_apart_by_their_marker() {
        assert_eq!(BatchReply::parse(WAITING_MARKER), BatchReply::Waiting);
        let mut error = ERROR_MARKER.to_vec();
        error.extend_from_slice(b"unknown table");
        assert_eq!(
            BatchReply::parse(&error),
            BatchReply::Error("unknown table".into())
        );
        assert_eq!(
            BatchReply::parse(b"HRLBATCH...."),
            BatchReply::Batch(b"HRLBATCH....")
        );
    }
}
