//! The replay service as a whole: [`Replay`] opened from its log, the gRPC front end on a
//! socket and the shm front end, started together and shut down gracefully together.
//!
//! Why this exists: the `hrl-replay` binary and the in-process tests start exactly the same
//! thing, so the binary stays a thin wrapper (flags, logging, signals) around
//! [`ReplayServer::start`] and [`ReplayServer::shutdown`].
//!
//! Graceful shutdown, in order: trigger [`Shutdown`] (Health turns NOT_SERVING; no new
//! requests are taken; a chunk being stored is finished and acknowledged, one still waiting
//! for the rate limiter is answered RETRY; streams end), wait for the gRPC server to close
//! its connections (at most `drain_timeout`), join the shm threads, fsync every log
//! ([`Replay::flush`]), and release the log directories.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use hrl_proto::v1 as pb;
use thiserror::Error;
use tokio::net::TcpListener;
use tokio::task::JoinHandle;
use tokio_stream::wrappers::TcpListenerStream;
use tracing::{info, info_span, warn};

use crate::grpc_server::{HealthGrpc, Limits, ReplayGrpc};
use crate::log::Recovery;
use crate::replay::{Replay, ReplayError};
use crate::service_config::{ServerConfig, ServiceConfig};
use crate::shm::{ShmError, ShmFrontEnd, ShmOptions};
use crate::shutdown::Shutdown;

/// HTTP/2 flow-control windows of the gRPC server and clients, in bytes.
pub const HTTP2_STREAM_WINDOW: u32 = 16 << 20;
pub const HTTP2_CONNECTION_WINDOW: u32 = 64 << 20;
/// Largest HTTP/2 frame either side accepts (the protocol's default is 16 kB).
pub const HTTP2_MAX_FRAME: u32 = 1 << 20;

/// Why the service could not start or stop cleanly.
#[derive(Debug, Error)]
pub enum ServerError {
    #[error(transparent)]
    Replay(#[from] ReplayError),
    #[error("cannot listen on {address}: {source}; pick a free port or 0 for any")]
    Bind {
        address: String,
        source: std::io::Error,
    },
    #[error(transparent)]
    Shm(#[from] ShmError),
    #[error("gRPC server failed: {0}")]
    Grpc(String),
    #[error("{0}")]
    Internal(String),
    #[error("{0}")]
    Credentials(String),
    #[error("[server.tls]: {0}")]
    Tls(String),
}

/// A running replay service (see the module doc).
pub struct ReplayServer {
    replay: Arc<Replay>,
    grpc_address: SocketAddr,
    shutdown: Shutdown,
    grpc: JoinHandle<Result<(), tonic::transport::Error>>,
    shm: Option<ShmFrontEnd>,
    drain_timeout: Duration,
}

impl ReplayServer {
    /// Opens replay (recovering every table from its log), binds the gRPC address and starts
    /// the front ends. Call within a tokio runtime (multi-threaded).
    pub async fn start(config: ServiceConfig) -> Result<ReplayServer, ServerError> {
        let ServiceConfig { replay, server } = config;
        // Refuse before recovering the log, which can take a while (and creates it).
        server.gate().map_err(ServerError::Credentials)?;
        if let Some(tls) = &server.tls {
            tls.config().map_err(ServerError::Tls)?;
        }
        let replay = tokio::task::spawn_blocking(move || Replay::open(replay))
            .await
            .map_err(|e| ServerError::Internal(format!("opening replay panicked: {e}")))??;
        for (table, recovery) in replay.recovery() {
            log_recovery(table, recovery);
        }
        Self::start_with(Arc::new(replay), &server).await
    }

    /// Starts the front ends over an already opened [`Replay`].
    pub async fn start_with(
        replay: Arc<Replay>,
        server: &ServerConfig,
    ) -> Result<ReplayServer, ServerError> {
        let gate = server.gate().map_err(ServerError::Credentials)?;
        if gate.is_open() {
            warn!(
                "[server] authenticate = false: every gRPC caller is admitted without a credential"
            );
        }
        // Read the certificate before anything is bound or opened, so a bad file changes
        // nothing.
        let tls = server
            .tls
            .as_ref()
            .map(|tls| tls.config())
            .transpose()
            .map_err(ServerError::Tls)?;
        let listener = TcpListener::bind(&server.grpc_listen)
            .await
            .map_err(|source| ServerError::Bind {
                address: server.grpc_listen.clone(),
                source,
            })?;
        let grpc_address = listener.local_addr().map_err(|source| ServerError::Bind {
            address: server.grpc_listen.clone(),
            source,
        })?;
        let shutdown = Shutdown::new();
        let shm = if server.shm_enabled {
            let options = ShmOptions {
                prefix: server.shm_prefix.clone(),
                max_actors: server.shm_max_actors,
                max_learners: server.shm_max_learners,
            };
            let (replay, shutdown) = (replay.clone(), shutdown.clone());
            let started =
                tokio::task::spawn_blocking(move || ShmFrontEnd::start(replay, &options, shutdown))
                    .await
                    .map_err(|e| ServerError::Internal(format!("starting shm panicked: {e}")))??;
            info!(prefix = %server.shm_prefix, "shm front end serving");
            Some(started)
        } else {
            None
        };
        let replay_service = pb::replay_server::ReplayServer::new(ReplayGrpc::new(
            replay.clone(),
            shutdown.clone(),
            Limits::new(server),
            gate,
        ))
        .max_decoding_message_size(server.max_message_bytes)
        .max_encoding_message_size(server.max_message_bytes);
        let health_service =
            pb::health_server::HealthServer::new(HealthGrpc::new(shutdown.clone()));
        let stopping = shutdown.clone();
        let mut builder = tonic::transport::Server::builder();
        if let Some(tls) = tls {
            builder = builder
                .tls_config(tls)
                .map_err(|e| ServerError::Tls(e.to_string()))?;
            info!("gRPC front end uses TLS");
        }
        let grpc = tokio::spawn(
            builder
                // Chunks are ~800 kB and batches ~13 MB: HTTP/2's default 1 MB stream window
                // would make every chunk wait for a window update.
                .initial_stream_window_size(HTTP2_STREAM_WINDOW)
                .initial_connection_window_size(HTTP2_CONNECTION_WINDOW)
                .max_frame_size(HTTP2_MAX_FRAME)
                .tcp_nodelay(true)
                .trace_fn(|request| info_span!("grpc", method = %request.uri().path()))
                .add_service(replay_service)
                .add_service(health_service)
                .serve_with_incoming_shutdown(TcpListenerStream::new(listener), async move {
                    stopping.wait().await
                }),
        );
        info!(address = %grpc_address, "gRPC front end serving");
        Ok(ReplayServer {
            replay,
            grpc_address,
            shutdown,
            grpc,
            shm,
            drain_timeout: server.drain_timeout(),
        })
    }

    /// The address the gRPC services are bound to (the real port when configured with 0).
    pub fn grpc_address(&self) -> SocketAddr {
        self.grpc_address
    }

    pub fn replay(&self) -> &Arc<Replay> {
        &self.replay
    }

    /// The signal that starts graceful shutdown (e.g. to trigger it from a signal handler).
    pub fn shutdown_signal(&self) -> Shutdown {
        self.shutdown.clone()
    }

    /// Graceful shutdown (see the module doc). When it returns `Ok`, every acknowledged
    /// chunk is fsync'd and the log directories are free for another process.
    pub async fn shutdown(self) -> Result<(), ServerError> {
        self.shutdown.trigger();
        let mut grpc = self.grpc;
        let grpc_result = match tokio::time::timeout(self.drain_timeout, &mut grpc).await {
            Ok(Ok(result)) => result.map_err(|e| ServerError::Grpc(e.to_string())),
            Ok(Err(e)) => Err(ServerError::Internal(format!("gRPC task failed: {e}"))),
            Err(_) => {
                warn!(timeout = ?self.drain_timeout, "gRPC streams did not drain in time; closing them");
                grpc.abort();
                Ok(())
            }
        };
        let shm_result = match self.shm {
            Some(shm) => tokio::task::spawn_blocking(move || shm.stop_and_join())
                .await
                .map_err(|e| ServerError::Internal(format!("stopping shm panicked: {e}")))?
                .map_err(ServerError::from),
            None => Ok(()),
        };
        let replay = self.replay;
        let flushed = tokio::task::spawn_blocking(move || -> Result<(), ServerError> {
            // Blocking-pool tasks of finished requests may hold the last clones for a moment;
            // once they are done nothing can append any more: flush, then release the logs.
            let deadline = Instant::now() + Duration::from_secs(10);
            let mut replay = replay;
            loop {
                match Arc::try_unwrap(replay) {
                    Ok(replay) => {
                        replay.flush()?;
                        drop(replay);
                        return Ok(());
                    }
                    Err(shared) if Instant::now() < deadline => {
                        replay = shared;
                        std::thread::sleep(Duration::from_millis(5));
                    }
                    Err(shared) => {
                        shared.flush()?;
                        return Err(ServerError::Internal(
                            "replay is still in use 10 s after shutdown (flushed, but its logs stay locked)".into(),
                        ));
                    }
                }
            }
        })
        .await
        .map_err(|e| ServerError::Internal(format!("flushing panicked: {e}")))?;
        flushed?;
        info!("replay logs flushed; shutdown complete");
        grpc_result.and(shm_result)
    }
}

/// Reports what opening a table's log found; a torn tail is a warning with its place.
fn log_recovery(table: &str, recovery: &Recovery) {
    match &recovery.truncated_at {
        Some((path, offset)) => warn!(
            table,
            records = recovery.records,
            segments = recovery.segments,
            truncated_bytes = recovery.truncated_bytes,
            file = %path.display(),
            offset,
            "log recovered; torn tail cut (a crash mid-append; that chunk was never acknowledged)"
        ),
        None => info!(
            table,
            records = recovery.records,
            segments = recovery.segments,
            "log recovered"
        ),
    }
}
