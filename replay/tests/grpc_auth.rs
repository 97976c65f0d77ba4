//! The data plane's credentials on replay's gRPC front end (issue 15 item 1): every method
//! but Health takes a token of this job, each method only the roles it names, and a refused
//! call changes nothing.

mod common;

use std::time::Duration;

use common::*;
use hrl_proto::credential::{Credential, JobKey, Role};
use hrl_proto::v1 as pb;
use hrl_replay::{
    BatchSource, ChunkSink, GrpcBatchSource, GrpcChunkSink, ServerConfig, SinkError, SinkOptions,
    SourceError, SourceOptions,
};
use tonic::Code;

fn authenticated(dir: &std::path::Path, test: &str, key: &JobKey) -> hrl_replay::ServiceConfig {
    let mut config = config(dir, test, free_table());
    config.server.authenticate = true;
    config.server.job_key = Some(key.clone());
    config
}

/// The status code of each data-plane method called with `credential` (Ok as `Code::Ok`).
async fn codes(
    address: std::net::SocketAddr,
    credential: &Credential,
    sequence: u64,
) -> Vec<(&'static str, Code)> {
    let mut client = grpc_client(address).await;
    let code = |result: Result<(), tonic::Status>| result.err().map_or(Code::Ok, |s| s.code());
    let insert = async {
        let request = pb::InsertRequest {
            table: "train".into(),
            chunk: chunk(5, sequence).encode(),
        };
        let stream = tokio_stream::iter(vec![request]);
        let mut acks = client
            .clone()
            .insert(credential.request(stream))
            .await?
            .into_inner();
        let ack = acks.message().await?.expect("an ack");
        assert_eq!(
            ack.outcome,
            pb::insert_ack::Outcome::Stored as i32,
            "{ack:?}"
        );
        Ok(())
    };
    let insert = code(insert.await);
    let sample = async {
        let request = pb::SampleRequest {
            table: "train".into(),
            batch_size: 0,
            seq_len: 0,
            max_batches: 1,
        };
        let mut batches = client
            .clone()
            .sample(credential.request(request))
            .await?
            .into_inner();
        assert!(batches.message().await?.is_some(), "a batch");
        Ok(())
    };
    let sample = code(sample.await);
    let stats = code(
        client
            .stats(credential.request(pb::StatsRequest {}))
            .await
            .map(drop),
    );
    let last = code(
        client
            .last_sequence(credential.request(pb::LastSequenceRequest {
                actor_id: 5,
                table: "train".into(),
            }))
            .await
            .map(drop),
    );
    let episodes = code(
        client
            .episodes(credential.request(pb::EpisodesRequest {
                table: "train".into(),
                after: 0,
                limit: 0,
            }))
            .await
            .map(drop),
    );
    vec![
        ("Insert", insert),
        ("Sample", sample),
        ("Stats", stats),
        ("LastSequence", last),
        ("Episodes", episodes),
    ]
}

#[test]
fn every_method_takes_only_its_roles_tokens_of_this_job_and_refusals_change_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let runtime = runtime();
    let key = JobKey::generate();
    let server = start(&runtime, authenticated(dir.path(), "grpc_auth_roles", &key));
    let address = server.grpc_address();
    runtime.block_on(async {
        let actor = Credential::token(&key.token(Role::Actor));
        let learner = Credential::token(&key.token(Role::Learner));
        let other_job = Credential::token(&JobKey::generate().token(Role::Actor));
        use Code::*;
        // The actor goes first, so the learner's sample finds data.
        assert_eq!(
            codes(address, &actor, 0).await,
            [
                ("Insert", Ok),
                ("Sample", PermissionDenied),
                ("Stats", Ok),
                ("LastSequence", Ok),
                ("Episodes", PermissionDenied)
            ]
        );
        assert_eq!(
            codes(address, &learner, 1).await,
            [
                ("Insert", PermissionDenied),
                ("Sample", Ok),
                ("Stats", Ok),
                ("LastSequence", PermissionDenied),
                ("Episodes", Ok)
            ]
        );
        for (who, credential) in [
            ("nobody", Credential::none()),
            ("another job", other_job),
            ("junk", Credential::token("hrl1.actor.00")),
        ] {
            let got = codes(address, &credential, 1).await;
            assert!(
                got.iter().all(|(_, c)| *c == Unauthenticated),
                "{who}: {got:?}"
            );
        }
        // Only the actor's one chunk is stored; the refused inserts changed nothing.
        let stats = grpc_client(address)
            .await
            .stats(actor.request(pb::StatsRequest {}))
            .await
            .unwrap()
            .into_inner();
        assert_eq!(
            (stats.tables[0].chunks, stats.tables[0].log_records),
            (1, 1)
        );
        // A refusal says what is missing and where a job's processes find their token.
        let status = grpc_client(address)
            .await
            .stats(pb::StatsRequest {})
            .await
            .unwrap_err();
        assert!(
            status.message().contains("HRL_JOB_TOKEN"),
            "{}",
            status.message()
        );
        // Health needs no credential (probes have none).
        let mut health = pb::health_client::HealthClient::connect(format!("http://{address}"))
            .await
            .unwrap();
        health.check(pb::HealthCheckRequest {}).await.unwrap();
    });
    stop(&runtime, server);
}

#[test]
fn the_client_library_sends_its_credential_and_a_refused_one_is_a_clear_error_not_a_hang() {
    let dir = tempfile::tempdir().unwrap();
    let runtime = runtime();
    let key = JobKey::generate();
    let server = start(
        &runtime,
        authenticated(dir.path(), "grpc_auth_clients", &key),
    );
    let address = server.grpc_address().to_string();

    let options = |credential: Credential| SinkOptions {
        credential,
        ..SinkOptions::default()
    };
    let mut sink = GrpcChunkSink::connect(
        &address,
        options(Credential::token(&key.token(Role::Actor))),
    )
    .unwrap();
    assert_eq!(
        sink.last_sequence("train", 5, Duration::from_secs(10))
            .unwrap(),
        None
    );
    for sequence in 0..3 {
        sink.send("train", chunk(5, sequence).encode()).unwrap();
    }
    sink.flush(Duration::from_secs(10)).unwrap();
    assert_eq!(sink.stats().stored, 3);

    let mut source = GrpcBatchSource::connect(
        &address,
        SourceOptions {
            credential: Credential::token(&key.token(Role::Learner)),
            ..SourceOptions::new("train")
        },
    )
    .unwrap();
    let batch = source.next_batch(Duration::from_secs(10)).unwrap();
    assert_eq!(batch.b, free_table().batch_size);

    let mut stranger = GrpcChunkSink::connect(&address, options(Credential::none())).unwrap();
    match stranger.last_sequence("train", 5, Duration::from_secs(10)) {
        Err(SinkError::Refused(message)) => assert!(message.contains("missing"), "{message}"),
        other => panic!("expected a refusal, got {other:?}"),
    }
    // An actor's token cannot sample.
    let mut thief = GrpcBatchSource::connect(
        &address,
        SourceOptions {
            credential: Credential::token(&key.token(Role::Actor)),
            ..SourceOptions::new("train")
        },
    )
    .unwrap();
    match thief.next_batch(Duration::from_secs(10)) {
        Err(SourceError::Refused(message)) => {
            assert!(
                message.contains("an actor token may not call this"),
                "{message}"
            )
        }
        other => panic!("expected a refusal, got {:?}", other.map(|b| b.b)),
    }
    drop((sink, source, stranger, thief));
    stop(&runtime, server);
}

#[test]
fn replay_that_authenticates_will_not_start_without_a_job_key() {
    assert!(
        std::env::var(hrl_proto::credential::KEY_ENV).is_err(),
        "this test needs HRL_JOB_KEY unset"
    );
    let dir = tempfile::tempdir().unwrap();
    let runtime = runtime();
    let mut config = config(dir.path(), "grpc_auth_no_key", free_table());
    config.server = ServerConfig {
        authenticate: true,
        ..config.server
    };
    let error = runtime
        .block_on(hrl_replay::ReplayServer::start(config))
        .err()
        .expect("refused");
    let message = error.to_string();
    assert!(
        message.contains("HRL_JOB_KEY") && message.contains("authenticate = false"),
        "{message}"
    );
    assert!(
        std::fs::read_dir(dir.path()).unwrap().next().is_none(),
        "no log was created"
    );
}
