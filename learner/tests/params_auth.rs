//! The learner's WatchParams over a real loopback socket takes only this job's tokens
//! (issue 15 item 1: it used to serve the weights to anyone who could reach the port), and a
//! refused actor hears why instead of waiting forever.

use std::sync::Arc;
use std::time::{Duration, Instant};

use hrl_learner::{GrpcParamsSource, ParamsError, ParamsPublisher, ParamsSource, ParamsUpdate};
use hrl_proto::credential::{Credential, Gate, JobKey, Role};
use hrl_proto::v1 as pb;
use hrl_replay::Shutdown;
use tokio_stream::wrappers::TcpListenerStream;

/// What `source` ends with within 30 s: the first update, or the error `poll` returned.
fn first_answer(mut source: GrpcParamsSource) -> Result<ParamsUpdate, ParamsError> {
    let started = Instant::now();
    while started.elapsed() < Duration::from_secs(30) {
        if let Some(update) = source.poll()? {
            return Ok(update);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    panic!("neither an update nor a refusal within 30 s");
}

/// A params server on a loopback port that has published `version` (learner step `step`),
/// checking tokens of `key`, behind TLS when `tls` is set; with its address and a handle
/// that stops it.
struct Served {
    runtime: tokio::runtime::Runtime,
    address: String,
    shutdown: Shutdown,
    server: tokio::task::JoinHandle<Result<(), tonic::transport::Error>>,
    _publisher: ParamsPublisher,
}

fn serve(key: &JobKey, version: u64, step: u64, tls: Option<&hrl_proto::tls::ServerTls>) -> Served {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let mut publisher = ParamsPublisher::new("", 16).unwrap();
    publisher
        .publish(ParamsUpdate {
            version,
            learner_step: step,
            blob: Arc::new(b"weights".to_vec()),
        })
        .unwrap();
    let shutdown = Shutdown::new();
    let service = pb::params_server::ParamsServer::new(
        publisher.grpc_service(shutdown.clone(), Gate::new(Some(key.clone()), "learner")),
    );
    let listener = runtime
        .block_on(tokio::net::TcpListener::bind("127.0.0.1:0"))
        .unwrap();
    let address = listener.local_addr().unwrap().to_string();
    let stopping = shutdown.clone();
    let mut builder = tonic::transport::Server::builder();
    if let Some(tls) = tls {
        builder = builder.tls_config(tls.config().unwrap()).unwrap();
    }
    let server = runtime.spawn(
        builder
            .add_service(service)
            .serve_with_incoming_shutdown(TcpListenerStream::new(listener), async move {
                stopping.wait().await
            }),
    );
    Served {
        runtime,
        address,
        shutdown,
        server,
        _publisher: publisher,
    }
}

impl Served {
    fn stop(self) {
        self.shutdown.trigger();
        self.runtime.block_on(self.server).unwrap().unwrap();
    }
}

#[test]
fn watch_params_serves_this_jobs_tokens_only_and_a_refused_actor_is_told_why() {
    let key = JobKey::generate();
    let served = serve(&key, 1, 7, None);
    let address = served.address.clone();

    let actor = Credential::token(&key.token(Role::Actor));
    let update = first_answer(GrpcParamsSource::connect(&address, actor, None).unwrap()).unwrap();
    assert_eq!((update.version, update.learner_step), (1, 7));
    assert_eq!(update.blob.as_slice(), b"weights");

    for (who, credential, says) in [
        ("nobody", Credential::none(), "missing"),
        (
            "another job",
            Credential::token(&JobKey::generate().token(Role::Actor)),
            "not made for this job",
        ),
    ] {
        let source = GrpcParamsSource::connect(&address, credential, None).unwrap();
        match first_answer(source) {
            Err(ParamsError::Refused { detail, .. }) => {
                assert!(detail.contains(says), "{who}: {detail}")
            }
            other => panic!(
                "{who}: expected a refusal, got {:?}",
                other.map(|u| u.version)
            ),
        }
    }
    served.stop();
}

/// With TLS on the params server (`[params.tls]`), an actor that trusts the job's CA gets the
/// weights and one speaking plain HTTP/2 gets nothing.
#[test]
fn watch_params_over_tls_reaches_actors_with_the_jobs_ca_only() {
    use hrl_proto::tls::JobCertificates;
    let certs = tempfile::tempdir().unwrap();
    let (server_tls, client_tls) = JobCertificates::generate(&["127.0.0.1".to_string()])
        .unwrap()
        .write(certs.path())
        .unwrap();
    let key = JobKey::generate();
    let served = serve(&key, 3, 9, Some(&server_tls));
    let address = served.address.clone();
    let actor = || Credential::token(&key.actor_token(1));
    let update =
        first_answer(GrpcParamsSource::connect(&address, actor(), Some(&client_tls)).unwrap())
            .unwrap();
    assert_eq!((update.version, update.learner_step), (3, 9));
    let mut plain = GrpcParamsSource::connect(&address, actor(), None).unwrap();
    let started = Instant::now();
    while started.elapsed() < Duration::from_secs(3) {
        assert!(
            plain.poll().unwrap().is_none(),
            "plain HTTP/2 got the weights"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    served.stop();
}
