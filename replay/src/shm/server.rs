//! Replay's side of the shm front end: two threads per table, one answering insert requests,
//! one answering sample requests (see the module doc of `shm` for the protocol).
//!
//! Each thread owns its iceoryx2 node and server port (`ipc::Service` ports are not `Send`).
//! Inserts and samples have their own threads because each may wait on the rate limiter for
//! the other. A thread takes every request off the port into its own queue, answers them in
//! arrival order, and while it waits (rate limiter, long queue) sends every request it holds
//! a `WAITING` heartbeat each [`HEARTBEAT_INTERVAL`]. Last-sequence queries are answered as
//! soon as they arrive. On shutdown the request being stored is finished and acknowledged;
//! requests not yet started get `RETRY`.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use hrl_agent::Batch;
use iceoryx2::active_request::ActiveRequest;
use iceoryx2::port::server::Server;
use iceoryx2::prelude::*;
use rand::SeedableRng;
use thiserror::Error;
use tracing::{debug, debug_span, info, warn};

use super::{
    insert_service_name, sample_service_name, status, Idle, InsertHeader, InsertReply,
    SampleRequest, ERROR_MARKER, HEARTBEAT_INTERVAL, KIND_INSERT, KIND_LAST_SEQUENCE,
    WAITING_MARKER,
};
use crate::admission::{insert_when_admitted, sample_when_admitted};
use crate::batch_layout::{encode_batch_into, encoded_len, BatchLayout};
use crate::chunk::ChunkId;
use crate::config::TableConfig;
use crate::replay::{Durability, Replay, ReplayError};
use crate::shutdown::Shutdown;
use crate::table::InsertOutcome;

/// Chunks one actor may have in flight (the service's `max_active_requests_per_client`).
pub const MAX_IN_FLIGHT_PER_ACTOR: usize = 16;
/// Sample requests one learner may keep open (its largest `prefetch`).
pub const MAX_PREFETCH_PER_LEARNER: usize = 4;

type InsertServer = Server<ipc::Service, [u8], InsertHeader, InsertReply, ()>;
type InsertRequestIn = ActiveRequest<ipc::Service, [u8], InsertHeader, InsertReply, ()>;
type SampleServer = Server<ipc::Service, SampleRequest, (), [u8], ()>;
type SampleRequestIn = ActiveRequest<ipc::Service, SampleRequest, (), [u8], ()>;

/// Settings of the shm front end (from the `[server]` config section).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ShmOptions {
    /// Service names start with this (see `shm::insert_service_name`).
    pub prefix: String,
    pub max_actors: usize,
    pub max_learners: usize,
}

/// Why the shm front end could not start or stopped.
#[derive(Debug, Error)]
pub enum ShmError {
    #[error(
        "shm service '{service}': {detail}; is another replay using the same shm_prefix, or \
         was one started with other limits? Use another [server] shm_prefix"
    )]
    Setup { service: String, detail: String },
    #[error("shm service '{service}': {detail}")]
    Serve { service: String, detail: String },
    #[error("shm thread for '{service}' panicked")]
    Panicked { service: String },
}

/// The running shm front end: its threads and their stop flag.
#[derive(Debug)]
pub struct ShmFrontEnd {
    threads: Vec<(String, JoinHandle<Result<(), ShmError>>)>,
    stop: Arc<AtomicBool>,
}

/// When a serving thread should stop: the service's shutdown or the front end's own flag.
#[derive(Clone)]
struct Stop {
    shutdown: Shutdown,
    stop: Arc<AtomicBool>,
}

impl Stop {
    fn now(&self) -> bool {
        self.shutdown.is_triggered() || self.stop.load(Ordering::Relaxed)
    }
}

impl ShmFrontEnd {
    /// Creates every table's insert and sample service and starts serving them. Returns
    /// once all services exist (clients can connect), or the first setup error.
    pub fn start(
        replay: Arc<Replay>,
        options: &ShmOptions,
        shutdown: Shutdown,
    ) -> Result<ShmFrontEnd, ShmError> {
        let mut front_end = ShmFrontEnd {
            threads: Vec::new(),
            stop: Arc::new(AtomicBool::new(false)),
        };
        let stop = Stop {
            shutdown,
            stop: front_end.stop.clone(),
        };
        for table in replay.config().tables.keys() {
            let insert = insert_service_name(&options.prefix, table);
            let sample = sample_service_name(&options.prefix, table);
            let started = front_end
                .spawn(insert, {
                    let (replay, table, options, stop) =
                        (replay.clone(), table.clone(), options.clone(), stop.clone());
                    move |service, ready| {
                        run_inserts(&replay, &table, &options, &service, &stop, ready)
                    }
                })
                .and_then(|()| {
                    front_end.spawn(sample, {
                        let (replay, table, options, stop) =
                            (replay.clone(), table.clone(), options.clone(), stop.clone());
                        move |service, ready| {
                            run_samples(&replay, &table, &options, &service, &stop, ready)
                        }
                    })
                });
            if let Err(e) = started {
                // The setup error is the one to report; the threads started so far just stop.
                let _ = front_end.stop_and_join();
                return Err(e);
            }
        }
        Ok(front_end)
    }

    /// Starts one serving thread and waits until it created its service (or failed to).
    fn spawn(
        &mut self,
        service: String,
        body: impl FnOnce(String, mpsc::Sender<Result<(), ShmError>>) -> Result<(), ShmError>
            + Send
            + 'static,
    ) -> Result<(), ShmError> {
        let (ready, started) = mpsc::channel();
        let name = service.clone();
        let thread = std::thread::Builder::new()
            .name(format!("shm {service}"))
            .spawn(move || body(name, ready))
            .map_err(|e| ShmError::Setup {
                service: service.clone(),
                detail: format!("cannot start its thread: {e}"),
            })?;
        let outcome = started.recv().unwrap_or_else(|_| {
            Err(ShmError::Panicked {
                service: service.clone(),
            })
        });
        self.threads.push((service, thread));
        outcome
    }

    /// Stops every thread (requests being stored are finished and acknowledged) and waits.
    pub fn stop_and_join(self) -> Result<(), ShmError> {
        self.stop.store(true, Ordering::Relaxed);
        let mut first_error = Ok(());
        for (service, thread) in self.threads {
            let result = thread.join().unwrap_or(Err(ShmError::Panicked { service }));
            if let Err(e) = result {
                warn!(error = %e, "shm thread ended with an error");
                if first_error.is_ok() {
                    first_error = Err(e);
                }
            }
        }
        first_error
    }
}

fn create_node(service: &str) -> Result<Node<ipc::Service>, ShmError> {
    NodeBuilder::new()
        // Replay handles SIGINT/SIGTERM itself (graceful shutdown); iceoryx2 must not.
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| ShmError::Setup {
            service: service.to_string(),
            detail: format!("cannot create an iceoryx2 node: {e}"),
        })
}

fn service_name(service: &str) -> Result<ServiceName, ShmError> {
    ServiceName::new(service).map_err(|e| ShmError::Setup {
        service: service.to_string(),
        detail: format!("not a valid iceoryx2 service name: {e}"),
    })
}

fn setup_error(service: &str) -> impl Fn(String) -> ShmError + '_ {
    move |detail| ShmError::Setup {
        service: service.to_string(),
        detail,
    }
}

fn serve_error(service: &str) -> impl Fn(String) -> ShmError + '_ {
    move |detail| ShmError::Serve {
        service: service.to_string(),
        detail,
    }
}

fn run_inserts(
    replay: &Replay,
    table: &str,
    options: &ShmOptions,
    service: &str,
    stop: &Stop,
    ready: mpsc::Sender<Result<(), ShmError>>,
) -> Result<(), ShmError> {
    let setup = || -> Result<(Node<ipc::Service>, InsertServer), ShmError> {
        let node = create_node(service)?;
        let factory = node
            .service_builder(&service_name(service)?)
            .request_response::<[u8], InsertReply>()
            .request_user_header::<InsertHeader>()
            .max_servers(1)
            .max_clients(options.max_actors)
            .max_nodes(options.max_actors + options.max_learners + 2)
            .max_active_requests_per_client(MAX_IN_FLIGHT_PER_ACTOR)
            .max_response_buffer_size(4)
            .enable_safe_overflow_for_requests(false)
            .enable_safe_overflow_for_responses(true)
            .open_or_create()
            .map_err(|e| setup_error(service)(e.to_string()))?;
        let server = factory
            .server_builder()
            .create()
            .map_err(|e| setup_error(service)(e.to_string()))?;
        Ok((node, server))
    };
    let (node, server) = match setup() {
        Ok(ports) => {
            let _ = ready.send(Ok(()));
            ports
        }
        Err(e) => {
            let _ = ready.send(Err(e));
            return Ok(());
        }
    };
    info!(service, "shm insert service ready");
    let mut reaper = Reaper::new(&node);
    let mut held = Held::new();
    let mut idle = Idle::default();
    let mut unsynced = Vec::new();
    loop {
        if stop.now() {
            flush_unsynced(replay, &mut unsynced);
            // Everything on the port too, so no sender waits for its ack timeout to notice.
            if let Err(e) = held.take_inserts(&server, replay, table) {
                debug!(error = %e, "could not take the last shm requests");
            }
            held.answer_all(|request| {
                reply(
                    request,
                    status::RETRY,
                    None,
                    "replay is shutting down; the chunk was not stored, send it again once replay is back",
                )
            });
            return Ok(());
        }
        held.take_inserts(&server, replay, table)
            .map_err(serve_error(service))?;
        let Some(request) = held.queue.pop_front() else {
            // Nothing more to write now: one fsync for the chunks stored since the last.
            flush_unsynced(replay, &mut unsynced);
            idle.wait();
            continue;
        };
        idle.reset();
        reaper.tick();
        if !request.is_connected() {
            abandon(replay, table, &request);
            continue;
        }
        answer_insert(
            replay,
            table,
            &server,
            request,
            &mut held,
            stop,
            &mut reaper,
            &mut unsynced,
        );
        if unsynced.len() >= MAX_UNSYNCED {
            flush_unsynced(replay, &mut unsynced);
        }
        held.heartbeat_if_due(None, |r| {
            reply(r, status::WAITING, None, "");
        });
    }
}

/// Stores one chunk (waiting for the rate limiter as needed) and answers it, or, when it
/// is stored and waits for an fsync (`before_ack`), adds it to `unsynced`: the chunks taken
/// off the port together share that fsync ([`flush_unsynced`]).
#[allow(clippy::too_many_arguments)]
fn answer_insert(
    replay: &Replay,
    table: &str,
    server: &InsertServer,
    request: InsertRequestIn,
    held: &mut Held<InsertRequestIn>,
    stop: &Stop,
    reaper: &mut Reaper,
    unsynced: &mut Vec<Unsynced>,
) {
    // One copy out of the shared segment before anything reads it: the sender still maps
    // that memory, and bytes it rewrote between the decode and the log append would leave a
    // logged record that does not decode (and a replay that cannot restart).
    let owned = request.payload().to_vec();
    let bytes = owned.as_slice();
    let id = ChunkId::peek(bytes);
    let _span = debug_span!(
        "shm_insert",
        table,
        actor_id = id.map(|i| i.actor_id),
        sequence = id.map(|i| i.sequence)
    )
    .entered();
    if request.user_header().kind != KIND_INSERT {
        let kind = request.user_header().kind;
        reply(
            &request,
            status::REJECTED,
            id,
            &format!("unknown shm request kind {kind}; this replay knows insert (1) and last-sequence (2)"),
        );
        return;
    }
    let result = insert_when_admitted(replay, table, bytes, || {
        // Held back by the rate limiter: the chunks stored before this one are not kept
        // waiting for their acks meanwhile.
        flush_unsynced(replay, unsynced);
        if let Err(e) = held.take_inserts(server, replay, table) {
            warn!(error = %e, "could not take shm requests while waiting");
        }
        held.heartbeat_if_due(Some(&request), |r| {
            reply(r, status::WAITING, None, "");
        });
        reaper.tick();
        !stop.now() && request.is_connected()
    });
    let result = match result {
        Ok(Some((outcome, Some(pending)))) => {
            unsynced.push(Unsynced {
                request,
                id,
                outcome,
                pending,
            });
            return;
        }
        Ok(stored) => Ok(stored.map(|(outcome, _)| outcome)),
        Err(e) => Err(e),
    };
    if matches!(result, Ok(None)) && !stop.now() {
        abandon(replay, table, &request);
        return;
    }
    let (status, message) = match result {
        Ok(Some(InsertOutcome::Inserted { .. })) => (status::STORED, String::new()),
        Ok(Some(InsertOutcome::Duplicate)) => (status::DUPLICATE, String::new()),
        Ok(None) => (
            status::RETRY,
            "replay is shutting down; the chunk was not stored, send it again once replay is back"
                .to_string(),
        ),
        Err(e @ ReplayError::Log { .. }) => (status::RETRY, e.to_string()),
        Err(e) => (status::REJECTED, e.to_string()),
    };
    if status == status::REJECTED || status == status::RETRY {
        warn!(%message, rejected = status == status::REJECTED, "shm chunk not stored");
    }
    reply(&request, status, id, &message);
}

/// At most this many stored chunks wait for one shared fsync before their acks.
const MAX_UNSYNCED: usize = 32;

/// A chunk in the log file and the table whose ack waits for an fsync that covers it.
struct Unsynced {
    request: InsertRequestIn,
    id: Option<ChunkId>,
    outcome: InsertOutcome,
    pending: Durability,
}

/// One fsync for every chunk in `unsynced` (the last one's covers the others: they are
/// earlier records of the same log), then their acks in order; RETRY for all if it failed.
fn flush_unsynced(replay: &Replay, unsynced: &mut Vec<Unsynced>) {
    let Some(last) = unsynced.last() else {
        return;
    };
    let synced = replay.wait_durable(&last.pending);
    if let Err(e) = &synced {
        warn!(error = %e, chunks = unsynced.len(), "shm chunks not made durable; senders told to retry");
    }
    for chunk in unsynced.drain(..) {
        let (status, message) = match (&synced, chunk.outcome) {
            (Ok(()), InsertOutcome::Inserted { .. }) => (status::STORED, String::new()),
            (Ok(()), InsertOutcome::Duplicate) => (status::DUPLICATE, String::new()),
            (Err(e), _) => (status::RETRY, e.to_string()),
        };
        reply(&chunk.request, status, chunk.id, &message);
    }
}

/// Drops a request whose sender is gone (its process died: once dead nodes are cleaned up,
/// its requests are no longer connected) without storing it. Before, the chunks a killed
/// actor had queued here were stored after it was restarted (waiting for the rate limiter
/// while no learner sampled), past the LastSequence the restarted actor had resumed after,
/// so its own next chunks were answered DUPLICATE with another life's data stored under
/// their numbers (found by the fault suite, `tests/tests/fault_suite.rs`).
fn abandon(replay: &Replay, table: &str, request: &InsertRequestIn) {
    let id = ChunkId::peek(request.payload());
    debug!(
        table,
        ?id,
        "the sender of a queued shm chunk is gone; dropped unstored"
    );
    if let Ok(table) = replay.table(table) {
        table.count_abandoned();
    }
}

/// Cleans up dead iceoryx2 nodes (processes killed without closing their ports) at most
/// once a second, so that their queued requests show as disconnected.
struct Reaper<'a> {
    node: &'a Node<ipc::Service>,
    last: Instant,
}

impl<'a> Reaper<'a> {
    fn new(node: &'a Node<ipc::Service>) -> Reaper<'a> {
        Reaper {
            node,
            last: Instant::now(),
        }
    }

    fn tick(&mut self) {
        if self.last.elapsed() >= Duration::from_secs(1) {
            self.node.try_cleanup_dead_nodes();
            self.last = Instant::now();
        }
    }
}

fn reply(request: &InsertRequestIn, status: u32, id: Option<ChunkId>, message: &str) {
    let (actor_id, sequence) = id.map_or((0, 0), |id| (id.actor_id, id.sequence));
    if let Err(e) = request.send_copy(InsertReply::new(status, actor_id, sequence, message)) {
        // The actor is gone; what was stored stays stored and a re-send is a duplicate.
        debug!(error = %e, "could not answer a shm request");
    }
}

fn run_samples(
    replay: &Replay,
    table: &str,
    options: &ShmOptions,
    service: &str,
    stop: &Stop,
    ready: mpsc::Sender<Result<(), ShmError>>,
) -> Result<(), ShmError> {
    let config = &replay.config().tables[table];
    let typical_batch = BatchLayout::new(
        config.batch_size as u64,
        config.seq_len as u64,
        config.proprio_size.unwrap_or(64) as u64,
        config.action_size.unwrap_or(16) as u64,
    )
    .map_or(16 << 20, |layout| layout.total);
    let setup = || -> Result<(Node<ipc::Service>, SampleServer), ShmError> {
        let node = create_node(service)?;
        let factory = node
            .service_builder(&service_name(service)?)
            .request_response::<SampleRequest, [u8]>()
            .max_servers(1)
            .max_clients(options.max_learners)
            .max_nodes(options.max_actors + options.max_learners + 2)
            .max_active_requests_per_client(MAX_PREFETCH_PER_LEARNER)
            .max_response_buffer_size(2)
            .max_borrowed_responses_per_pending_response(1)
            .enable_safe_overflow_for_requests(false)
            .enable_safe_overflow_for_responses(true)
            .open_or_create()
            .map_err(|e| setup_error(service)(e.to_string()))?;
        let server = factory
            .server_builder()
            .initial_max_slice_len(typical_batch)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(|e| setup_error(service)(e.to_string()))?;
        Ok((node, server))
    };
    let (_node, server) = match setup() {
        Ok(ports) => {
            let _ = ready.send(Ok(()));
            ports
        }
        Err(e) => {
            let _ = ready.send(Err(e));
            return Ok(());
        }
    };
    info!(service, "shm sample service ready");
    let table_ref = replay
        .table(table)
        .map_err(|e| serve_error(service)(e.to_string()))?;
    let mut held = Held::new();
    let mut idle = Idle::default();
    let mut batch = Batch::zeros(0, 0, 0, 0);
    let mut rng = rand::rngs::StdRng::from_entropy();
    loop {
        if stop.now() {
            return Ok(());
        }
        held.take(&server, table, config)
            .map_err(serve_error(service))?;
        let Some(request) = held.queue.pop_front() else {
            idle.wait();
            continue;
        };
        idle.reset();
        if !request.is_connected() {
            continue; // the learner went away: sample nothing for it
        }
        let (batch_size, seq_len) = shape(&request, config);
        let _span = debug_span!("shm_sample", table, batch_size, seq_len).entered();
        let sampled =
            sample_when_admitted(table_ref, batch_size, seq_len, &mut rng, &mut batch, || {
                if let Err(e) = held.take(&server, table, config) {
                    warn!(error = %e, "could not take shm requests while waiting");
                }
                held.heartbeat_if_due(Some(&request), send_waiting_marker);
                !stop.now() && request.is_connected()
            });
        match sampled {
            Ok(true) => send_batch(&request, &batch),
            Ok(false) => {}
            Err(e) => send_error_marker(&request, &e.to_string()),
        }
        held.heartbeat_if_due(None, send_waiting_marker);
    }
}

fn send_batch(request: &SampleRequestIn, batch: &Batch) {
    match request.loan_slice(encoded_len(batch)) {
        Ok(mut response) => {
            encode_batch_into(batch, response.payload_mut());
            if let Err(e) = response.send() {
                debug!(error = %e, "could not send a batch; the learner is gone");
            }
        }
        Err(e) => {
            warn!(error = %e, bytes = encoded_len(batch), "cannot loan shm memory for a batch");
            send_error_marker(
                request,
                &format!(
                    "replay could not loan {} bytes of shared memory for the batch: {e}",
                    encoded_len(batch)
                ),
            );
        }
    }
}

fn send_marker(request: &SampleRequestIn, parts: &[&[u8]]) {
    let len = parts.iter().map(|p| p.len()).sum();
    match request.loan_slice(len) {
        Ok(mut response) => {
            let mut at = 0;
            for part in parts {
                response.payload_mut()[at..at + part.len()].copy_from_slice(part);
                at += part.len();
            }
            if let Err(e) = response.send() {
                debug!(error = %e, "could not answer a sample request");
            }
        }
        Err(e) => debug!(error = %e, "could not loan a reply to a sample request"),
    }
}

fn send_waiting_marker(request: &SampleRequestIn) {
    send_marker(request, &[WAITING_MARKER]);
}

fn send_error_marker(request: &SampleRequestIn, message: &str) {
    send_marker(request, &[ERROR_MARKER, message.as_bytes()]);
}

fn nonzero_or(requested: u32, configured: usize) -> usize {
    if requested == 0 {
        configured
    } else {
        requested as usize
    }
}

/// Requests a thread has taken off its port and not answered yet, and the heartbeat clock.
struct Held<R> {
    queue: VecDeque<R>,
    last_heartbeat: Instant,
}

impl<R> Held<R> {
    fn new() -> Held<R> {
        Held {
            queue: VecDeque::new(),
            last_heartbeat: Instant::now(),
        }
    }

    /// Sends `heartbeat` to `current` and every queued request if the interval has passed.
    fn heartbeat_if_due(&mut self, current: Option<&R>, heartbeat: impl Fn(&R)) {
        if self.last_heartbeat.elapsed() < HEARTBEAT_INTERVAL {
            return;
        }
        current
            .into_iter()
            .chain(self.queue.iter())
            .for_each(heartbeat);
        self.last_heartbeat = Instant::now();
    }

    fn answer_all(&mut self, answer: impl Fn(&R)) {
        self.queue.drain(..).for_each(|r| answer(&r));
    }
}

impl Held<InsertRequestIn> {
    /// Takes every waiting request off the port; answers last-sequence queries at once.
    fn take_inserts(
        &mut self,
        server: &InsertServer,
        replay: &Replay,
        table: &str,
    ) -> Result<(), String> {
        while let Some(request) = server.receive().map_err(|e| e.to_string())? {
            if request.user_header().kind == KIND_LAST_SEQUENCE {
                let actor_id = request.user_header().actor_id;
                let answer = match replay.max_sequence(table, actor_id) {
                    Ok(Some(sequence)) => {
                        InsertReply::new(status::SEQUENCE_KNOWN, actor_id, sequence, "")
                    }
                    Ok(None) => InsertReply::new(status::SEQUENCE_UNKNOWN, actor_id, 0, ""),
                    Err(e) => InsertReply::new(status::REJECTED, actor_id, 0, &e.to_string()),
                };
                if let Err(e) = request.send_copy(answer) {
                    debug!(error = %e, "could not answer a last-sequence query");
                }
            } else {
                self.queue.push_back(request);
            }
        }
        Ok(())
    }
}

impl Held<SampleRequestIn> {
    /// Takes every waiting request off the port; refuses at once a shape that could never
    /// be served, so it does not wait behind requests the rate limiter is holding.
    fn take(
        &mut self,
        server: &SampleServer,
        table: &str,
        config: &TableConfig,
    ) -> Result<(), String> {
        while let Some(request) = server.receive().map_err(|e| e.to_string())? {
            let (batch_size, seq_len) = shape(&request, config);
            let steps = (batch_size * seq_len) as f64;
            if batch_size == 0 || seq_len == 0 || steps > 2.0 * config.tolerance {
                send_error_marker(
                    &request,
                    &format!(
                        "table '{table}': a sample of {batch_size} x {seq_len} steps can never fit its \
                         rate limiter tolerance of {} sampled steps; ask for 1 to {} steps per batch",
                        config.tolerance,
                        2.0 * config.tolerance
                    ),
                );
            } else {
                self.queue.push_back(request);
            }
        }
        Ok(())
    }
}

/// The batch shape a request asks for (0: the table's configured size).
fn shape(request: &SampleRequestIn, config: &TableConfig) -> (usize, usize) {
    let wanted = *request.payload();
    (
        nonzero_or(wanted.batch_size, config.batch_size),
        nonzero_or(wanted.seq_len, config.seq_len),
    )
}
