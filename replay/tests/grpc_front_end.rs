//! The gRPC front end over a real loopback socket: acks, rejections, stats, sampling under the
//! rate limiter, health, and the client library's reconnect path.

mod common;

use std::time::Duration;

use common::*;
use hrl_proto::v1 as pb;
use hrl_replay::{
    BatchSource, ChunkSink, GrpcBatchSource, GrpcChunkSink, SinkError, SinkOptions, SourceError,
    SourceOptions, TableConfig,
};
use pb::insert_ack::Outcome;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;

/// Sends `requests` on one Insert stream and returns the acks, in order.
async fn insert_all(
    address: std::net::SocketAddr,
    requests: Vec<pb::InsertRequest>,
) -> Vec<pb::InsertAck> {
    let (sender, receiver) = mpsc::channel(requests.len().max(1));
    let count = requests.len();
    for request in requests {
        sender.send(request).await.unwrap();
    }
    let mut acks = grpc_client(address)
        .await
        .insert(ReceiverStream::new(receiver))
        .await
        .unwrap()
        .into_inner();
    let mut out = Vec::new();
    while out.len() < count {
        out.push(acks.message().await.unwrap().expect("an ack per chunk"));
    }
    out
}

fn request(table: &str, bytes: Vec<u8>) -> pb::InsertRequest {
    pb::InsertRequest {
        table: table.into(),
        chunk: bytes,
    }
}

#[test]
fn grpc_insert_acks_stored_then_duplicate_for_the_same_sequence_and_health_serves() {
    let dir = tempfile::tempdir().unwrap();
    let runtime = runtime();
    let server = start(
        &runtime,
        config(dir.path(), "grpc_insert_acks", free_table()),
    );
    let address = server.grpc_address();
    runtime.block_on(async {
        let bytes = chunk(7, 0).encode();
        let acks = insert_all(
            address,
            vec![
                request("train", bytes.clone()),
                request("train", bytes),
                request("train", chunk(7, 1).encode()),
            ],
        )
        .await;
        let outcomes: Vec<_> = acks
            .iter()
            .map(|a| {
                (
                    a.actor_id,
                    a.sequence,
                    Outcome::try_from(a.outcome).unwrap(),
                )
            })
            .collect();
        assert_eq!(
            outcomes,
            [
                (7, 0, Outcome::Stored),
                (7, 0, Outcome::Duplicate),
                (7, 1, Outcome::Stored)
            ]
        );
        let (stats, _) = table_stats(address).await;
        assert_eq!((stats.chunks, stats.steps), (2, 2 * STEPS as u64));
        assert_eq!((stats.duplicates, stats.log_records), (1, 2));
        assert_eq!(last_sequence(address, 7).await, Some(1));
        assert_eq!(last_sequence(address, 8).await, None);

        let mut health = pb::health_client::HealthClient::connect(format!("http://{address}"))
            .await
            .unwrap();
        let reply = health
            .check(pb::HealthCheckRequest {})
            .await
            .unwrap()
            .into_inner();
        assert_eq!(
            (reply.status, reply.component.as_str()),
            (pb::health_check_response::Status::Serving as i32, "replay")
        );
    });
    stop(&runtime, server);
}

/// Issue 15: a forged `sequence = u64::MAX` under a real actor's id used to make every later
/// chunk of that actor a DUPLICATE (after its `LastSequence + 1` wrapped to 0). Now a number
/// that jumps, goes back (more than 1024 below the highest, never stored) or would wrap is
/// refused by name, a re-sent chunk may fill a gap just below the highest, and the real actor
/// goes on.
#[test]
fn forged_sequence_numbers_that_jump_go_back_or_wrap_are_refused_and_the_real_actor_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let runtime = runtime();
    let server = start(&runtime, config(dir.path(), "grpc_sequences", free_table()));
    let address = server.grpc_address();
    runtime.block_on(async {
        let outcomes = |acks: Vec<pb::InsertAck>| -> Vec<(u64, Outcome, String)> {
            acks.into_iter()
                .map(|a| (a.sequence, Outcome::try_from(a.outcome).unwrap(), a.error))
                .collect()
        };
        // The forger goes first, before actor 7 has stored anything.
        let forged = outcomes(
            insert_all(address, vec![request("train", chunk(7, u64::MAX).encode())]).await,
        );
        assert_eq!(forged[0].1, Outcome::Rejected, "{forged:?}");
        assert!(
            forged[0].2.contains("first sequence number"),
            "{}",
            forged[0].2
        );
        assert_eq!(
            last_sequence(address, 7).await,
            None,
            "nothing stored for actor 7"
        );

        let acks = outcomes(
            insert_all(
                address,
                vec![
                    request("train", chunk(7, 0).encode()),
                    request("train", chunk(7, 1).encode()),
                    request("train", chunk(7, u64::MAX).encode()),
                    request("train", chunk(7, 1 + 1025).encode()),
                    request("train", chunk(7, 3).encode()),
                    // A re-sent chunk fills the gap it left (lost in flight, or refused).
                    request("train", chunk(7, 2).encode()),
                    request("train", chunk(7, 3 + 1024).encode()),
                    request("train", chunk(7, 3 + 2048).encode()),
                    // Never stored, and more than 1024 below the highest: going backwards.
                    request("train", chunk(7, 1026).encode()),
                ],
            )
            .await,
        );
        let kinds: Vec<_> = acks.iter().map(|(s, o, _)| (*s, *o)).collect();
        assert_eq!(
            kinds,
            [
                (0, Outcome::Stored),
                (1, Outcome::Stored),
                (u64::MAX, Outcome::Rejected),
                (1026, Outcome::Rejected),
                (3, Outcome::Stored),
                (2, Outcome::Stored),
                (1027, Outcome::Stored),
                (2051, Outcome::Stored),
                (1026, Outcome::Rejected),
            ],
            "{acks:?}"
        );
        assert!(
            acks[2].2.contains("jumps more than 1024 past") && acks[2].2.contains("actor 7"),
            "{}",
            acks[2].2
        );
        assert!(
            acks[8].2.contains("more than 1024 below") && acks[8].2.contains("must increase"),
            "{}",
            acks[8].2
        );
        assert_eq!(last_sequence(address, 7).await, Some(2051));
        let (stats, _) = table_stats(address).await;
        assert_eq!(stats.rejected["sequence"], 4);
        assert_eq!(
            (stats.chunks, stats.log_records),
            (6, 6),
            "refused chunks change nothing"
        );
        // The real actor continues after what replay holds.
        let next =
            outcomes(insert_all(address, vec![request("train", chunk(7, 2052).encode())]).await);
        assert_eq!(next[0].1, Outcome::Stored);
    });
    stop(&runtime, server);
}

#[test]
fn grpc_bad_crc_wrong_shape_and_unknown_table_are_rejected_by_name_counted_and_change_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let runtime = runtime();
    let server = start(
        &runtime,
        config(dir.path(), "grpc_rejections", free_table()),
    );
    let address = server.grpc_address();
    runtime.block_on(async {
        insert_all(
            address,
            vec![
                request("train", chunk(7, 0).encode()),
                request("train", chunk(7, 1).encode()),
            ],
        )
        .await;
        let (before, unknown_before) = table_stats(address).await;

        let mut corrupt = chunk(7, 2).encode();
        corrupt[1000] ^= 0x01;
        let acks = insert_all(
            address,
            vec![
                request("train", corrupt),
                request(
                    "train",
                    chunk_shaped(7, 2, STEPS, PROPRIO + 1, ACTION).encode(),
                ),
                request("trian", chunk(7, 2).encode()),
                request("train", b"not a chunk".to_vec()),
                // The stream still works after rejections.
                request("train", chunk(7, 2).encode()),
            ],
        )
        .await;
        let rejected = |ack: &pb::InsertAck| {
            assert_eq!(
                Outcome::try_from(ack.outcome).unwrap(),
                Outcome::Rejected,
                "{ack:?}"
            );
            ack.error.clone()
        };
        let crc = rejected(&acks[0]);
        assert!(crc.contains("chunk CRC32C mismatch"), "{crc}");
        assert_eq!(
            (acks[0].actor_id, acks[0].sequence),
            (7, 2),
            "the ack names the chunk"
        );
        let shape = rejected(&acks[1]);
        assert!(
            shape.contains("proprio_size 4") && shape.contains("holds proprio_size 3"),
            "{shape}"
        );
        assert_eq!(
            rejected(&acks[2]),
            "unknown table 'trian'; known tables: train"
        );
        let garbage = rejected(&acks[3]);
        assert!(
            garbage.contains("truncated") || garbage.contains("bad magic"),
            "{garbage}"
        );
        assert_eq!(Outcome::try_from(acks[4].outcome).unwrap(), Outcome::Stored);

        let (after, unknown_after) = table_stats(address).await;
        assert_eq!(unknown_after, unknown_before + 1);
        assert_eq!(
            after.rejected["malformed"],
            before.rejected["malformed"] + 2
        );
        assert_eq!(
            after.rejected["wrong_shape"],
            before.rejected["wrong_shape"] + 1
        );
        assert_eq!(
            (after.chunks, after.log_records),
            (before.chunks + 1, before.log_records + 1),
            "only the valid chunk was stored and logged"
        );
        assert_eq!(last_sequence(address, 7).await, Some(2));
    });
    stop(&runtime, server);
}

#[test]
fn grpc_sample_returns_batches_of_the_asked_shape_and_waits_for_the_rate_limiter() {
    let dir = tempfile::tempdir().unwrap();
    let runtime = runtime();
    // 1 sampled step per inserted step, tolerance of one 2 x 4 batch: 16 inserted steps pay
    // for exactly two batches.
    let table = TableConfig {
        samples_per_insert: 1.0,
        min_size: 8,
        tolerance: 8.0,
        ..free_table()
    };
    let server = start(&runtime, config(dir.path(), "grpc_sample", table));
    let address = server.grpc_address();
    let insert = |sequences: std::ops::Range<u64>| {
        runtime.block_on(insert_all(
            address,
            sequences
                .map(|s| request("train", chunk(3, s).encode()))
                .collect(),
        ))
    };
    insert(0..2);

    let mut source =
        GrpcBatchSource::connect(&address.to_string(), SourceOptions::new("train")).unwrap();
    for _ in 0..2 {
        let batch = source.next_batch(Duration::from_secs(30)).unwrap();
        assert_eq!(
            (batch.b, batch.t),
            (2, 4),
            "the table's batch_size x seq_len"
        );
        assert_eq!((batch.proprio_size, batch.action_size), (PROPRIO, ACTION));
        assert_eq!(batch.image.len(), 2 * 4 * 64 * 64 * 3);
        for row in batch.reward.chunks(4) {
            assert!(
                row.windows(2).all(|w| w[1] == w[0] + 1.0),
                "consecutive steps: {row:?}"
            );
        }
    }
    // The third batch waits: the learner is at the ratio's limit until actors insert more.
    eventually("the third sample waits on the rate limiter", || {
        runtime
            .block_on(table_stats(address))
            .0
            .samples_rate_limited
            >= 1
    });
    assert_eq!(runtime.block_on(table_stats(address)).0.sampled_batches, 2);
    assert!(matches!(
        source.next_batch(Duration::from_millis(200)),
        Err(SourceError::Timeout { .. })
    ));
    insert(2..3);
    let batch = source.next_batch(Duration::from_secs(30)).unwrap();
    assert_eq!((batch.b, batch.t), (2, 4));
    assert_eq!(runtime.block_on(table_stats(address)).0.sampled_batches, 3);
    drop(source);

    // An explicit shape, and one the rate limiter could never serve.
    let mut shaped = GrpcBatchSource::connect(
        &address.to_string(),
        SourceOptions::new("train").shape(1, 8),
    )
    .unwrap();
    // Budget for three batches: the dropped source's stream may still take one before the
    // server notices it hung up.
    insert(3..6);
    let batch = shaped.next_batch(Duration::from_secs(30)).unwrap();
    assert_eq!((batch.b, batch.t), (1, 8));
    let mut too_big = GrpcBatchSource::connect(
        &address.to_string(),
        SourceOptions::new("train").shape(4, 8),
    )
    .unwrap();
    let err = too_big.next_batch(Duration::from_secs(30)).unwrap_err();
    assert!(err.to_string().contains("can never fit"), "{err}");
    let mut unknown =
        GrpcBatchSource::connect(&address.to_string(), SourceOptions::new("eval")).unwrap();
    let err = unknown.next_batch(Duration::from_secs(30)).unwrap_err();
    assert!(err.to_string().contains("unknown table 'eval'"), "{err}");
    drop((shaped, too_big, unknown));

    // A stream asked for two batches ends after two.
    insert(6..9);
    let received = runtime.block_on(async {
        let mut stream = grpc_client(address)
            .await
            .sample(pb::SampleRequest {
                table: "train".into(),
                batch_size: 0,
                seq_len: 0,
                max_batches: 2,
            })
            .await
            .unwrap()
            .into_inner();
        let mut sizes = Vec::new();
        while let Some(message) = stream.message().await.unwrap() {
            let batch = hrl_replay::decode_batch(&message.batch).unwrap();
            sizes.push((batch.b, batch.t));
        }
        sizes
    });
    assert_eq!(received, [(2, 4), (2, 4)]);
    stop(&runtime, server);
}

/// An actor killed mid-stream (`kill -9`): the chunks replay read ahead, and the one waiting
/// for the rate limiter, are dropped unstored once the connection is gone, even after the
/// limiter opens; so a restarted actor that continues after `LastSequence` never meets a chunk
/// of its dead stream landing later.
#[test]
fn chunks_of_a_hung_up_insert_stream_are_abandoned_not_stored_later() {
    let dir = tempfile::tempdir().unwrap();
    let runtime = runtime();
    // One chunk fills min_size; then two more are admitted and the fourth waits for samples.
    let table = TableConfig {
        samples_per_insert: 1.0,
        min_size: STEPS as u64,
        tolerance: STEPS as f64,
        ..free_table()
    };
    let server = start(&runtime, config(dir.path(), "grpc_hung_up", table));
    let address = server.grpc_address();
    let abandoned = || runtime.block_on(table_stats(address)).0.rejected["abandoned"];
    assert_eq!(abandoned(), 0);

    // The "actor": its own runtime, so dropping it closes the socket like a killed process.
    let actor = runtime_with_one_thread();
    let (sender, receiver) = mpsc::channel(16);
    for s in 0..8 {
        actor
            .block_on(sender.send(request("train", chunk(3, s).encode())))
            .unwrap();
    }
    let mut acks = actor.block_on(async {
        grpc_client(address)
            .await
            .insert(ReceiverStream::new(receiver))
            .await
            .unwrap()
            .into_inner()
    });
    for s in 0..3 {
        let ack = actor.block_on(acks.message()).unwrap().unwrap();
        assert_eq!((ack.sequence, ack.outcome), (s, Outcome::Stored as i32));
    }
    eventually("the fourth chunk waits for the rate limiter", || {
        runtime.block_on(table_stats(address)).0.rejected["rate_limited"] >= 1
    });
    // The request stream ends cleanly first (as when the killed process's socket flushed its
    // END_STREAM), then the connection goes: replay must still see that nobody waits for acks.
    drop(sender);
    std::thread::sleep(Duration::from_millis(300));
    drop(acks);
    drop(actor);
    eventually(
        "replay notices the hang-up and drops the waiting chunk",
        || abandoned() >= 1,
    );

    // The learner samples: the limiter would admit the waiting chunks now.
    let mut source =
        GrpcBatchSource::connect(&address.to_string(), SourceOptions::new("train")).unwrap();
    for _ in 0..3 {
        source.next_batch(Duration::from_secs(30)).unwrap();
    }
    drop(source);
    let (stats, _) = runtime.block_on(table_stats(address));
    assert_eq!(stats.chunks, 3, "{stats:?}");
    let dropped = stats.rejected["abandoned"];
    assert!(
        (1..=5).contains(&dropped),
        "the waiting one and at most the 4 read ahead: {stats:?}"
    );
    assert_eq!(runtime.block_on(last_sequence(address, 3)), Some(2));

    // The restarted actor continues at sequence 3 with new data, and it is stored.
    let acks = runtime.block_on(insert_all(
        address,
        vec![request("train", chunk(3, 3).encode())],
    ));
    assert_eq!(
        (acks[0].sequence, acks[0].outcome),
        (3, Outcome::Stored as i32)
    );
    let (stats, _) = runtime.block_on(table_stats(address));
    assert_eq!((stats.chunks, stats.duplicates), (4, 0), "{stats:?}");
    assert_eq!(
        stats.rejected["abandoned"], dropped,
        "nothing else abandoned"
    );
    stop(&runtime, server);
}

fn runtime_with_one_thread() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .unwrap()
}

#[test]
fn grpc_sink_buffers_while_replay_is_down_and_delivers_without_duplicates_after_restart() {
    let dir = tempfile::tempdir().unwrap();
    let runtime = runtime();
    let mut service = config(dir.path(), "grpc_sink_restart", free_table());
    let server = start(&runtime, service.clone());
    let address = server.grpc_address();
    let options = SinkOptions {
        reconnect_min: Duration::from_millis(20),
        reconnect_max: Duration::from_millis(200),
        ..SinkOptions::default()
    };
    let mut sink = GrpcChunkSink::connect(&address.to_string(), options).unwrap();
    for s in 0..5 {
        sink.send("train", chunk(11, s).encode()).unwrap();
    }
    sink.flush(Duration::from_secs(30)).unwrap();
    assert_eq!(sink.stats().stored, 5);

    stop(&runtime, server);
    for s in 5..10 {
        sink.send("train", chunk(11, s).encode()).unwrap();
    }
    let err = sink.flush(Duration::from_millis(300)).unwrap_err();
    assert!(
        matches!(err, SinkError::FlushTimeout { unacked: 5, .. }),
        "replay is down, so the five stay buffered: {err}"
    );

    service.server.grpc_listen = address.to_string(); // same port, same log directory
    let server = start(&runtime, service);
    sink.flush(Duration::from_secs(30)).unwrap();
    let stats = sink.stats();
    assert_eq!(stats.acknowledged(), 10);
    assert_eq!((stats.unacked, stats.rejected), (0, 0));
    assert!(stats.disconnects >= 1, "{stats:?}");
    let (table, _) = runtime.block_on(table_stats(address));
    assert_eq!(
        (table.chunks, table.recovered_chunks, table.inserted_chunks),
        (10, 5, 5),
        "each sequence stored exactly once across the restart"
    );
    assert_eq!(runtime.block_on(last_sequence(address, 11)), Some(9));
    assert_eq!(
        sink.last_sequence("train", 11, Duration::from_secs(5))
            .unwrap(),
        Some(9)
    );
    assert!(matches!(
        sink.last_sequence("nope", 11, Duration::from_secs(5)),
        Err(SinkError::Refused(_))
    ));
    drop(sink);
    stop(&runtime, server);
}

#[test]
fn grpc_sink_reports_rejections_and_does_not_retry_them() {
    let dir = tempfile::tempdir().unwrap();
    let runtime = runtime();
    let server = start(
        &runtime,
        config(dir.path(), "grpc_sink_reject", free_table()),
    );
    let mut sink =
        GrpcChunkSink::connect(&server.grpc_address().to_string(), SinkOptions::default()).unwrap();
    let mut corrupt = chunk(5, 0).encode();
    corrupt[2000] ^= 0x80;
    sink.send("train", corrupt).unwrap();
    sink.send("train", chunk(5, 1).encode()).unwrap();
    assert!(matches!(
        sink.send("train", vec![1, 2, 3]),
        Err(SinkError::NotAChunk { len: 3 })
    ));
    sink.flush(Duration::from_secs(30)).unwrap();
    let rejections = sink.take_rejections();
    assert_eq!(rejections.len(), 1);
    assert_eq!((rejections[0].actor_id, rejections[0].sequence), (5, 0));
    assert!(
        rejections[0].reason.contains("CRC32C mismatch"),
        "{}",
        rejections[0].reason
    );
    let stats = sink.stats();
    assert_eq!((stats.stored, stats.rejected, stats.resent), (1, 1, 0));
    drop(sink);
    stop(&runtime, server);
}

#[test]
fn episodes_reports_finished_episodes_with_their_returns_and_again_after_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let runtime = runtime();
    let mut service = config(dir.path(), "grpc_episodes", free_table());
    let server = start(&runtime, service.clone());
    let address = server.grpc_address();
    // Actor 5: episode 1 is steps 0-15 (rewards 1..=15 after its first step), episode 2
    // starts at step 16 and ends at step 19 (rewards 17, 18, 19); a third is in progress.
    let mut second = chunk(5, 1);
    second.is_last[7] = 1;
    let mut third = chunk(5, 2);
    third.is_first[0] = 1;
    third.is_last[3] = 1;
    third.is_first[4] = 1;
    third.task.params.insert("v_target".into(), 3.5);
    let requests = [chunk(5, 0), second, third]
        .iter()
        .map(|c| request("train", c.encode()))
        .collect();
    let acks = runtime.block_on(insert_all(address, requests));
    assert!(acks
        .iter()
        .all(|a| Outcome::try_from(a.outcome) == Ok(Outcome::Stored)));
    let episodes = |after: u64, table: &str| {
        runtime.block_on(async {
            grpc_client(address)
                .await
                .episodes(pb::EpisodesRequest {
                    table: table.into(),
                    after,
                    limit: 0,
                })
                .await
        })
    };
    let check = |reply: pb::EpisodesResponse| {
        assert_eq!((reply.finished, reply.env_steps, reply.dropped), (2, 24, 0));
        let got: Vec<_> = reply
            .episodes
            .iter()
            .map(|e| {
                (
                    e.index,
                    e.actor_id,
                    e.score,
                    e.length,
                    e.env_steps,
                    e.params["v_target"],
                )
            })
            .collect();
        assert_eq!(got, [(1, 5, 120.0, 15, 16, 2.0), (2, 5, 54.0, 3, 20, 3.5)]);
        assert!(reply.episodes.iter().all(|e| e.task == "walker_speed"));
    };
    check(episodes(0, "train").unwrap().into_inner());
    let newer = episodes(1, "train").unwrap().into_inner();
    assert_eq!(newer.episodes.len(), 1);
    assert_eq!(newer.episodes[0].index, 2);
    let e = episodes(0, "nope").unwrap_err();
    assert_eq!(e.code(), tonic::Code::NotFound, "{e}");

    // A restarted replay reads its log back through the same path: the same episodes.
    stop(&runtime, server);
    service.server.grpc_listen = address.to_string();
    let server = start(&runtime, service);
    check(episodes(0, "train").unwrap().into_inner());
    stop(&runtime, server);
}
