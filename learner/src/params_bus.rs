//! Versioned parameters from the learner to the actors: [`ParamsPublisher`] on the learner,
//! [`ParamsSource`] (shm or gRPC) on each actor.
//!
//! Why this exists: actors act with the newest weights the learner has, and swap them in
//! between environment steps without waiting. Only the newest version matters, so both
//! paths are "latest value" channels, not queues: a slow actor skips versions instead of
//! falling behind.
//!
//! - Same host: an iceoryx2 publish-subscribe service of `[u8]` (the `Agent::params`
//!   safetensors blob) with a [`ParamsHeader`] user header. History 1, so an actor that
//!   starts (or restarts) late receives the current version at once; safe overflow, so an
//!   actor that does not read never blocks the learner.
//! - Other hosts: `hrl.v1.Params/WatchParams`, a server stream that sends the current version
//!   and then every newer one ([`ParamsGrpc`]); [`GrpcParamsSource`] reconnects on its own.
//!   Each call carries the caller's job token (`hrl_proto::credential`): the weights are
//!   served to this job's actors only. A refused token ends the watch and `poll` says why.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use hrl_proto::credential::{Credential, Gate, Role};
use hrl_proto::v1 as pb;
use hrl_replay::Shutdown;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use thiserror::Error;
use tokio::sync::{mpsc, watch};
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status};
use tracing::{debug, warn};

/// Largest parameter blob either path carries.
pub const MAX_PARAMS_BYTES: usize = 1 << 30;

/// One published version.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamsUpdate {
    /// 1, 2, ... in publishing order (0 means "none yet").
    pub version: u64,
    /// The learner's update count when the blob was taken.
    pub learner_step: u64,
    /// `Agent::params` (safetensors).
    pub blob: Arc<Vec<u8>>,
}

#[derive(Debug, Error)]
pub enum ParamsError {
    #[error("iceoryx2 params service '{service}': {detail}")]
    Shm { service: String, detail: String },
    #[error("params blob of {len} bytes is larger than the {MAX_PARAMS_BYTES}-byte limit")]
    TooLarge { len: usize },
    #[error("cannot start the gRPC params client for {address}: {detail}")]
    Grpc { address: String, detail: String },
    #[error("the learner at {address} refused this actor's credential: {detail}")]
    Refused { address: String, detail: String },
}

/// User header of a shm params sample.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("hrl_learner::ParamsHeader.v1")]
pub struct ParamsHeader {
    pub version: u64,
    pub learner_step: u64,
}

const SHM_MAX_SUBSCRIBERS: usize = 64;

fn shm_error(service: &str) -> impl Fn(String) -> ParamsError + '_ {
    move |detail| ParamsError::Shm {
        service: service.to_string(),
        detail,
    }
}

type ParamsFactory = iceoryx2::service::port_factory::publish_subscribe::PortFactory<
    ipc_threadsafe::Service,
    [u8],
    ParamsHeader,
>;

/// Opens (or creates) the params service with the settings both sides must agree on.
fn open_service(
    service: &str,
) -> Result<(Node<ipc_threadsafe::Service>, ParamsFactory), ParamsError> {
    let err = shm_error(service);
    let node = NodeBuilder::new()
        // The processes handle SIGINT/SIGTERM themselves (graceful shutdown).
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc_threadsafe::Service>()
        .map_err(|e| err(format!("cannot create an iceoryx2 node: {e}")))?;
    let name = ServiceName::new(service).map_err(|e| err(format!("not a valid name: {e}")))?;
    let factory = node
        .service_builder(&name)
        .publish_subscribe::<[u8]>()
        .user_header::<ParamsHeader>()
        .history_size(1)
        .subscriber_max_buffer_size(1)
        .subscriber_max_borrowed_samples(1)
        .enable_safe_overflow(true)
        .max_publishers(1)
        .max_subscribers(SHM_MAX_SUBSCRIBERS)
        .max_nodes(SHM_MAX_SUBSCRIBERS + 2)
        .open_or_create()
        .map_err(|e| err(format!("cannot open or create it: {e:?}")))?;
    Ok((node, factory))
}

struct ShmPublisher {
    service: String,
    _node: Node<ipc_threadsafe::Service>,
    publisher: iceoryx2::port::publisher::Publisher<ipc_threadsafe::Service, [u8], ParamsHeader>,
}

/// The learner's side: publishes each version to the shm service (if configured) and to every
/// open `WatchParams` stream.
pub struct ParamsPublisher {
    latest: Arc<watch::Sender<Option<ParamsUpdate>>>,
    shm: Option<ShmPublisher>,
}

impl ParamsPublisher {
    /// `shm_service` empty: gRPC only. `size_hint`: the blob size (the shm pool grows past it).
    pub fn new(shm_service: &str, size_hint: usize) -> Result<ParamsPublisher, ParamsError> {
        let shm = if shm_service.is_empty() {
            None
        } else {
            let (node, factory) = open_service(shm_service)?;
            let publisher = factory
                .publisher_builder()
                .initial_max_slice_len(size_hint.max(1))
                .allocation_strategy(AllocationStrategy::PowerOfTwo)
                .create()
                .map_err(|e| {
                    shm_error(shm_service)(format!("cannot create the publisher: {e:?}"))
                })?;
            Some(ShmPublisher {
                service: shm_service.to_string(),
                _node: node,
                publisher,
            })
        };
        Ok(ParamsPublisher {
            latest: Arc::new(watch::channel(None).0),
            shm,
        })
    }

    /// Makes `update` the current version on both paths.
    pub fn publish(&mut self, update: ParamsUpdate) -> Result<(), ParamsError> {
        if update.blob.len() > MAX_PARAMS_BYTES {
            return Err(ParamsError::TooLarge {
                len: update.blob.len(),
            });
        }
        if let Some(shm) = &self.shm {
            let err = shm_error(&shm.service);
            let mut sample = shm
                .publisher
                .loan_slice_uninit(update.blob.len())
                .map_err(|e| err(format!("cannot loan {} bytes: {e:?}", update.blob.len())))?;
            *sample.user_header_mut() = ParamsHeader {
                version: update.version,
                learner_step: update.learner_step,
            };
            let sample = sample.write_from_slice(&update.blob);
            sample
                .send()
                .map_err(|e| err(format!("cannot send: {e:?}")))?;
        }
        self.latest.send_replace(Some(update));
        Ok(())
    }

    /// Delivers the current version to shm subscribers that connected since the last call.
    /// Call it regularly (the learner does after every update).
    pub fn update_connections(&self) {
        if let Some(shm) = &self.shm {
            if let Err(e) = shm.publisher.update_connections() {
                debug!(error = ?e, "params: update_connections failed");
            }
        }
    }

    /// The `hrl.v1.Params` gRPC service over the same versions; its streams end when
    /// `shutdown` triggers (so that the server's graceful shutdown does not wait forever).
    /// The gRPC service; `gate` checks each WatchParams caller's job token (an actor's or
    /// the learner's).
    pub fn grpc_service(&self, shutdown: Shutdown, gate: Gate) -> ParamsGrpc {
        ParamsGrpc {
            latest: self.latest.clone(),
            shutdown,
            gate,
        }
    }
}

/// `hrl.v1.Params`: `WatchParams` streams the current version, then each newer one.
#[derive(Clone)]
pub struct ParamsGrpc {
    latest: Arc<watch::Sender<Option<ParamsUpdate>>>,
    shutdown: Shutdown,
    gate: Gate,
}

#[tonic::async_trait]
impl pb::params_server::Params for ParamsGrpc {
    type WatchParamsStream = ReceiverStream<Result<pb::ParamsUpdate, Status>>;

    #[tracing::instrument(skip_all)]
    async fn watch_params(
        &self,
        request: Request<pb::WatchParamsRequest>,
    ) -> Result<Response<Self::WatchParamsStream>, Status> {
        self.gate
            .admit(&request, "WatchParams", &[Role::Actor, Role::Learner])?;
        let mut after = request.into_inner().after_version;
        let mut receiver = self.latest.subscribe();
        let (sender, stream) = mpsc::channel(1);
        let shutdown = self.shutdown.clone();
        tokio::spawn(async move {
            loop {
                let current = receiver.borrow_and_update().clone();
                if let Some(update) = current.filter(|u| u.version > after) {
                    after = update.version;
                    let message = pb::ParamsUpdate {
                        version: update.version,
                        learner_step: update.learner_step,
                        safetensors: update.blob.as_ref().clone(),
                    };
                    if sender.send(Ok(message)).await.is_err() {
                        return; // the actor went away
                    }
                }
                tokio::select! {
                    changed = receiver.changed() => if changed.is_err() { return },
                    _ = sender.closed() => return,
                    _ = shutdown.wait() => return,
                }
            }
        });
        Ok(Response::new(ReceiverStream::new(stream)))
    }
}

/// The actor's side: the newest parameters, if newer than what it has.
pub trait ParamsSource: Send {
    /// The newest version above the last one returned, if there is one. Never blocks.
    fn poll(&mut self) -> Result<Option<ParamsUpdate>, ParamsError>;
}

/// Reads params from the learner's iceoryx2 service on the same host.
pub struct ShmParamsSource {
    service: String,
    _node: Node<ipc_threadsafe::Service>,
    subscriber: iceoryx2::port::subscriber::Subscriber<ipc_threadsafe::Service, [u8], ParamsHeader>,
    last_version: u64,
}

impl ShmParamsSource {
    pub fn new(service: &str) -> Result<ShmParamsSource, ParamsError> {
        let (node, factory) = open_service(service)?;
        let subscriber = factory
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .map_err(|e| shm_error(service)(format!("cannot create the subscriber: {e:?}")))?;
        Ok(ShmParamsSource {
            service: service.to_string(),
            _node: node,
            subscriber,
            last_version: 0,
        })
    }
}

impl ParamsSource for ShmParamsSource {
    fn poll(&mut self) -> Result<Option<ParamsUpdate>, ParamsError> {
        let mut newest = None;
        loop {
            let sample = self
                .subscriber
                .receive()
                .map_err(|e| shm_error(&self.service)(format!("cannot receive: {e:?}")))?;
            let Some(sample) = sample else { break };
            let header = *sample.user_header();
            if header.version > self.last_version {
                self.last_version = header.version;
                newest = Some(ParamsUpdate {
                    version: header.version,
                    learner_step: header.learner_step,
                    blob: Arc::new(sample.payload().to_vec()),
                });
            }
        }
        Ok(newest)
    }
}

/// Watches `hrl.v1.Params/WatchParams` of a learner on another host, reconnecting on its own
/// in a background thread; `poll` returns what arrived.
pub struct GrpcParamsSource {
    latest: Arc<Mutex<Option<ParamsUpdate>>>,
    /// Set when the learner refused the credential (it will not change by asking again).
    refused: Arc<Mutex<Option<String>>>,
    address: String,
    last_version: u64,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl GrpcParamsSource {
    /// `address`: `host:port` of the learner's gRPC server; `credential`: the actor's job
    /// token, sent with every WatchParams call; `tls`: the CA to trust, for a learner whose
    /// `[params.tls]` is set.
    pub fn connect(
        address: &str,
        credential: Credential,
        tls: Option<&hrl_proto::tls::ClientTls>,
    ) -> Result<GrpcParamsSource, ParamsError> {
        let grpc_error = |detail: String| ParamsError::Grpc {
            address: address.to_string(),
            detail,
        };
        let (uri, host) = hrl_proto::tls::client_uri(address, tls.is_some());
        let mut endpoint =
            tonic::transport::Endpoint::from_shared(uri).map_err(|e| grpc_error(e.to_string()))?;
        if let Some(tls) = tls {
            endpoint = endpoint
                .tls_config(tls.config(&host).map_err(grpc_error)?)
                .map_err(|e| grpc_error(format!("TLS: {e}")))?;
        }
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| ParamsError::Grpc {
                address: address.to_string(),
                detail: e.to_string(),
            })?;
        let latest = Arc::new(Mutex::new(None));
        let refused = Arc::new(Mutex::new(None));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = std::thread::Builder::new()
            .name("params watch".into())
            .spawn({
                let watch = Watch {
                    endpoint,
                    address: address.to_string(),
                    credential,
                    latest: latest.clone(),
                    refused: refused.clone(),
                    stop: stop.clone(),
                };
                move || runtime.block_on(watch_loop(watch))
            })
            .map_err(|e| ParamsError::Grpc {
                address: address.to_string(),
                detail: e.to_string(),
            })?;
        Ok(GrpcParamsSource {
            latest,
            refused,
            address: address.to_string(),
            last_version: 0,
            stop,
            thread: Some(thread),
        })
    }
}

/// What the watch thread needs.
struct Watch {
    endpoint: tonic::transport::Endpoint,
    address: String,
    credential: Credential,
    latest: Arc<Mutex<Option<ParamsUpdate>>>,
    refused: Arc<Mutex<Option<String>>>,
    stop: Arc<AtomicBool>,
}

async fn watch_loop(watch: Watch) {
    let mut wait = Duration::from_millis(50);
    while !watch.stop.load(Ordering::Relaxed) {
        let after = watch
            .latest
            .lock()
            .expect("params lock")
            .as_ref()
            .map_or(0, |u| u.version);
        match watch_once(&watch, after).await {
            Ok(()) => wait = Duration::from_millis(50),
            Err(WatchEnd::Refused(detail)) => {
                warn!(address = %watch.address, %detail, "params: the learner refused this actor's credential");
                *watch.refused.lock().expect("params lock") = Some(detail);
                return;
            }
            Err(WatchEnd::Failed(e)) => {
                debug!(address = %watch.address, error = %e, "params: watch failed; reconnecting");
                tokio::time::sleep(wait).await;
                wait = (wait * 2).min(Duration::from_secs(2));
            }
        }
    }
}

enum WatchEnd {
    Refused(String),
    Failed(String),
}

fn watch_end(status: Status) -> WatchEnd {
    match status.code() {
        tonic::Code::Unauthenticated | tonic::Code::PermissionDenied => {
            WatchEnd::Refused(status.message().to_string())
        }
        _ => WatchEnd::Failed(status.to_string()),
    }
}

async fn watch_once(watch: &Watch, after_version: u64) -> Result<(), WatchEnd> {
    let (latest, stop) = (&watch.latest, &watch.stop);
    let channel = watch
        .endpoint
        .connect()
        .await
        .map_err(|e| WatchEnd::Failed(e.to_string()))?;
    let mut client =
        pb::params_client::ParamsClient::new(channel).max_decoding_message_size(MAX_PARAMS_BYTES);
    let mut stream = client
        .watch_params(
            watch
                .credential
                .request(pb::WatchParamsRequest { after_version }),
        )
        .await
        .map_err(watch_end)?
        .into_inner();
    while !stop.load(Ordering::Relaxed) {
        let next = tokio::time::timeout(Duration::from_millis(200), stream.message()).await;
        match next {
            Err(_) => continue, // no new version yet; check the stop flag
            Ok(Err(status)) => return Err(watch_end(status)),
            Ok(Ok(None)) => return Err(WatchEnd::Failed("the learner closed the stream".into())),
            Ok(Ok(Some(message))) => {
                *latest.lock().expect("params lock") = Some(ParamsUpdate {
                    version: message.version,
                    learner_step: message.learner_step,
                    blob: Arc::new(message.safetensors),
                });
            }
        }
    }
    Ok(())
}

impl ParamsSource for GrpcParamsSource {
    fn poll(&mut self) -> Result<Option<ParamsUpdate>, ParamsError> {
        if let Some(detail) = self.refused.lock().expect("params lock").clone() {
            return Err(ParamsError::Refused {
                address: self.address.clone(),
                detail,
            });
        }
        let latest = self.latest.lock().expect("params lock");
        match latest.as_ref() {
            Some(update) if update.version > self.last_version => {
                self.last_version = update.version;
                Ok(Some(update.clone()))
            }
            _ => Ok(None),
        }
    }
}

impl Drop for GrpcParamsSource {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            if thread.join().is_err() {
                warn!("params watch thread panicked");
            }
        }
    }
}
