//! The actor's and the learner's side of the shm front end: [`ShmChunkSink`] and
//! [`ShmBatchSource`] (protocol in the module doc of `shm`).
//!
//! Both are driven by their caller's thread: no background thread, progress happens inside
//! `send`, `flush`, `last_sequence` and `next_batch`. Acks that arrive in between wait in
//! shared memory. They use `ipc_threadsafe::Service` ports (the same shared memory as
//! replay's `ipc::Service` ports, with locking) so that a sink or source can be moved to
//! another thread.

use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};

use hrl_agent::Batch;
use iceoryx2::pending_response::PendingResponse;
use iceoryx2::port::client::Client;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::request_response::PortFactory as RequestResponseFactory;
use tracing::{debug, warn};

use super::{
    insert_service_name, sample_service_name, status, BatchReply, Idle, InsertHeader, InsertReply,
    SampleRequest, KIND_INSERT, KIND_LAST_SEQUENCE,
};
use crate::batch_layout::decode_batch_into;
use crate::chunk::ChunkId;
use crate::sink::{
    Answer, Backoff, ChunkSink, Rejection, SinkError, SinkOptions, SinkStats, Ticket, Unacked,
};
use crate::source::{BatchSource, SourceError, SourceOptions};

type ClientService = ipc_threadsafe::Service;
type InsertFactory = RequestResponseFactory<ClientService, [u8], InsertHeader, InsertReply, ()>;
type InsertClient = Client<ClientService, [u8], InsertHeader, InsertReply, ()>;
type InsertPending = PendingResponse<ClientService, [u8], InsertHeader, InsertReply, ()>;
type SampleFactory = RequestResponseFactory<ClientService, SampleRequest, (), [u8], ()>;
type SampleClient = Client<ClientService, SampleRequest, (), [u8], ()>;
type SamplePending = PendingResponse<ClientService, SampleRequest, (), [u8], ()>;

fn client_node() -> Result<Node<ClientService>, String> {
    NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ClientService>()
        .map_err(|e| format!("cannot create an iceoryx2 node: {e}"))
}

/// Sends chunks to a same-host replay over iceoryx2 (see [`ChunkSink`] for the guarantees).
pub struct ShmChunkSink {
    prefix: String,
    options: SinkOptions,
    buffer: Unacked,
    links: BTreeMap<String, Link>,
    node: Node<ClientService>,
}

/// One table's insert service, as this sink sees it.
struct Link {
    connection: Option<Connection>,
    retry_at: Instant,
    backoff: Backoff,
}

/// Fields drop in order: pending responses before the client port before the service.
struct Connection {
    in_flight: VecDeque<InFlight>,
    client: InsertClient,
    _factory: InsertFactory,
    max_in_flight: usize,
}

struct InFlight {
    ticket: Ticket,
    pending: InsertPending,
    heard_at: Instant,
}

impl ShmChunkSink {
    /// A sink for the replay serving shm under `prefix` (`[server] shm_prefix`). Connects
    /// lazily: replay need not be up yet.
    pub fn new(prefix: &str, options: SinkOptions) -> Result<ShmChunkSink, SinkError> {
        if options.max_unacked == 0 || options.max_in_flight == 0 {
            return Err(SinkError::Setup(
                "max_unacked and max_in_flight must be at least 1".into(),
            ));
        }
        Ok(ShmChunkSink {
            prefix: prefix.to_string(),
            options,
            buffer: Unacked::default(),
            links: BTreeMap::new(),
            node: client_node().map_err(SinkError::Setup)?,
        })
    }

    /// Makes whatever progress is possible now on every table: reads answers, detects a
    /// silent replay, reconnects when due, and transmits waiting chunks.
    fn pump(&mut self) {
        let tables: Vec<String> = self
            .buffer
            .actors(None)
            .into_iter()
            .map(|(table, _)| table)
            .chain(self.links.keys().cloned())
            .collect::<std::collections::BTreeSet<_>>()
            .into_iter()
            .collect();
        for table in tables {
            self.pump_table(&table);
        }
    }

    fn pump_table(&mut self, table: &str) {
        if !self.links.contains_key(table) {
            self.links.insert(
                table.to_string(),
                Link {
                    connection: None,
                    retry_at: Instant::now(),
                    backoff: Backoff::new(self.options.reconnect_min, self.options.reconnect_max),
                },
            );
        }
        if self.links[table].connection.is_none() {
            if Instant::now() < self.links[table].retry_at {
                return;
            }
            if let Err(why) = self.connect(table) {
                self.mark_down(table, why, false);
                return;
            }
        }
        if let Err(why) = self.receive_answers(table) {
            self.mark_down(table, why, true);
            return;
        }
        if let Err(why) = self.transmit(table) {
            self.mark_down(table, why, true);
        }
    }

    /// Opens the table's service and checks a replay serves it; every buffered chunk is then
    /// sent again (replay answers DUPLICATE for those it holds).
    fn connect(&mut self, table: &str) -> Result<(), String> {
        // A replay killed with -9 leaves its port registered; removing dead nodes lets this
        // client see at once whether a live replay serves the service.
        self.node.try_cleanup_dead_nodes();
        let service = insert_service_name(&self.prefix, table);
        let name = ServiceName::new(&service)
            .map_err(|e| format!("'{service}' is not a valid iceoryx2 service name: {e}"))?;
        let factory = self
            .node
            .service_builder(&name)
            .request_response::<[u8], InsertReply>()
            .request_user_header::<InsertHeader>()
            .open()
            .map_err(|e| {
                format!(
                    "cannot open shm service '{service}' ({e}); is replay running with shm_enabled, \
                     shm_prefix '{}' and a table '{table}'?",
                    self.prefix
                )
            })?;
        if factory.dynamic_config().number_of_servers() == 0 {
            return Err(format!(
                "no replay serves '{service}' (it stopped or is restarting)"
            ));
        }
        let service_limit = factory.static_config().max_active_requests_per_client();
        let client = factory
            .client_builder()
            .initial_max_slice_len(self.options.chunk_bytes_hint)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(|e| format!("cannot create a client port on '{service}': {e}"))?;
        let mut connection = Connection {
            in_flight: VecDeque::new(),
            client,
            _factory: factory,
            // One request slot stays free for last-sequence queries.
            max_in_flight: self
                .options
                .max_in_flight
                .min(service_limit.saturating_sub(1))
                .max(1),
        };
        // Nothing buffered is dropped as "already stored" on the strength of LastSequence:
        // a chunk sent just as the previous replay died may be missing below later ones that
        // reached this one. Every chunk is re-sent; replay answers DUPLICATE for those it has.
        connection.in_flight.clear();
        let link = self.links.get_mut(table).expect("link exists");
        link.connection = Some(connection);
        self.buffer.stats.connected = true;
        debug!(service, "connected to replay over shm");
        Ok(())
    }

    /// Reads every answer that has arrived. Errors mean the connection is lost.
    fn receive_answers(&mut self, table: &str) -> Result<(), String> {
        let link = self.links.get_mut(table).expect("link exists");
        let connection = link.connection.as_mut().expect("connected");
        let now = Instant::now();
        let mut finished = Vec::new();
        for (index, in_flight) in connection.in_flight.iter_mut().enumerate() {
            while let Some(response) = in_flight
                .pending
                .receive()
                .map_err(|e| format!("receiving from replay failed: {e}"))?
            {
                let reply = *response.payload();
                drop(response);
                in_flight.heard_at = now;
                if reply.status != status::WAITING {
                    finished.push((index, reply));
                    break;
                }
            }
        }
        let mut answered: Vec<(InFlight, InsertReply)> = finished
            .into_iter()
            .rev()
            .map(|(index, reply)| {
                (
                    connection
                        .in_flight
                        .remove(index)
                        .expect("index is in range"),
                    reply,
                )
            })
            .collect();
        answered.reverse(); // resolve in send order, so rejections are reported in order
        let mut lost = None;
        for (in_flight, reply) in answered {
            let answer = match reply.status {
                status::STORED => Answer::Stored,
                status::DUPLICATE => Answer::Duplicate,
                status::REJECTED => Answer::Rejected(reply.message()),
                status::RETRY => {
                    self.buffer.untake(in_flight.ticket);
                    lost = Some(format!("replay asked to re-send: {}", reply.message()));
                    continue;
                }
                other => Answer::Rejected(format!("replay answered with unknown status {other}")),
            };
            self.buffer.resolve(in_flight.ticket, answer);
            link.backoff.reset();
        }
        if let Some(why) = lost {
            return Err(why);
        }
        if let Some(oldest) = connection.in_flight.front() {
            let silent = oldest.heard_at.elapsed();
            if silent > self.options.ack_timeout {
                return Err(format!(
                    "replay said nothing about a chunk for {silent:?} (no ack, no heartbeat); presumed gone"
                ));
            }
        }
        Ok(())
    }

    /// Sends waiting chunks of `table` while the in-flight window has room.
    fn transmit(&mut self, table: &str) -> Result<(), String> {
        let connection = self
            .links
            .get_mut(table)
            .and_then(|l| l.connection.as_mut())
            .expect("connected");
        while connection.in_flight.len() < connection.max_in_flight {
            let Some((ticket, entry)) = self.buffer.take_next(Some(table)) else {
                return Ok(());
            };
            let sent = send_chunk(&connection.client, &entry.bytes);
            match sent {
                Ok(pending) => connection.in_flight.push_back(InFlight {
                    ticket,
                    pending,
                    heard_at: Instant::now(),
                }),
                Err(why) => {
                    self.buffer.untake(ticket);
                    return Err(why);
                }
            }
        }
        Ok(())
    }

    /// The table's connection is lost (or could not be made): chunks in flight go back to the
    /// buffer, and the next attempt waits for the backoff.
    fn mark_down(&mut self, table: &str, why: String, was_connected: bool) {
        let link = self.links.get_mut(table).expect("link exists");
        link.connection = None;
        link.retry_at = Instant::now() + link.backoff.next_wait();
        if was_connected {
            warn!(table, reason = %why, "lost the shm connection to replay; will re-send unacknowledged chunks");
            self.buffer.connection_lost(Some(table), why);
        } else {
            debug!(table, reason = %why, "cannot reach replay over shm yet");
            self.buffer.stats.connected = false;
            self.buffer.stats.last_error = Some(why);
        }
    }

    fn wait_until(&mut self, deadline: Instant, done: impl Fn(&Self) -> bool) -> bool {
        let mut idle = Idle::default();
        loop {
            self.pump();
            if done(self) {
                return true;
            }
            if Instant::now() >= deadline {
                return false;
            }
            idle.wait();
        }
    }
}

fn send_chunk(client: &InsertClient, bytes: &[u8]) -> Result<InsertPending, String> {
    let mut request = client
        .loan_slice_uninit(bytes.len())
        .map_err(|e| format!("cannot loan {} bytes of shared memory: {e}", bytes.len()))?;
    *request.user_header_mut() = InsertHeader {
        kind: KIND_INSERT,
        reserved: 0,
        actor_id: 0,
    };
    let pending = request
        .write_from_slice(bytes)
        .send()
        .map_err(|e| format!("sending a chunk failed: {e}"))?;
    if pending.number_of_server_connections() == 0 {
        return Err("no replay server received the chunk (replay stopped or is restarting)".into());
    }
    Ok(pending)
}

/// Asks the table's replay for `actor_id`'s highest stored sequence, waiting up to `timeout`.
fn query_last_sequence(
    connection: &Connection,
    actor_id: u64,
    timeout: Duration,
) -> Result<Option<u64>, String> {
    let mut request = connection
        .client
        .loan_slice_uninit(1)
        .map_err(|e| format!("cannot loan a last-sequence request: {e}"))?;
    *request.user_header_mut() = InsertHeader {
        kind: KIND_LAST_SEQUENCE,
        reserved: 0,
        actor_id,
    };
    let pending = request
        .write_from_slice(&[0])
        .send()
        .map_err(|e| format!("sending a last-sequence query failed: {e}"))?;
    if pending.number_of_server_connections() == 0 {
        return Err("no replay server received the last-sequence query".into());
    }
    let deadline = Instant::now() + timeout;
    let mut idle = Idle::default();
    loop {
        if let Some(response) = pending
            .receive()
            .map_err(|e| format!("receiving from replay failed: {e}"))?
        {
            let reply = *response.payload();
            match reply.status {
                status::SEQUENCE_KNOWN => return Ok(Some(reply.sequence)),
                status::SEQUENCE_UNKNOWN => return Ok(None),
                status::WAITING => {}
                _ => {
                    return Err(format!(
                        "replay refused the last-sequence query: {}",
                        reply.message()
                    ))
                }
            }
        }
        if Instant::now() >= deadline {
            return Err(format!(
                "replay did not answer a last-sequence query within {timeout:?}"
            ));
        }
        idle.wait();
    }
}

impl ChunkSink for ShmChunkSink {
    fn send(&mut self, table: &str, chunk: Vec<u8>) -> Result<(), SinkError> {
        let id = ChunkId::peek(&chunk).ok_or(SinkError::NotAChunk { len: chunk.len() })?;
        let started = Instant::now();
        let max = self.options.max_unacked;
        if !self.wait_until(started + self.options.full_timeout, |s| {
            s.buffer.len() < max
        }) {
            return Err(SinkError::Backlog {
                unacked: self.buffer.len(),
                waited: started.elapsed(),
                last_error: self.buffer.last_error(),
            });
        }
        self.buffer.push(table, id, chunk);
        self.pump();
        Ok(())
    }

    fn flush(&mut self, timeout: Duration) -> Result<(), SinkError> {
        let started = Instant::now();
        if self.wait_until(started + timeout, |s| s.buffer.is_empty()) {
            Ok(())
        } else {
            Err(SinkError::FlushTimeout {
                unacked: self.buffer.len(),
                waited: started.elapsed(),
                last_error: self.buffer.last_error(),
            })
        }
    }

    fn last_sequence(
        &mut self,
        table: &str,
        actor_id: u64,
        timeout: Duration,
    ) -> Result<Option<u64>, SinkError> {
        let started = Instant::now();
        let deadline = started + timeout;
        let mut idle = Idle::default();
        loop {
            self.pump_table(table);
            if let Some(connection) = self.links.get(table).and_then(|l| l.connection.as_ref()) {
                let remaining = deadline.saturating_duration_since(Instant::now());
                match query_last_sequence(
                    connection,
                    actor_id,
                    remaining.min(self.options.ack_timeout),
                ) {
                    Ok(answer) => return Ok(answer),
                    Err(why) if why.starts_with("replay refused") => {
                        return Err(SinkError::Refused(why))
                    }
                    Err(why) => self.mark_down(table, why, true),
                }
            }
            if Instant::now() >= deadline {
                return Err(SinkError::Timeout {
                    waited: started.elapsed(),
                    last_error: self.buffer.last_error(),
                });
            }
            idle.wait();
        }
    }

    fn stats(&self) -> SinkStats {
        let mut stats = self.buffer.stats.clone();
        stats.connected =
            !self.links.is_empty() && self.links.values().all(|l| l.connection.is_some());
        stats
    }

    fn take_rejections(&mut self) -> Vec<Rejection> {
        std::mem::take(&mut self.buffer.rejections)
    }
}

// The iceoryx2 ports use `ipc_threadsafe` (mutex-protected), which makes them `Send`.
const _: fn() = || {
    fn send<T: Send>() {}
    send::<ShmChunkSink>();
    send::<ShmBatchSource>();
};

/// Receives batches from a same-host replay over iceoryx2 (see [`BatchSource`]).
pub struct ShmBatchSource {
    service: String,
    options: SourceOptions,
    connection: Option<SampleConnection>,
    retry_at: Instant,
    backoff: Backoff,
    last_error: Option<String>,
    node: Node<ClientService>,
}

struct SampleConnection {
    pending: VecDeque<(SamplePending, Instant)>,
    client: SampleClient,
    factory: SampleFactory,
}

impl ShmBatchSource {
    /// A source for the replay serving shm under `prefix`. Connects lazily.
    pub fn new(prefix: &str, options: SourceOptions) -> Result<ShmBatchSource, SourceError> {
        if options.prefetch == 0 {
            return Err(SourceError::Setup("prefetch must be at least 1".into()));
        }
        Ok(ShmBatchSource {
            service: sample_service_name(prefix, &options.table),
            backoff: Backoff::new(options.reconnect_min, options.reconnect_max),
            options,
            connection: None,
            retry_at: Instant::now(),
            last_error: None,
            node: client_node().map_err(SourceError::Setup)?,
        })
    }

    fn connect(&mut self) -> Result<SampleConnection, String> {
        self.node.try_cleanup_dead_nodes();
        let name = ServiceName::new(&self.service).map_err(|e| {
            format!(
                "'{}' is not a valid iceoryx2 service name: {e}",
                self.service
            )
        })?;
        let factory = self
            .node
            .service_builder(&name)
            .request_response::<SampleRequest, [u8]>()
            .open()
            .map_err(|e| {
                format!(
                    "cannot open shm service '{}' ({e}); is replay running with shm_enabled and a table '{}'?",
                    self.service, self.options.table
                )
            })?;
        if factory.dynamic_config().number_of_servers() == 0 {
            return Err(format!(
                "no replay serves '{}' (it stopped or is restarting)",
                self.service
            ));
        }
        let client = factory
            .client_builder()
            .create()
            .map_err(|e| format!("cannot create a client port on '{}': {e}", self.service))?;
        Ok(SampleConnection {
            pending: VecDeque::new(),
            client,
            factory,
        })
    }

    fn lose(&mut self, why: String) {
        warn!(service = %self.service, reason = %why, "lost the shm connection to replay");
        self.connection = None;
        self.retry_at = Instant::now() + self.backoff.next_wait();
        self.last_error = Some(why);
    }

    /// One step: (re)connect, keep `prefetch` requests open, read the oldest one's answer.
    fn poll(&mut self, out: &mut Batch) -> Option<Result<(), SourceError>> {
        if self.connection.is_none() {
            if Instant::now() < self.retry_at {
                return None;
            }
            match self.connect() {
                Ok(connection) => self.connection = Some(connection),
                Err(why) => {
                    debug!(reason = %why, "cannot reach replay over shm yet");
                    self.retry_at = Instant::now() + self.backoff.next_wait();
                    self.last_error = Some(why);
                    return None;
                }
            }
        }
        let connection = self.connection.as_mut().expect("connected");
        let limit = self.options.prefetch.min(
            connection
                .factory
                .static_config()
                .max_active_requests_per_client(),
        );
        while connection.pending.len() < limit {
            let request = SampleRequest {
                batch_size: self.options.batch_size as u32,
                seq_len: self.options.seq_len as u32,
            };
            match connection.client.send_copy(request) {
                Ok(pending) if pending.number_of_server_connections() > 0 => {
                    connection.pending.push_back((pending, Instant::now()))
                }
                Ok(_) => {
                    self.lose("no replay server received the sample request".into());
                    return None;
                }
                Err(e) => {
                    self.lose(format!("sending a sample request failed: {e}"));
                    return None;
                }
            }
        }
        let (pending, heard_at) = connection.pending.front_mut().expect("prefetch >= 1");
        let answer = loop {
            match pending.receive() {
                Err(e) => break Err(format!("receiving from replay failed: {e}")),
                Ok(None) => break Ok(None),
                Ok(Some(response)) => {
                    *heard_at = Instant::now();
                    match BatchReply::parse(response.payload()) {
                        BatchReply::Waiting => continue,
                        BatchReply::Error(message) => {
                            break Ok(Some(Err(SourceError::Refused(message))))
                        }
                        BatchReply::Batch(bytes) => {
                            break Ok(Some(
                                decode_batch_into(bytes, out).map_err(SourceError::from),
                            ))
                        }
                    }
                }
            }
        };
        match answer {
            Err(why) => {
                self.lose(why);
                None
            }
            Ok(Some(result)) => {
                connection.pending.pop_front();
                self.backoff.reset();
                Some(result)
            }
            Ok(None) => {
                let silent = heard_at.elapsed();
                if silent > self.options.liveness_timeout {
                    self.lose(format!(
                        "replay said nothing about a sample request for {silent:?} (no batch, no heartbeat); presumed gone"
                    ));
                }
                None
            }
        }
    }
}

impl BatchSource for ShmBatchSource {
    fn next_batch_into(&mut self, out: &mut Batch, timeout: Duration) -> Result<(), SourceError> {
        let started = Instant::now();
        let mut idle = Idle::default();
        loop {
            if let Some(result) = self.poll(out) {
                return result;
            }
            if started.elapsed() >= timeout {
                return Err(SourceError::Timeout {
                    waited: started.elapsed(),
                    last_error: self
                        .last_error
                        .clone()
                        .unwrap_or_else(|| "none recorded".into()),
                });
            }
            idle.wait();
        }
    }
}
