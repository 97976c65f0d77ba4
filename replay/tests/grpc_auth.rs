//! The data plane's credentials on replay's gRPC front end (issue 15 item 1): every method
//! but Health takes a token of this job, each method only the roles it names, and a refused
//! call changes nothing. Actor identity comes from the credential: Insert and LastSequence
//! take a token bound to one actor id and only for that id, and Register assigns fresh ids
//! (above everything assigned or stored, across restarts) to the job's shared actor token.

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
    let register = code(
        client
            .register(credential.request(pb::RegisterRequest {}))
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
        ("Register", register),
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
        let actor = Credential::token(&key.actor_token(5));
        let shared = Credential::token(&key.token(Role::Actor));
        let learner = Credential::token(&key.token(Role::Learner));
        let other_job = Credential::token(&JobKey::generate().actor_token(5));
        use Code::*;
        // The actor goes first, so the learner's sample finds data.
        assert_eq!(
            codes(address, &actor, 0).await,
            [
                ("Insert", Ok),
                ("Sample", PermissionDenied),
                ("Stats", Ok),
                ("LastSequence", Ok),
                ("Episodes", PermissionDenied),
                ("Register", Ok)
            ]
        );
        assert_eq!(
            codes(address, &learner, 1).await,
            [
                ("Insert", PermissionDenied),
                ("Sample", Ok),
                ("Stats", Ok),
                ("LastSequence", PermissionDenied),
                ("Episodes", Ok),
                ("Register", PermissionDenied)
            ]
        );
        // The job's shared actor token names no actor: it registers, reads stats and
        // nothing else.
        assert_eq!(
            codes(address, &shared, 1).await,
            [
                ("Insert", PermissionDenied),
                ("Sample", PermissionDenied),
                ("Stats", Ok),
                ("LastSequence", PermissionDenied),
                ("Episodes", PermissionDenied),
                ("Register", Ok)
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
    let mut sink =
        GrpcChunkSink::connect(&address, options(Credential::token(&key.actor_token(5)))).unwrap();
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

/// A token bound to actor 5 under this test's key.
fn actor(key: &JobKey, id: u64) -> Credential {
    Credential::token(&key.actor_token(id))
}

async fn insert_one(
    address: std::net::SocketAddr,
    credential: &Credential,
    actor_id: u64,
    sequence: u64,
) -> pb::InsertAck {
    let request = pb::InsertRequest {
        table: "train".into(),
        chunk: chunk(actor_id, sequence).encode(),
    };
    let mut acks = grpc_client(address)
        .await
        .insert(credential.request(tokio_stream::iter(vec![request])))
        .await
        .unwrap()
        .into_inner();
    acks.message().await.unwrap().expect("an ack")
}

async fn rejected(address: std::net::SocketAddr, key: &JobKey, reason: &str) -> u64 {
    let stats = grpc_client(address)
        .await
        .stats(actor(key, 5).request(pb::StatsRequest {}))
        .await
        .unwrap()
        .into_inner();
    stats.tables[0].rejected.get(reason).copied().unwrap_or(0)
}

/// Issue 15: "actor_id is not tied to the caller". Before this, any actor token could insert
/// chunks under any actor id and ask for any actor's sequence numbers.
#[test]
fn an_actor_sends_and_asks_only_for_its_own_actor_id() {
    let dir = tempfile::tempdir().unwrap();
    let runtime = runtime();
    let key = JobKey::generate();
    let server = start(
        &runtime,
        authenticated(dir.path(), "grpc_auth_foreign", &key),
    );
    let address = server.grpc_address();
    runtime.block_on(async {
        let five = actor(&key, 5);
        let ack = insert_one(address, &five, 5, 0).await;
        assert_eq!(
            ack.outcome,
            pb::insert_ack::Outcome::Stored as i32,
            "{ack:?}"
        );
        // Actor 5 forging a chunk of actor 6: rejected, counted, not stored.
        let ack = insert_one(address, &five, 6, 0).await;
        assert_eq!(
            ack.outcome,
            pb::insert_ack::Outcome::Rejected as i32,
            "{ack:?}"
        );
        assert_eq!((ack.actor_id, ack.sequence), (6, 0));
        assert!(
            ack.error
                .contains("chunk of actor 6 sent with actor 5's credential"),
            "{}",
            ack.error
        );
        assert_eq!(rejected(address, &key, "foreign_actor").await, 1);
        let status = grpc_client(address)
            .await
            .last_sequence(five.request(pb::LastSequenceRequest {
                actor_id: 6,
                table: "train".into(),
            }))
            .await
            .unwrap_err();
        assert_eq!(status.code(), Code::PermissionDenied);
        assert!(
            status
                .message()
                .contains("asked for actor 6, but the credential is actor 5's"),
            "{}",
            status.message()
        );
        // Actor 6's own token: its chunk goes in (nothing of it was stored before).
        let ack = insert_one(address, &actor(&key, 6), 6, 0).await;
        assert_eq!(
            ack.outcome,
            pb::insert_ack::Outcome::Stored as i32,
            "{ack:?}"
        );
        let stats = grpc_client(address)
            .await
            .stats(five.request(pb::StatsRequest {}))
            .await
            .unwrap()
            .into_inner();
        assert_eq!(
            (stats.tables[0].chunks, stats.tables[0].log_records),
            (2, 2)
        );
        // The shared token cannot insert at all, and says where to go.
        let request = pb::InsertRequest {
            table: "train".into(),
            chunk: chunk(7, 0).encode(),
        };
        let status = grpc_client(address)
            .await
            .insert(
                Credential::token(&key.token(Role::Actor))
                    .request(tokio_stream::iter(vec![request])),
            )
            .await
            .unwrap_err();
        assert_eq!(status.code(), Code::PermissionDenied);
        assert!(
            status.message().contains("Register"),
            "{}",
            status.message()
        );
    });
    stop(&runtime, server);
}

/// Issue 15: "Actor ids on Kubernetes are cksum(pod name) + 1: two pods can collide". Now
/// replay assigns them: distinct, above every stored and every earlier assigned id, and
/// remembered across a restart.
#[test]
fn replay_assigns_fresh_actor_ids_that_survive_a_restart_and_never_repeat() {
    let dir = tempfile::tempdir().unwrap();
    let runtime = runtime();
    let key = JobKey::generate();
    let first = hrl_replay::ASSIGNED_ACTOR_IDS_FROM;
    let shared = Credential::token(&key.token(Role::Actor));
    let register = |address: String, credential: Credential| {
        std::thread::spawn(move || {
            hrl_replay::register_actor(&address, &credential, None, Duration::from_secs(10))
        })
        .join()
        .unwrap()
    };

    let server = start(
        &runtime,
        authenticated(dir.path(), "grpc_auth_assign", &key),
    );
    let address = server.grpc_address().to_string();
    let (a, a_token) = register(address.clone(), shared.clone()).unwrap();
    let (b, _) = register(address.clone(), shared.clone()).unwrap();
    assert_eq!((a, b), (first, first + 1));
    assert_eq!(
        a_token,
        actor(&key, a),
        "the token is bound to the assigned id"
    );
    // A bound token registers as itself, and gets no new id.
    assert_eq!(
        register(address.clone(), actor(&key, 3)).unwrap(),
        (3, actor(&key, 3))
    );
    // The assigned id and its token work end to end: chunks go in under it.
    let mut sink = GrpcChunkSink::connect(
        &address,
        SinkOptions {
            credential: a_token,
            ..SinkOptions::default()
        },
    )
    .unwrap();
    sink.send("train", chunk(a, 0).encode()).unwrap();
    sink.flush(Duration::from_secs(10)).unwrap();
    assert_eq!(sink.stats().stored, 1);
    drop(sink);
    // A chunk from an id above the counter (a launcher's token for a high id) moves it on.
    runtime.block_on(async {
        let ack = insert_one(
            server.grpc_address(),
            &actor(&key, first + 10),
            first + 10,
            0,
        )
        .await;
        assert_eq!(
            ack.outcome,
            pb::insert_ack::Outcome::Stored as i32,
            "{ack:?}"
        );
    });
    let (c, _) = register(address.clone(), shared.clone()).unwrap();
    assert_eq!(c, first + 11);
    // Refused credentials are refused at once, saying why.
    match register(
        address.clone(),
        Credential::token(&key.token(Role::Learner)),
    ) {
        Err(SinkError::Refused(message)) => assert!(message.contains("Register"), "{message}"),
        other => panic!("expected a refusal, got {other:?}"),
    }
    stop(&runtime, server);

    // After a restart: above everything assigned before.
    let server = start(
        &runtime,
        authenticated(dir.path(), "grpc_auth_assign", &key),
    );
    let (d, _) = register(server.grpc_address().to_string(), shared.clone()).unwrap();
    assert_eq!(d, first + 12);
    stop(&runtime, server);

    // A damaged ids file stops replay at start, naming the file; nothing is assigned.
    let file = dir.path().join(hrl_replay::ACTOR_IDS_FILE);
    std::fs::write(&file, "twelve\n").unwrap();
    let error = runtime
        .block_on(hrl_replay::ReplayServer::start(authenticated(
            dir.path(),
            "grpc_auth_assign",
            &key,
        )))
        .err()
        .expect("refused");
    let message = error.to_string();
    assert!(
        message.contains(&file.display().to_string()) && message.contains("twelve"),
        "{message}"
    );
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "twelve\n");
}
