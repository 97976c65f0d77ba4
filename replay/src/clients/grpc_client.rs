//! The gRPC clients: [`GrpcChunkSink`] for actors, [`GrpcBatchSource`] for learners.
//!
//! Why this exists: actors and learners are synchronous loops (environment steps, training
//! steps); these types give them a blocking API over tonic. Each owns a small tokio runtime
//! (one worker thread) that keeps the connection: the sink's task streams buffered chunks on
//! one `Insert` stream and matches the in-order acks; the source's task reads a `Sample`
//! stream into a bounded queue of `prefetch` decoded batches. Both reconnect with backoff
//! when replay goes away (the channel connects lazily, so replay need not be up at first).
//!
//! Call them from plain threads, not from inside an async runtime (they block).

use std::collections::VecDeque;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use hrl_agent::Batch;
use hrl_proto::credential::Credential;
use hrl_proto::tls::ClientTls;
use hrl_proto::v1 as pb;
use pb::insert_ack::Outcome;
use pb::replay_client::ReplayClient;
use tokio::sync::{mpsc, Notify};
use tokio_stream::wrappers::ReceiverStream;
use tonic::transport::{Channel, Endpoint};
use tonic::Code;
use tracing::{debug, warn};

use crate::batch_layout::decode_batch;
use crate::chunk::ChunkId;
use crate::server::{HTTP2_CONNECTION_WINDOW, HTTP2_MAX_FRAME, HTTP2_STREAM_WINDOW};
use crate::shutdown::Shutdown;
use crate::sink::{
    Answer, Backoff, ChunkSink, Rejection, SinkError, SinkOptions, SinkStats, Ticket, Unacked,
};
use crate::source::{BatchSource, SourceError, SourceOptions};

/// A one-worker runtime owned by a client; dropped without waiting for its tasks.
struct ClientRuntime(Option<tokio::runtime::Runtime>);

impl ClientRuntime {
    fn new(name: &str) -> Result<ClientRuntime, String> {
        tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name(name)
            .enable_all()
            .build()
            .map(|rt| ClientRuntime(Some(rt)))
            .map_err(|e| format!("cannot start a tokio runtime: {e}"))
    }

    fn get(&self) -> &tokio::runtime::Runtime {
        self.0.as_ref().expect("runtime lives until drop")
    }
}

impl Drop for ClientRuntime {
    fn drop(&mut self) {
        if let Some(runtime) = self.0.take() {
            runtime.shutdown_timeout(Duration::from_secs(1));
        }
    }
}

/// A lazily connecting channel to `address` ("host:port" or "http://host:port"), over TLS
/// when `tls` is set (the address's host is the name the certificate must carry).
fn channel(
    runtime: &tokio::runtime::Runtime,
    address: &str,
    connect_timeout: Duration,
    tls: Option<&ClientTls>,
) -> Result<Channel, String> {
    let (uri, host) = hrl_proto::tls::client_uri(address, tls.is_some());
    let mut endpoint = Endpoint::from_shared(uri.clone())
        .map_err(|e| format!("'{address}' is not a replay address (host:port): {e}"))?;
    if let Some(tls) = tls {
        endpoint = endpoint
            .tls_config(tls.config(&host)?)
            .map_err(|e| format!("TLS to replay at {address}: {e}"))?;
    }
    let endpoint = endpoint
        .connect_timeout(connect_timeout)
        .tcp_nodelay(true)
        .initial_stream_window_size(HTTP2_STREAM_WINDOW)
        .initial_connection_window_size(HTTP2_CONNECTION_WINDOW)
        .max_frame_size(HTTP2_MAX_FRAME)
        .http2_keep_alive_interval(Duration::from_secs(5))
        .keep_alive_timeout(Duration::from_secs(10))
        .keep_alive_while_idle(true);
    let _entered = runtime.enter();
    Ok(endpoint.connect_lazy())
}

/// Sends chunks to replay over gRPC (see [`ChunkSink`] for the guarantees).
pub struct GrpcChunkSink {
    address: String,
    options: SinkOptions,
    shared: Arc<SinkShared>,
    channel: Channel,
    // Last: the runtime goes after everything that might still use it.
    runtime: ClientRuntime,
}

struct SinkShared {
    state: Mutex<Unacked>,
    /// Signalled whenever chunks leave the buffer.
    room: Condvar,
    /// Wakes the connection task: chunks to send.
    wake: Notify,
    stop: Shutdown,
}

impl SinkShared {
    fn lock(&self) -> MutexGuard<'_, Unacked> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }
}

impl GrpcChunkSink {
    /// A sink for the replay at `address` ("host:port"). Returns at once; the connection is
    /// made (and remade) in the background.
    pub fn connect(address: &str, options: SinkOptions) -> Result<GrpcChunkSink, SinkError> {
        if options.max_unacked == 0 || options.max_in_flight == 0 {
            return Err(SinkError::Setup(
                "max_unacked and max_in_flight must be at least 1".into(),
            ));
        }
        let runtime = ClientRuntime::new("hrl-chunk-sink").map_err(SinkError::Setup)?;
        let channel = channel(
            runtime.get(),
            address,
            options.ack_timeout,
            options.tls.as_ref(),
        )
        .map_err(SinkError::Setup)?;
        let shared = Arc::new(SinkShared {
            state: Mutex::new(Unacked::default()),
            room: Condvar::new(),
            wake: Notify::new(),
            stop: Shutdown::new(),
        });
        runtime
            .get()
            .spawn(run_sink(shared.clone(), channel.clone(), options.clone()));
        Ok(GrpcChunkSink {
            address: address.to_string(),
            options,
            shared,
            channel,
            runtime,
        })
    }

    /// The address this sink sends to.
    pub fn address(&self) -> &str {
        &self.address
    }

    fn wait_for(
        &self,
        deadline: Instant,
        done: impl Fn(&Unacked) -> bool,
    ) -> (MutexGuard<'_, Unacked>, bool) {
        let mut state = self.shared.lock();
        loop {
            if done(&state) {
                return (state, true);
            }
            let now = Instant::now();
            if now >= deadline {
                return (state, false);
            }
            state = self
                .shared
                .room
                .wait_timeout(state, deadline - now)
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
    }
}

impl Drop for GrpcChunkSink {
    fn drop(&mut self) {
        self.shared.stop.trigger();
    }
}

impl ChunkSink for GrpcChunkSink {
    fn send(&mut self, table: &str, chunk: Vec<u8>) -> Result<(), SinkError> {
        let id = ChunkId::peek(&chunk).ok_or(SinkError::NotAChunk { len: chunk.len() })?;
        // A message tonic would refuse to encode (or replay to decode) fails its stream every
        // time it is sent, and would be re-sent forever; refuse it here, by name. The
        // InsertRequest adds the table name and a few bytes of framing to the chunk.
        let max = self.options.max_message_bytes;
        if chunk.len() + table.len() + 16 > max {
            return Err(SinkError::TooLarge {
                len: chunk.len(),
                max,
            });
        }
        let started = Instant::now();
        let max = self.options.max_unacked;
        let (mut state, room) =
            self.wait_for(started + self.options.full_timeout, |s| s.len() < max);
        if !room {
            return Err(SinkError::Backlog {
                unacked: state.len(),
                waited: started.elapsed(),
                last_error: state.last_error(),
            });
        }
        state.push(table, id, chunk);
        drop(state);
        self.shared.wake.notify_one();
        Ok(())
    }

    fn flush(&mut self, timeout: Duration) -> Result<(), SinkError> {
        let started = Instant::now();
        let (state, empty) = self.wait_for(started + timeout, |s| s.is_empty());
        if empty {
            Ok(())
        } else {
            Err(SinkError::FlushTimeout {
                unacked: state.len(),
                waited: started.elapsed(),
                last_error: state.last_error(),
            })
        }
    }

    fn last_sequence(
        &mut self,
        table: &str,
        actor_id: u64,
        timeout: Duration,
    ) -> Result<Option<u64>, SinkError> {
        let client = ReplayClient::new(self.channel.clone());
        let request = pb::LastSequenceRequest {
            actor_id,
            table: table.to_string(),
        };
        let credential = self.options.credential.clone();
        let reply = self.runtime.get().block_on(retry_unary(
            timeout,
            self.options.reconnect_min,
            move || {
                let mut client = client.clone();
                let request = credential.request(request.clone());
                async move { client.last_sequence(request).await }
            },
        ))?;
        Ok(reply.known.then_some(reply.sequence))
    }

    fn stats(&self) -> SinkStats {
        self.shared.lock().stats.clone()
    }

    fn take_rejections(&mut self) -> Vec<Rejection> {
        std::mem::take(&mut self.shared.lock().rejections)
    }
}

/// Asks the replay at `address` who this actor is (Register): with a token bound to an id,
/// that id; with the job's shared actor token, a fresh id replay assigns. Returns the id and
/// the credential to send from now on (the bound token; `credential` itself when replay does
/// not authenticate). Retries until `timeout` while replay cannot be reached; a refused
/// credential is [`SinkError::Refused`] at once.
pub fn register_actor(
    address: &str,
    credential: &Credential,
    tls: Option<&ClientTls>,
    timeout: Duration,
) -> Result<(u64, Credential), SinkError> {
    let runtime = ClientRuntime::new("hrl-register").map_err(SinkError::Setup)?;
    let channel = channel(runtime.get(), address, timeout, tls).map_err(SinkError::Setup)?;
    let client = ReplayClient::new(channel);
    let sent = credential.clone();
    let reply = runtime.get().block_on(retry_unary(
        timeout,
        Duration::from_millis(200),
        move || {
            let mut client = client.clone();
            let request = sent.request(pb::RegisterRequest {});
            async move { client.register(request).await }
        },
    ))?;
    let bound = if reply.token.is_empty() {
        credential.clone()
    } else {
        Credential::token(&reply.token)
    };
    Ok((reply.actor_id, bound))
}

/// Makes one unary call until it is answered: a status that asking again will not change
/// ([`permanent`]) is [`SinkError::Refused`] at once; any other failure is retried every
/// `reconnect` until `timeout`, then [`SinkError::Timeout`] with the last problem.
async fn retry_unary<T, F, Fut>(
    timeout: Duration,
    reconnect: Duration,
    mut call: F,
) -> Result<T, SinkError>
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = Result<tonic::Response<T>, tonic::Status>>,
{
    let started = Instant::now();
    let mut last_error = String::from("none recorded");
    loop {
        let remaining = timeout.saturating_sub(started.elapsed());
        match tokio::time::timeout(remaining, call()).await {
            Err(_) => break,
            Ok(Ok(reply)) => return Ok(reply.into_inner()),
            Ok(Err(status)) if permanent(status.code()) => {
                return Err(SinkError::Refused(status.message().to_string()))
            }
            Ok(Err(status)) => last_error = status.message().to_string(),
        }
        if started.elapsed() + reconnect >= timeout {
            break;
        }
        tokio::time::sleep(reconnect).await;
    }
    Err(SinkError::Timeout {
        waited: started.elapsed(),
        last_error,
    })
}

/// Answers that will not change by asking again: an unknown table, or a credential replay
/// does not accept.
fn permanent(code: Code) -> bool {
    matches!(
        code,
        Code::NotFound | Code::Unauthenticated | Code::PermissionDenied
    )
}

/// The sink's connection task: sessions, separated by backoff, until the sink is dropped.
async fn run_sink(shared: Arc<SinkShared>, channel: Channel, options: SinkOptions) {
    let mut backoff = Backoff::new(options.reconnect_min, options.reconnect_max);
    loop {
        let ended = tokio::select! {
            ended = session(&shared, channel.clone(), &options, &mut backoff) => ended,
            _ = shared.stop.wait() => return,
        };
        let SessionEnd { why, was_connected } = ended;
        {
            let mut state = shared.lock();
            if was_connected {
                warn!(reason = %why, "lost the gRPC connection to replay; will re-send unacknowledged chunks");
                state.connection_lost(None, why);
            } else {
                debug!(reason = %why, "cannot reach replay over gRPC yet");
                state.stats.connected = false;
                state.stats.last_error = Some(why);
            }
        }
        tokio::select! {
            _ = tokio::time::sleep(backoff.next_wait()) => {}
            _ = shared.stop.wait() => return,
        }
    }
}

struct SessionEnd {
    why: String,
    was_connected: bool,
}

fn ended(why: impl Into<String>, was_connected: bool) -> SessionEnd {
    SessionEnd {
        why: why.into(),
        was_connected,
    }
}

/// One connection: stream every unacknowledged chunk and match acks until something fails.
/// Never returns normally.
async fn session(
    shared: &SinkShared,
    channel: Channel,
    options: &SinkOptions,
    backoff: &mut Backoff,
) -> SessionEnd {
    let mut client = ReplayClient::new(channel)
        .max_decoding_message_size(options.max_message_bytes)
        .max_encoding_message_size(options.max_message_bytes);
    // Nothing buffered is dropped on the strength of LastSequence (a chunk lost in flight may
    // be missing below the highest stored): every chunk is re-sent, and replay answers
    // DUPLICATE for those it has.
    let (requests, outgoing) = mpsc::channel(options.max_in_flight);
    let mut acks = match client
        .insert(options.credential.request(ReceiverStream::new(outgoing)))
        .await
    {
        Ok(response) => response.into_inner(),
        Err(status) => {
            return ended(
                format!("opening the insert stream failed: {}", status.message()),
                false,
            )
        }
    };
    shared.lock().stats.connected = true;
    let mut in_flight: VecDeque<Ticket> = VecDeque::new();
    loop {
        while in_flight.len() < options.max_in_flight {
            let next = shared
                .lock()
                .take_next(None)
                .map(|(ticket, entry)| (ticket, entry.table.clone(), entry.bytes.clone()));
            let Some((ticket, table, bytes)) = next else {
                break;
            };
            let request = pb::InsertRequest {
                table,
                chunk: bytes.to_vec(),
            };
            if requests.send(request).await.is_err() {
                shared.lock().untake(ticket);
                return ended("the insert stream closed", true);
            }
            in_flight.push_back(ticket);
        }
        tokio::select! {
            ack = acks.message() => {
                let ack = match ack {
                    Ok(Some(ack)) => ack,
                    Ok(None) => return ended("replay ended the insert stream", true),
                    Err(status) if status.code() == Code::OutOfRange => {
                        // Replay could not read the next request: larger than its message
                        // limit (answered after the acks of the requests before it, so it is
                        // the oldest in flight). Sent again it fails again: replay's final
                        // answer for it, a rejection. The others are re-sent on a new stream.
                        if let Some(ticket) = in_flight.pop_front() {
                            let reason = format!(
                                "larger than replay's message limit (server.max_message_bytes): {}",
                                status.message()
                            );
                            shared.lock().resolve(ticket, Answer::Rejected(reason));
                            shared.room.notify_all();
                        }
                        return ended(format!("insert stream failed: {}", status.message()), true);
                    }
                    Err(status) => return ended(format!("insert stream failed: {}", status.message()), true),
                };
                let Some(ticket) = in_flight.pop_front() else {
                    return ended("replay acknowledged a chunk that was not sent", true);
                };
                let answer = match Outcome::try_from(ack.outcome) {
                    Ok(Outcome::Stored) => Answer::Stored,
                    Ok(Outcome::Duplicate) => Answer::Duplicate,
                    Ok(Outcome::Rejected) => Answer::Rejected(ack.error),
                    Ok(Outcome::Retry) => return ended(format!("replay asked to re-send: {}", ack.error), true),
                    _ => Answer::Rejected(format!("replay answered with unknown outcome {}", ack.outcome)),
                };
                shared.lock().resolve(ticket, answer);
                shared.room.notify_all();
                backoff.reset();
            }
            _ = shared.wake.notified() => {}
        }
    }
}

/// Receives batches from replay over a gRPC `Sample` stream (see [`BatchSource`]).
pub struct GrpcBatchSource {
    batches: mpsc::Receiver<Result<Batch, SourceError>>,
    last_error: Arc<Mutex<Option<String>>>,
    stop: Shutdown,
    runtime: ClientRuntime,
}

impl GrpcBatchSource {
    /// A source for the replay at `address` ("host:port"). Returns at once; the stream is
    /// opened (and reopened) in the background, `options.prefetch` batches ahead.
    pub fn connect(address: &str, options: SourceOptions) -> Result<GrpcBatchSource, SourceError> {
        if options.prefetch == 0 {
            return Err(SourceError::Setup("prefetch must be at least 1".into()));
        }
        let runtime = ClientRuntime::new("hrl-batch-source").map_err(SourceError::Setup)?;
        let channel = channel(
            runtime.get(),
            address,
            options.liveness_timeout,
            options.tls.as_ref(),
        )
        .map_err(SourceError::Setup)?;
        let (sender, batches) = mpsc::channel(options.prefetch);
        let last_error = Arc::new(Mutex::new(None));
        let stop = Shutdown::new();
        runtime.get().spawn(run_source(
            channel,
            options,
            sender,
            last_error.clone(),
            stop.clone(),
        ));
        Ok(GrpcBatchSource {
            batches,
            last_error,
            stop,
            runtime,
        })
    }

    fn last_error(&self) -> String {
        self.last_error
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
            .unwrap_or_else(|| "none recorded".into())
    }
}

impl Drop for GrpcBatchSource {
    fn drop(&mut self) {
        self.stop.trigger();
    }
}

impl BatchSource for GrpcBatchSource {
    fn next_batch_into(&mut self, out: &mut Batch, timeout: Duration) -> Result<(), SourceError> {
        let started = Instant::now();
        let batches = &mut self.batches;
        let received = self
            .runtime
            .get()
            .block_on(async { tokio::time::timeout(timeout, batches.recv()).await });
        match received {
            Ok(Some(Ok(batch))) => {
                *out = batch;
                Ok(())
            }
            Ok(Some(Err(e))) => Err(e),
            Ok(None) => Err(SourceError::Refused(self.last_error())),
            Err(_) => Err(SourceError::Timeout {
                waited: started.elapsed(),
                last_error: self.last_error(),
            }),
        }
    }
}

/// The source's task: open a Sample stream, decode into the queue, reopen after failures.
async fn run_source(
    channel: Channel,
    options: SourceOptions,
    batches: mpsc::Sender<Result<Batch, SourceError>>,
    last_error: Arc<Mutex<Option<String>>>,
    stop: Shutdown,
) {
    let mut backoff = Backoff::new(options.reconnect_min, options.reconnect_max);
    let refused = |code: Code| {
        matches!(
            code,
            Code::NotFound | Code::InvalidArgument | Code::Unauthenticated | Code::PermissionDenied
        )
    };
    loop {
        let mut client = ReplayClient::new(channel.clone())
            .max_decoding_message_size(options.max_message_bytes)
            .max_encoding_message_size(options.max_message_bytes);
        let request = pb::SampleRequest {
            table: options.table.clone(),
            batch_size: options.batch_size as u32,
            seq_len: options.seq_len as u32,
            max_batches: 0,
        };
        let why = match client.sample(options.credential.request(request)).await {
            Err(status) if refused(status.code()) => {
                *last_error.lock().unwrap_or_else(|p| p.into_inner()) =
                    Some(status.message().to_string());
                let _ = batches
                    .send(Err(SourceError::Refused(status.message().to_string())))
                    .await;
                return;
            }
            Err(status) => format!("opening the sample stream failed: {}", status.message()),
            Ok(response) => {
                let mut stream = response.into_inner();
                loop {
                    let message = tokio::select! {
                        message = stream.message() => message,
                        _ = stop.wait() => return,
                    };
                    match message {
                        Ok(Some(message)) => {
                            backoff.reset();
                            let decoded = decode_batch(&message.batch).map_err(SourceError::from);
                            if batches.send(decoded).await.is_err() {
                                return; // the source was dropped
                            }
                        }
                        Ok(None) => break "replay ended the sample stream".to_string(),
                        Err(status) if refused(status.code()) => {
                            let _ = batches
                                .send(Err(SourceError::Refused(status.message().to_string())))
                                .await;
                            return;
                        }
                        Err(status) => break format!("sample stream failed: {}", status.message()),
                    }
                }
            }
        };
        debug!(reason = %why, "sample stream interrupted; reconnecting");
        *last_error.lock().unwrap_or_else(|p| p.into_inner()) = Some(why);
        tokio::select! {
            _ = tokio::time::sleep(backoff.next_wait()) => {}
            _ = stop.wait() => return,
        }
    }
}
