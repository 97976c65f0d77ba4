//! The gRPC front end: `hrl.v1.Replay` (Insert, Sample, Stats, LastSequence, Episodes, Register) and
//! `hrl.v1.Health`, over [`Replay`].
//!
//! Why this exists: actors and learners on other hosts reach replay over the network with the
//! same bytes the same-host shm path carries (chunk layout in, batch layout out). One handler
//! function per method, each validating first and then calling the library core.
//!
//! [`Replay`] is synchronous (mutexes and condvars, waits on the rate limiter), so every call
//! into it runs on tokio's blocking pool ([`tokio::task::spawn_blocking`]); waits go through
//! [`crate::admission`] in short slices that end on shutdown or when the client hangs up.
//!
//! - **Insert**: requests of one stream are handled one after another, so acks come back in
//!   request order. An ack is sent only once `Replay::insert` returned (the chunk is in the
//!   durable log). The rate limiter's wait is back-pressure: the ack waits. On shutdown the
//!   stream ends after the chunk being stored; a chunk still waiting for the rate limiter gets
//!   RETRY (not stored). When the client hangs up (its stream fails: the actor was killed),
//!   chunks read ahead or still waiting for the rate limiter are dropped unstored and counted
//!   as `abandoned`: none was acknowledged, and a restarted actor asks `LastSequence` and
//!   continues after what replay holds, so nothing of the dead stream lands after that.
//! - **Sample**: a batch is sampled only after the response stream has room for it (a
//!   bounded buffer of one batch), so a slow or gone learner never makes replay count batches
//!   nobody trained on. A batch that could never fit the rate limiter's tolerance or one
//!   gRPC message is refused before anything is sampled.
//! - **Credentials** ([`Gate`], `[server] authenticate`): every method but Health first checks
//!   the caller's job token: Insert and LastSequence take an actor token bound to an actor id,
//!   and only for that id (a chunk whose header names another actor is REJECTED and counted
//!   `foreign_actor`); Register takes any actor token and answers with the id and its bound
//!   token (assigning a fresh id to the job's shared token); Sample and Episodes take the
//!   learner's, Stats either. A refused call changes nothing.
//! - **Bounds** ([`Limits`], from `[server]`): at most `max_insert_streams` Insert and
//!   `max_sample_streams` Sample streams at once (one more gets RESOURCE_EXHAUSTED, and every
//!   open stream goes on), and at most `max_read_ahead_bytes` of chunks read off all Insert
//!   streams and not yet stored (a stream whose next chunk does not fit stops reading until
//!   bytes are freed, so HTTP/2 flow control holds its sender back). Each stream runs at most
//!   one blocking-pool task at a time, and the binary's pool is larger than both stream caps
//!   together, so streams waiting on the rate limiter never starve Stats or LastSequence.

use std::pin::Pin;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use hrl_agent::Batch;
use hrl_proto::credential::{Gate, Role};
use hrl_proto::v1 as pb;
use pb::health_check_response::Status as HealthStatus;
use pb::insert_ack::Outcome;
use tokio::sync::{mpsc, OwnedSemaphorePermit, Semaphore};
use tokio_stream::wrappers::ReceiverStream;
use tokio_stream::Stream;
use tonic::{Code, Request, Response, Status, Streaming};
use tracing::{debug, info_span, warn, Instrument};

use crate::admission::{insert_when_admitted, sample_when_admitted};
use crate::batch_layout::{encode_batch, BatchLayout};
use crate::chunk::ChunkId;
use crate::replay::{Replay, ReplayError, ReplayStats};
use crate::service_config::ServerConfig;
use crate::shutdown::Shutdown;
use crate::table::{InsertOutcome, TableError};

/// What the gRPC clients of one replay may hold at once (see the module doc).
#[derive(Clone, Debug)]
pub struct Limits {
    insert_streams: Arc<Semaphore>,
    max_insert_streams: usize,
    sample_streams: Arc<Semaphore>,
    max_sample_streams: usize,
    read_ahead: Arc<Semaphore>,
    max_message_bytes: usize,
}

impl Limits {
    pub fn new(server: &ServerConfig) -> Limits {
        Limits {
            insert_streams: Arc::new(Semaphore::new(server.max_insert_streams)),
            max_insert_streams: server.max_insert_streams,
            sample_streams: Arc::new(Semaphore::new(server.max_sample_streams)),
            max_sample_streams: server.max_sample_streams,
            read_ahead: Arc::new(Semaphore::new(server.max_read_ahead_bytes)),
            max_message_bytes: server.max_message_bytes,
        }
    }

    fn stream(
        streams: &Arc<Semaphore>,
        max: usize,
        kind: &str,
        field: &str,
    ) -> Result<OwnedSemaphorePermit, Status> {
        streams.clone().try_acquire_owned().map_err(|_| {
            Status::resource_exhausted(format!(
                "replay serves at most {max} {kind} streams at once and all of them are open; \
                 retry later, or raise server.{field}"
            ))
        })
    }
}

/// The `hrl.v1.Replay` service.
#[derive(Clone, Debug)]
pub struct ReplayGrpc {
    replay: Arc<Replay>,
    shutdown: Shutdown,
    limits: Limits,
    gate: Gate,
}

impl ReplayGrpc {
    pub fn new(replay: Arc<Replay>, shutdown: Shutdown, limits: Limits, gate: Gate) -> ReplayGrpc {
        ReplayGrpc {
            replay,
            shutdown,
            limits,
            gate,
        }
    }
}

type BoxStream<T> = Pin<Box<dyn Stream<Item = Result<T, Status>> + Send + 'static>>;

#[tonic::async_trait]
impl pb::replay_server::Replay for ReplayGrpc {
    type InsertStream = BoxStream<pb::InsertAck>;
    type SampleStream = BoxStream<pb::SampledBatch>;

    async fn insert(
        &self,
        request: Request<Streaming<pb::InsertRequest>>,
    ) -> Result<Response<Self::InsertStream>, Status> {
        let bound = self.gate.admit_actor(&request, "Insert")?;
        let stream = Limits::stream(
            &self.limits.insert_streams,
            self.limits.max_insert_streams,
            "Insert",
            "max_insert_streams",
        )?;
        let span = info_span!("insert_stream", peer = ?request.remote_addr());
        let incoming = request.into_inner();
        let (acks, receiver) = mpsc::channel(16);
        let (replay, shutdown) = (self.replay.clone(), self.shutdown.clone());
        let read_ahead = self.limits.read_ahead.clone();
        tokio::spawn(
            async move {
                insert_stream(replay, shutdown, incoming, acks, read_ahead, bound).await;
                drop(stream);
            }
            .instrument(span),
        );
        Ok(Response::new(Box::pin(ReceiverStream::new(receiver))))
    }

    async fn sample(
        &self,
        request: Request<pb::SampleRequest>,
    ) -> Result<Response<Self::SampleStream>, Status> {
        self.gate.admit(&request, "Sample", &[Role::Learner])?;
        let span = info_span!("sample_stream", peer = ?request.remote_addr());
        let request = request.into_inner();
        let table_config = self
            .replay
            .config()
            .tables
            .get(&request.table)
            .ok_or_else(|| unknown_table(&self.replay, &request.table))?;
        let shape = SampleShape {
            table: request.table.clone(),
            batch_size: nonzero_or(request.batch_size, table_config.batch_size),
            seq_len: nonzero_or(request.seq_len, table_config.seq_len),
            max_batches: request.max_batches,
        };
        let steps = (shape.batch_size * shape.seq_len) as f64;
        if steps > 2.0 * table_config.tolerance {
            return Err(Status::invalid_argument(format!(
                "table '{}': a sample of {} x {} = {steps} steps can never fit its rate limiter \
                 tolerance of {} sampled steps; ask for at most {} steps per batch",
                shape.table,
                shape.batch_size,
                shape.seq_len,
                table_config.tolerance,
                2.0 * table_config.tolerance
            )));
        }
        let (proprio_size, action_size) = self
            .replay
            .table(&shape.table)
            .map_err(|e| Status::not_found(e.to_string()))?
            .sizes();
        let encoded = BatchLayout::new(
            shape.batch_size as u64,
            shape.seq_len as u64,
            proprio_size.unwrap_or(0) as u64,
            action_size.unwrap_or(0) as u64,
        )
        .map(|layout| layout.total);
        // The SampledBatch message adds a few bytes of framing to the batch.
        let room = self.limits.max_message_bytes.saturating_sub(1024);
        if encoded.is_none_or(|bytes| bytes > room) {
            return Err(Status::invalid_argument(format!(
                "table '{}': a batch of {} x {} steps is {} bytes encoded, more than one gRPC message \
                 may carry (server.max_message_bytes = {}); ask for fewer or shorter sequences",
                shape.table,
                shape.batch_size,
                shape.seq_len,
                encoded.map_or("too many".to_string(), |b| b.to_string()),
                self.limits.max_message_bytes
            )));
        }
        let stream = Limits::stream(
            &self.limits.sample_streams,
            self.limits.max_sample_streams,
            "Sample",
            "max_sample_streams",
        )?;
        let (batches, receiver) = mpsc::channel(1);
        let (replay, shutdown) = (self.replay.clone(), self.shutdown.clone());
        tokio::spawn(
            async move {
                sample_stream(replay, shutdown, shape, batches).await;
                drop(stream);
            }
            .instrument(span),
        );
        Ok(Response::new(Box::pin(ReceiverStream::new(receiver))))
    }

    #[tracing::instrument(skip_all)]
    async fn stats(
        &self,
        request: Request<pb::StatsRequest>,
    ) -> Result<Response<pb::StatsResponse>, Status> {
        self.gate
            .admit(&request, "Stats", &[Role::Learner, Role::Actor])?;
        let replay = self.replay.clone();
        let stats = tokio::task::spawn_blocking(move || replay.stats())
            .await
            .map_err(|e| Status::internal(format!("stats task failed: {e}")))?;
        Ok(Response::new(stats_to_proto(&self.replay, &stats)))
    }

    #[tracing::instrument(skip_all, fields(table, actor_id))]
    async fn last_sequence(
        &self,
        request: Request<pb::LastSequenceRequest>,
    ) -> Result<Response<pb::LastSequenceResponse>, Status> {
        let bound = self.gate.admit_actor(&request, "LastSequence")?;
        let request = request.into_inner();
        if let Some(id) = bound.filter(|&id| id != request.actor_id) {
            return Err(Status::permission_denied(format!(
                "replay LastSequence: asked for actor {}, but the credential is actor {id}'s; an \
                 actor asks only for its own sequence numbers",
                request.actor_id
            )));
        }
        tracing::Span::current()
            .record("table", request.table.as_str())
            .record("actor_id", request.actor_id);
        let replay = self.replay.clone();
        let found = tokio::task::spawn_blocking(move || {
            replay.max_sequence(&request.table, request.actor_id)
        })
        .await
        .map_err(|e| Status::internal(format!("last-sequence task failed: {e}")))?;
        match found {
            Ok(sequence) => Ok(Response::new(pb::LastSequenceResponse {
                known: sequence.is_some(),
                sequence: sequence.unwrap_or(0),
            })),
            Err(e @ ReplayError::UnknownTable { .. }) => Err(Status::not_found(e.to_string())),
            Err(e) => Err(Status::internal(e.to_string())),
        }
    }

    #[tracing::instrument(skip_all, fields(table))]
    async fn episodes(
        &self,
        request: Request<pb::EpisodesRequest>,
    ) -> Result<Response<pb::EpisodesResponse>, Status> {
        self.gate.admit(&request, "Episodes", &[Role::Learner])?;
        let request = request.into_inner();
        tracing::Span::current().record("table", request.table.as_str());
        let limit = match request.limit {
            0 => EPISODES_LIMIT,
            n => (n as usize).min(EPISODES_LIMIT),
        };
        let replay = self.replay.clone();
        let found = tokio::task::spawn_blocking(move || {
            replay.episodes_after(&request.table, request.after, limit)
        })
        .await
        .map_err(|e| Status::internal(format!("episodes task failed: {e}")))?;
        match found {
            Ok(since) => Ok(Response::new(pb::EpisodesResponse {
                episodes: since.episodes.into_iter().map(Into::into).collect(),
                finished: since.finished,
                env_steps: since.env_steps,
                dropped: since.dropped,
            })),
            Err(e @ ReplayError::UnknownTable { .. }) => Err(Status::not_found(e.to_string())),
            Err(e) => Err(Status::internal(e.to_string())),
        }
    }

    #[tracing::instrument(skip_all, fields(actor_id))]
    async fn register(
        &self,
        request: Request<pb::RegisterRequest>,
    ) -> Result<Response<pb::RegisterResponse>, Status> {
        let identity = self.gate.admit(&request, "Register", &[Role::Actor])?;
        let actor_id = match identity.actor_id {
            // A bound token already names its actor: the same answer every time.
            Some(id) => id,
            None => {
                let replay = self.replay.clone();
                tokio::task::spawn_blocking(move || replay.assign_actor_id())
                    .await
                    .map_err(|e| Status::internal(format!("register task failed: {e}")))?
                    .map_err(|e| Status::unavailable(format!("replay Register: {e}")))?
            }
        };
        tracing::Span::current().record("actor_id", actor_id);
        tracing::info!(
            actor_id,
            assigned = identity.actor_id.is_none(),
            "actor registered"
        );
        Ok(Response::new(pb::RegisterResponse {
            actor_id,
            token: self.gate.mint_actor_token(actor_id).unwrap_or_default(),
        }))
    }
}

/// The most episodes one Episodes answer carries.
pub const EPISODES_LIMIT: usize = 1024;

/// Chunks of one Insert stream read and decoded ahead of the one being stored, so reading
/// the next chunk off the socket overlaps with storing this one.
const INSERT_READ_AHEAD: usize = 4;

/// Handles one Insert stream: chunks are stored (or refused) one after another, in order.
async fn insert_stream(
    replay: Arc<Replay>,
    shutdown: Shutdown,
    mut incoming: Streaming<pb::InsertRequest>,
    acks: mpsc::Sender<Result<pb::InsertAck, Status>>,
    read_ahead: Arc<Semaphore>,
    bound: Option<u64>,
) {
    // An `Err` is a request the stream could not deliver (too large, not protobuf): the chunks
    // before it are stored and acknowledged in order, then the sender gets the error.
    let (read, mut requests) = mpsc::channel::<
        Result<(pb::InsertRequest, OwnedSemaphorePermit), Status>,
    >(INSERT_READ_AHEAD);
    let reading = shutdown.clone();
    // Set when the client's stream fails (not on a clean end of stream: then every chunk it
    // sent is still stored and acknowledged, unless the client is gone before its ack, which
    // `acks.is_closed()` tells: a killed client's request stream may end cleanly first).
    let hung_up = Arc::new(AtomicBool::new(false));
    let reader_hung_up = hung_up.clone();
    tokio::spawn(async move {
        loop {
            let next = tokio::select! {
                biased;
                _ = reading.wait() => break,
                next = incoming.message() => next,
            };
            match next {
                Ok(Some(request)) => {
                    // The chunk's bytes count against every stream's read-ahead until it is
                    // stored; while they do not fit, this stream reads nothing more.
                    let bytes = u32::try_from(request.chunk.len().max(1)).unwrap_or(u32::MAX);
                    let permit = tokio::select! {
                        biased;
                        _ = reading.wait() => break,
                        permit = read_ahead.clone().acquire_many_owned(bytes) => match permit {
                            Ok(permit) => permit,
                            Err(_) => break,
                        },
                    };
                    if read.send(Ok((request, permit))).await.is_err() {
                        break;
                    }
                }
                Ok(None) => break,
                // The sender is still there but sent something that is not an InsertRequest
                // within the limits (tonic's decoder refused it): tell it why, in order.
                Err(status) if undeliverable(&status) => {
                    warn!(%status, "insert stream carried a request that cannot be read");
                    let _ = read.send(Err(status)).await;
                    break;
                }
                Err(status) => {
                    debug!(%status, "insert stream ended by the client");
                    reader_hung_up.store(true, Ordering::SeqCst);
                    break;
                }
            }
        }
    });
    // Acks go out in request order from their own task, so that a stored chunk's wait for
    // its fsync overlaps the writing of the next chunks of this stream (which that fsync, or
    // the next one, then covers: group commit within one actor's stream).
    let (next_ack, mut ready) = mpsc::channel::<NextAck>(DURABLE_AHEAD);
    let acking = acks.clone();
    let acker = tokio::spawn(async move {
        while let Some(next) = ready.recv().await {
            let ack = match next {
                NextAck::Now(ack) => ack,
                // One wait at a time, in order (durability is monotone: once one returns, the
                // chunks written before its fsync began return at once), so a stream holds at
                // most two blocking threads: this wait and the next chunk's insert.
                NextAck::Durable(waiting) => match tokio::task::spawn_blocking(waiting).await {
                    Ok(ack) => ack,
                    Err(e) => {
                        warn!(error = %e, "a durability wait failed; the stream ends unacknowledged");
                        break;
                    }
                },
                NextAck::Unreadable(status) => {
                    let _ = acking.send(Err(status)).await;
                    break;
                }
            };
            let retry = ack.outcome == Outcome::Retry as i32;
            if acking.send(Ok(ack)).await.is_err() || retry {
                break;
            }
        }
    });
    loop {
        // Chunks read ahead but not started when shutdown comes are not acknowledged; the
        // client re-sends them.
        // `_read_ahead` gives the chunk's bytes back to the read-ahead budget when dropped,
        // after the chunk is stored (or refused).
        let (request, _read_ahead) = tokio::select! {
            biased;
            _ = shutdown.wait() => break,
            request = requests.recv() => match request {
                Some(Ok(request)) => request,
                Some(Err(status)) => {
                    let _ = next_ack.send(NextAck::Unreadable(status)).await;
                    break;
                }
                None => break,
            },
        };
        if hung_up.load(Ordering::SeqCst) || acks.is_closed() || next_ack.is_closed() {
            abandon(&replay, &request);
            while let Ok(Ok((request, _))) = requests.try_recv() {
                abandon(&replay, &request);
            }
            break;
        }
        let Some(next) = insert_one(
            replay.clone(),
            shutdown.clone(),
            hung_up.clone(),
            acks.clone(),
            request,
            bound,
        )
        .await
        else {
            continue;
        };
        let retry = matches!(&next, NextAck::Now(ack) if ack.outcome == Outcome::Retry as i32);
        if next_ack.send(next).await.is_err() || retry {
            break;
        }
    }
    // Stored chunks still waiting for their fsync are acknowledged before the stream ends.
    drop(next_ack);
    let _ = acker.await;
}

/// How many stored chunks of one stream may wait for their acks (their fsync) at once; the
/// client's `max_in_flight` bounds it too.
const DURABLE_AHEAD: usize = 16;

/// A stream's next ack, in request order.
enum NextAck {
    /// Known at once: rejected, retry, or stored under a lossy fsync policy.
    Now(pb::InsertAck),
    /// Stored; acknowledged when its fsync (shared with what is written meanwhile) is done:
    /// the wait, run on the blocking pool by the acking task.
    Durable(Box<dyn FnOnce() -> pb::InsertAck + Send>),
    /// A request the stream could not read: sent to the client after the acks before it.
    Unreadable(Status),
}

/// Whether a failed read of an Insert stream is the request's fault (too large, or bytes that
/// are not an InsertRequest) rather than the sender hanging up.
fn undeliverable(status: &Status) -> bool {
    matches!(
        status.code(),
        Code::OutOfRange | Code::ResourceExhausted | Code::Internal | Code::InvalidArgument
    ) && !status.message().contains("h2 protocol error")
}

/// Counts a chunk of a hung-up stream that is dropped unstored.
fn abandon(replay: &Replay, request: &pb::InsertRequest) {
    let id = ChunkId::peek(&request.chunk);
    debug!(table = %request.table, ?id, "the sender hung up; chunk dropped unstored");
    if let Ok(table) = replay.table(&request.table) {
        table.count_abandoned();
    }
}

/// Stores one chunk on the blocking pool and says what to answer (a [`NextAck::Durable`]
/// still waits for its fsync); `None` when the sender hung up (its stream failed, or nobody
/// reads `acks` any more) while the chunk waited for the rate limiter (dropped unstored,
/// counted as abandoned).
async fn insert_one(
    replay: Arc<Replay>,
    shutdown: Shutdown,
    hung_up: Arc<AtomicBool>,
    acks: mpsc::Sender<Result<pb::InsertAck, Status>>,
    request: pb::InsertRequest,
    bound: Option<u64>,
) -> Option<NextAck> {
    let id = ChunkId::peek(&request.chunk);
    let (actor_id, sequence) = id.map_or((0, 0), |id| (id.actor_id, id.sequence));
    // An actor sends only its own chunks: the header's id must be the credential's. (Bytes
    // too damaged to name an actor go on to be refused as malformed.)
    if let Some(own) = bound.filter(|&own| id.is_some() && own != actor_id) {
        if let Ok(table) = replay.table(&request.table) {
            table.count_foreign_actor();
        }
        let error = format!(
            "chunk of actor {actor_id} sent with actor {own}'s credential; an actor sends only its \
             own chunks (the chunk header's actor_id must be the id its token is bound to)"
        );
        warn!(table = %request.table, actor_id, sequence, %error, "chunk rejected");
        return Some(NextAck::Now(pb::InsertAck {
            actor_id,
            sequence,
            outcome: Outcome::Rejected as i32,
            error,
        }));
    }
    let span = info_span!("insert", table = %request.table, actor_id, sequence);
    let table = request.table.clone();
    let waiting = replay.clone();
    let result = tokio::task::spawn_blocking(move || {
        let outcome = insert_when_admitted(&waiting, &request.table, &request.chunk, || {
            !shutdown.is_triggered() && !hung_up.load(Ordering::SeqCst) && !acks.is_closed()
        });
        if matches!(outcome, Ok(None)) && !shutdown.is_triggered() {
            abandon(&waiting, &request);
            return None;
        }
        Some(outcome)
    })
    .instrument(span.clone())
    .await
    .transpose()?;
    let rejected_table = table.clone();
    let answer = move |result: Result<Option<InsertOutcome>, String>, span: &tracing::Span| {
        let (outcome, error) = match result {
            Ok(Some(InsertOutcome::Inserted { .. })) => (Outcome::Stored, String::new()),
            Ok(Some(InsertOutcome::Duplicate)) => (Outcome::Duplicate, String::new()),
            Ok(None) => (
                Outcome::Retry,
                "replay is shutting down; the chunk was not stored, send it again once replay is back"
                    .to_string(),
            ),
            Err(error) => (Outcome::Retry, error),
        };
        span.in_scope(|| match outcome {
            Outcome::Retry => warn!(%table, %error, "chunk not stored; client told to retry"),
            _ => debug!(outcome = ?outcome, "chunk acknowledged"),
        });
        pb::InsertAck {
            actor_id,
            sequence,
            outcome: outcome as i32,
            error,
        }
    };
    Some(match result {
        Ok(Ok(Some((outcome, Some(pending))))) => NextAck::Durable(Box::new(move || {
            // The log could not be made durable: not the chunk's fault; not acknowledged.
            let synced = replay.wait_durable(&pending).map_err(|e| e.to_string());
            answer(synced.map(|()| Some(outcome)), &span)
        })),
        Ok(Ok(Some((outcome, None)))) => NextAck::Now(answer(Ok(Some(outcome)), &span)),
        Ok(Ok(None)) => NextAck::Now(answer(Ok(None), &span)),
        // The log could not be written: not the chunk's fault, and not stored.
        Ok(Err(e @ ReplayError::Log { .. })) => NextAck::Now(answer(Err(e.to_string()), &span)),
        Ok(Err(e)) => {
            let error = e.to_string();
            span.in_scope(|| warn!(table = %rejected_table, %error, "chunk rejected"));
            NextAck::Now(pb::InsertAck {
                actor_id,
                sequence,
                outcome: Outcome::Rejected as i32,
                error,
            })
        }
        Err(e) => NextAck::Now(answer(Err(format!("insert task failed: {e}")), &span)),
    })
}

struct SampleShape {
    table: String,
    batch_size: usize,
    seq_len: usize,
    max_batches: u64,
}

/// Feeds one Sample stream: waits for room, samples, encodes, sends; until `max_batches`,
/// the client hangs up, or shutdown.
async fn sample_stream(
    replay: Arc<Replay>,
    shutdown: Shutdown,
    shape: SampleShape,
    batches: mpsc::Sender<Result<pb::SampledBatch, Status>>,
) {
    let shape = Arc::new(shape);
    let mut sent = 0u64;
    while shape.max_batches == 0 || sent < shape.max_batches {
        let permit = tokio::select! {
            biased;
            _ = shutdown.wait() => break,
            permit = batches.clone().reserve_owned() => match permit {
                Ok(permit) => permit,
                Err(_) => break, // the client hung up
            },
        };
        let (replay, shutdown, shape, probe) = (
            replay.clone(),
            shutdown.clone(),
            shape.clone(),
            batches.clone(),
        );
        let sampled = tokio::task::spawn_blocking(move || -> Result<Option<Vec<u8>>, Status> {
            let table = replay
                .table(&shape.table)
                .map_err(|e| Status::not_found(e.to_string()))?;
            let mut batch = Batch::zeros(0, 0, 0, 0);
            let done = sample_when_admitted(
                table,
                shape.batch_size,
                shape.seq_len,
                &mut rand::thread_rng(),
                &mut batch,
                || !shutdown.is_triggered() && !probe.is_closed(),
            )
            .map_err(|e| match e {
                TableError::InvalidRequest { .. } => Status::invalid_argument(e.to_string()),
                e => Status::internal(e.to_string()),
            })?;
            Ok(done.then(|| encode_batch(&batch)))
        })
        .await;
        match sampled {
            Ok(Ok(Some(batch))) => {
                permit.send(Ok(pb::SampledBatch { batch }));
                sent += 1;
            }
            Ok(Ok(None)) => break,
            Ok(Err(status)) => {
                permit.send(Err(status));
                break;
            }
            Err(e) => {
                permit.send(Err(Status::internal(format!("sample task failed: {e}"))));
                break;
            }
        }
    }
    debug!(sent, "sample stream ended");
}

fn nonzero_or(requested: u32, configured: usize) -> usize {
    if requested == 0 {
        configured
    } else {
        requested as usize
    }
}

fn unknown_table(replay: &Replay, name: &str) -> Status {
    // Goes through Replay so the unknown-table counter moves like it does for inserts.
    match replay.table(name) {
        Err(e) => Status::not_found(e.to_string()),
        Ok(_) => Status::internal(format!("table '{name}' has no config")),
    }
}

/// The proto form of [`ReplayStats`].
pub fn stats_to_proto(replay: &Replay, stats: &ReplayStats) -> pb::StatsResponse {
    let tables = stats
        .tables
        .iter()
        .map(|(name, t)| {
            let log = stats.logs.get(name);
            let config = replay.config().tables.get(name);
            pb::TableStats {
                name: name.clone(),
                steps: t.steps,
                chunks: t.chunks,
                episodes: t.episodes,
                inserted_steps: t.inserted_steps,
                sampled_steps: t.sampled_steps,
                samples_per_insert: t.samples_per_insert,
                insert_steps_per_second: t.insert_steps_per_sec,
                sample_steps_per_second: t.sample_steps_per_sec,
                rejected: [
                    ("malformed".to_string(), t.rejected.malformed),
                    ("wrong_shape".to_string(), t.rejected.wrong_shape),
                    ("rate_limited".to_string(), t.rejected.rate_limited),
                    ("abandoned".to_string(), t.rejected.abandoned),
                    ("sequence".to_string(), t.rejected.sequence),
                    ("foreign_actor".to_string(), t.rejected.foreign_actor),
                ]
                .into_iter()
                .collect(),
                duplicates: t.rejected.duplicate,
                inserted_chunks: t.inserted_chunks,
                recovered_steps: t.recovered_steps,
                recovered_chunks: t.recovered_chunks,
                evicted_steps: t.evicted_steps,
                evicted_chunks: t.evicted_chunks,
                sampled_batches: t.sampled_batches,
                samples_rate_limited: t.samples_rate_limited,
                log_records: log.map_or(0, |l| l.records),
                log_bytes: log.map_or(0, |l| l.bytes),
                log_segments: log.map_or(0, |l| l.segments as u64),
                target_samples_per_insert: config.map_or(0.0, |c| c.samples_per_insert),
                tolerance: config.map_or(0.0, |c| c.tolerance),
            }
        })
        .collect();
    pb::StatsResponse {
        tables,
        unknown_table: stats.unknown_table,
    }
}

/// The `hrl.v1.Health` service of one process: SERVING until shutdown begins. Replay, the
/// learner and the actors all serve it, each under its own component name.
#[derive(Clone, Debug)]
pub struct HealthGrpc {
    component: &'static str,
    shutdown: Shutdown,
}

impl HealthGrpc {
    /// Health of the replay process.
    pub fn new(shutdown: Shutdown) -> HealthGrpc {
        HealthGrpc::for_component("replay", shutdown)
    }

    /// Health of `component` ("actor", "learner", ...).
    pub fn for_component(component: &'static str, shutdown: Shutdown) -> HealthGrpc {
        HealthGrpc {
            component,
            shutdown,
        }
    }
}

#[tonic::async_trait]
impl pb::health_server::Health for HealthGrpc {
    #[tracing::instrument(skip_all)]
    async fn check(
        &self,
        _request: Request<pb::HealthCheckRequest>,
    ) -> Result<Response<pb::HealthCheckResponse>, Status> {
        let (status, detail) = if self.shutdown.is_triggered() {
            (
                HealthStatus::NotServing,
                "shutting down: draining and flushing",
            )
        } else {
            (HealthStatus::Serving, "")
        };
        Ok(Response::new(pb::HealthCheckResponse {
            status: status as i32,
            component: self.component.into(),
            detail: detail.into(),
        }))
    }
}
