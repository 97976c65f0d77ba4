//! The gRPC front end's bounds (issue 15 item 3), over a real loopback socket: stream caps
//! answered with RESOURCE_EXHAUSTED while every open stream and Stats go on, a batch that can
//! never fit one message refused before anything is sampled, and a read-ahead budget that
//! holds streams back without losing or wedging any chunk.

mod common;

use std::time::Duration;

use common::*;
use hrl_proto::v1 as pb;
use hrl_replay::{ServiceConfig, TableConfig};
use pb::insert_ack::Outcome;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::Code;

fn request(bytes: Vec<u8>) -> pb::InsertRequest {
    pb::InsertRequest {
        table: "train".into(),
        chunk: bytes,
    }
}

/// An open Insert stream: a sender for requests and the stream of acks.
struct Stream {
    requests: mpsc::Sender<pb::InsertRequest>,
    acks: tonic::Streaming<pb::InsertAck>,
}

async fn open(address: std::net::SocketAddr) -> Result<Stream, tonic::Status> {
    let (requests, receiver) = mpsc::channel(8);
    let acks = grpc_client(address)
        .await
        .insert(ReceiverStream::new(receiver))
        .await?
        .into_inner();
    Ok(Stream { requests, acks })
}

async fn next_ack(stream: &mut Stream) -> pb::InsertAck {
    tokio::time::timeout(Duration::from_secs(60), stream.acks.message())
        .await
        .expect("an ack within 60 s")
        .unwrap()
        .expect("an ack")
}

fn limited(dir: &std::path::Path, test: &str, table: TableConfig) -> ServiceConfig {
    let mut config = config(dir, test, table);
    config.server.max_insert_streams = 2;
    config.server.max_sample_streams = 1;
    config
}

#[test]
fn insert_streams_past_the_cap_are_refused_while_the_open_ones_and_stats_go_on() {
    let dir = tempfile::tempdir().unwrap();
    let runtime = runtime();
    // No sampling yet and a tolerance of one chunk: the second chunk waits on the limiter.
    let table = TableConfig {
        tolerance: 4.0,
        ..free_table()
    };
    let server = start(&runtime, limited(dir.path(), "insert_cap", table));
    let address = server.grpc_address();
    runtime.block_on(async {
        let mut first = open(address).await.unwrap();
        first
            .requests
            .send(request(chunk(1, 0).encode()))
            .await
            .unwrap();
        assert_eq!(next_ack(&mut first).await.outcome, Outcome::Stored as i32);
        first
            .requests
            .send(request(chunk(1, 1).encode()))
            .await
            .unwrap();
        let mut second = open(address).await.unwrap();
        second
            .requests
            .send(request(chunk(2, 0).encode()))
            .await
            .unwrap();
        // Both streams hold a chunk waiting on the rate limiter.
        let deadline = std::time::Instant::now() + Duration::from_secs(30);
        while table_stats(address).await.0.rejected["rate_limited"] < 2 {
            assert!(std::time::Instant::now() < deadline, "inserts never waited");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }

        let refused = open(address)
            .await
            .err()
            .expect("a third stream is refused");
        assert_eq!(refused.code(), Code::ResourceExhausted, "{refused}");
        assert!(
            refused.message().contains("at most 2 Insert streams")
                && refused.message().contains("server.max_insert_streams"),
            "{refused}"
        );
        // Everyone else is still served: Stats answers, and a learner's sampling frees the
        // limiter for both waiting chunks.
        let (stats, _) = table_stats(address).await;
        assert_eq!(stats.inserted_chunks, 1);
        let learner = tokio::spawn(async move {
            let mut samples = grpc_client(address)
                .await
                .sample(pb::SampleRequest {
                    table: "train".into(),
                    batch_size: 0,
                    seq_len: 0,
                    max_batches: 0,
                })
                .await
                .unwrap()
                .into_inner();
            while samples.message().await.unwrap().is_some() {}
        });
        assert_eq!(next_ack(&mut first).await.outcome, Outcome::Stored as i32);
        assert_eq!(next_ack(&mut second).await.outcome, Outcome::Stored as i32);
        learner.abort();

        // A closed stream gives its place back.
        drop(first);
        let deadline = std::time::Instant::now() + Duration::from_secs(30);
        let third = loop {
            match open(address).await {
                Ok(stream) => break stream,
                Err(status) => {
                    assert_eq!(status.code(), Code::ResourceExhausted);
                    assert!(
                        std::time::Instant::now() < deadline,
                        "the place never came back"
                    );
                    tokio::time::sleep(Duration::from_millis(20)).await;
                }
            }
        };
        drop(third);
    });
    stop(&runtime, server);
}

#[test]
fn sample_streams_past_the_cap_are_refused_and_batches_too_big_for_a_message_before_sampling() {
    let dir = tempfile::tempdir().unwrap();
    let runtime = runtime();
    let mut config = limited(dir.path(), "sample_cap", free_table());
    config.server.max_message_bytes = 1 << 20;
    config.server.max_read_ahead_bytes = 1 << 20;
    let server = start(&runtime, config);
    let address = server.grpc_address();
    runtime.block_on(async {
        let mut stream = open(address).await.unwrap();
        for s in 0..4 {
            stream
                .requests
                .send(request(chunk(1, s).encode()))
                .await
                .unwrap();
            assert_eq!(next_ack(&mut stream).await.outcome, Outcome::Stored as i32);
        }
        let sample = |batch_size: u32, seq_len: u32| async move {
            grpc_client(address)
                .await
                .sample(pb::SampleRequest {
                    table: "train".into(),
                    batch_size,
                    seq_len,
                    max_batches: 0,
                })
                .await
        };
        // 64 x 4 steps of 64x64x3 pixels are 3.1 MB: more than a 1 MiB message carries.
        let err = sample(64, 4).await.expect_err("refused");
        assert_eq!(err.code(), Code::InvalidArgument, "{err}");
        assert!(
            err.message().contains("more than one gRPC message"),
            "{err}"
        );
        assert_eq!(
            table_stats(address).await.0.sampled_batches,
            0,
            "nothing sampled"
        );

        let mut open_sample = sample(0, 0).await.unwrap().into_inner();
        assert!(open_sample.message().await.unwrap().is_some());
        let err = sample(0, 0)
            .await
            .expect_err("a second sample stream is refused");
        assert_eq!(err.code(), Code::ResourceExhausted, "{err}");
        assert!(err.message().contains("server.max_sample_streams"), "{err}");
        drop(open_sample);
        let deadline = std::time::Instant::now() + Duration::from_secs(30);
        loop {
            match sample(0, 0).await {
                Ok(stream) => {
                    let mut stream = stream.into_inner();
                    assert!(stream.message().await.unwrap().is_some());
                    break;
                }
                Err(status) => {
                    assert_eq!(status.code(), Code::ResourceExhausted);
                    assert!(
                        std::time::Instant::now() < deadline,
                        "the place never came back"
                    );
                    tokio::time::sleep(Duration::from_millis(20)).await;
                }
            }
        }
    });
    stop(&runtime, server);
}

#[test]
fn a_read_ahead_budget_of_one_chunk_holds_streams_back_and_loses_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let runtime = runtime();
    let mut config = config(dir.path(), "read_ahead", free_table());
    config.server.max_message_bytes = 1 << 20;
    config.server.max_read_ahead_bytes = 1 << 20;
    let server = start(&runtime, config);
    let address = server.grpc_address();
    // 64-step chunks are ~790 kB: one fits the budget at a time.
    let big = |actor, s| chunk_shaped(actor, s, 64, PROPRIO, ACTION).encode();
    assert!(big(1, 0).len() > 1 << 19);
    runtime.block_on(async {
        let mut streams = Vec::new();
        for actor in 1..=4 {
            let stream = open(address).await.unwrap();
            for s in 0..5 {
                stream.requests.send(request(big(actor, s))).await.unwrap();
            }
            streams.push(stream);
        }
        for stream in &mut streams {
            for _ in 0..5 {
                assert_eq!(next_ack(stream).await.outcome, Outcome::Stored as i32);
            }
        }
        let (stats, _) = table_stats(address).await;
        assert_eq!(stats.inserted_chunks, 20);
        for actor in 1..=4 {
            assert_eq!(last_sequence(address, actor).await, Some(4));
        }
    });
    stop(&runtime, server);
}
