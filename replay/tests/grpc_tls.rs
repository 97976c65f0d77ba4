//! Optional TLS on replay's gRPC front end (issue 15 item 1): with `[server.tls]` set, the
//! client library (chunk sink, batch source, Register) works over TLS with the job's CA, and
//! a client that speaks plain HTTP/2, trusts another CA or expects another name gets nothing
//! in and nothing out. A certificate file that is not one stops replay before it opens its
//! log.

mod common;

use std::time::Duration;

use common::*;
use hrl_proto::credential::{Credential, JobKey, Role};
use hrl_proto::tls::{ClientTls, JobCertificates};
use hrl_replay::{
    register_actor, BatchSource, ChunkSink, GrpcBatchSource, GrpcChunkSink, SinkError, SinkOptions,
    SourceOptions,
};

fn tls_config(
    dir: &std::path::Path,
    test: &str,
    key: &JobKey,
    certs: &std::path::Path,
) -> (hrl_replay::ServiceConfig, ClientTls) {
    let names = ["localhost".to_string(), "127.0.0.1".to_string()];
    let (server, client) = JobCertificates::generate(&names)
        .unwrap()
        .write(certs)
        .unwrap();
    let mut config = config(dir, test, free_table());
    config.server.authenticate = true;
    config.server.job_key = Some(key.clone());
    config.server.tls = Some(server);
    (config, client)
}

fn sink(address: &str, key: &JobKey, tls: Option<ClientTls>) -> GrpcChunkSink {
    GrpcChunkSink::connect(
        address,
        SinkOptions {
            credential: Credential::token(&key.actor_token(5)),
            tls,
            ack_timeout: Duration::from_secs(2),
            ..SinkOptions::default()
        },
    )
    .unwrap()
}

#[test]
fn the_client_library_works_over_tls_and_clients_without_the_jobs_ca_get_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let certs = tempfile::tempdir().unwrap();
    let runtime = runtime();
    let key = JobKey::generate();
    let (config, client_tls) = tls_config(dir.path(), "grpc_tls", &key, certs.path());
    let server = start(&runtime, config);
    let address = server.grpc_address().to_string();

    // The job's own clients, trusting the job's CA.
    let mut good = sink(&address, &key, Some(client_tls.clone()));
    assert_eq!(
        good.last_sequence("train", 5, Duration::from_secs(10))
            .unwrap(),
        None
    );
    for sequence in 0..3 {
        good.send("train", chunk(5, sequence).encode()).unwrap();
    }
    good.flush(Duration::from_secs(10)).unwrap();
    assert_eq!(good.stats().stored, 3);
    let mut source = GrpcBatchSource::connect(
        &address,
        SourceOptions {
            credential: Credential::token(&key.token(Role::Learner)),
            tls: Some(client_tls.clone()),
            ..SourceOptions::new("train")
        },
    )
    .unwrap();
    assert_eq!(
        source.next_batch(Duration::from_secs(10)).unwrap().b,
        free_table().batch_size
    );
    let shared = Credential::token(&key.token(Role::Actor));
    let (id, _) = register_actor(
        &address,
        &shared,
        Some(&client_tls),
        Duration::from_secs(10),
    )
    .unwrap();
    assert_eq!(id, hrl_replay::ASSIGNED_ACTOR_IDS_FROM);

    // Plain HTTP/2, another job's CA, or a name the certificate does not carry: no answer,
    // and whatever they tried to send is not stored.
    let other_ca = JobCertificates::generate(&["localhost".to_string()])
        .unwrap()
        .write(&certs.path().join("other"))
        .unwrap()
        .1;
    let wrong_name = ClientTls {
        domain: Some("replay.elsewhere".into()),
        ..client_tls.clone()
    };
    for (who, tls) in [
        ("plain HTTP/2", None),
        ("another CA", Some(other_ca)),
        ("another name", Some(wrong_name)),
    ] {
        let mut stranger = sink(&address, &key, tls);
        match stranger.last_sequence("train", 5, Duration::from_secs(3)) {
            Err(SinkError::Timeout { last_error, .. }) => {
                assert!(!last_error.is_empty(), "{who}")
            }
            other => panic!("{who}: expected no answer, got {other:?}"),
        }
        stranger.send("train", chunk(5, 3).encode()).unwrap();
        assert!(
            stranger.flush(Duration::from_secs(3)).is_err(),
            "{who}: a chunk got through"
        );
        assert_eq!(stranger.stats().stored, 0, "{who}");
    }
    assert_eq!(
        good.last_sequence("train", 5, Duration::from_secs(10))
            .unwrap(),
        Some(2),
        "only the job's own chunks are stored"
    );
    drop((good, source));
    stop(&runtime, server);
}

#[test]
fn a_certificate_file_that_is_not_one_stops_replay_before_it_opens_its_log() {
    let dir = tempfile::tempdir().unwrap();
    let certs = tempfile::tempdir().unwrap();
    let runtime = runtime();
    let key = JobKey::generate();
    let log = dir.path().join("log");
    let (mut config, _) = tls_config(&log, "grpc_tls_bad", &key, certs.path());
    std::fs::write(certs.path().join("key.pem"), "not a key").unwrap();
    let message = runtime
        .block_on(hrl_replay::ReplayServer::start(config.clone()))
        .err()
        .expect("refused")
        .to_string();
    assert!(
        message.contains("[server.tls]") && message.contains("key.pem"),
        "{message}"
    );
    assert!(!log.exists(), "no log was created");
    config.server.tls.as_mut().unwrap().cert = certs.path().join("missing.pem");
    let message = runtime
        .block_on(hrl_replay::ReplayServer::start(config))
        .err()
        .expect("refused")
        .to_string();
    assert!(message.contains("missing.pem"), "{message}");
}
