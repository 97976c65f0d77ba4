//! The iceoryx2 front end: chunks and acks, rejections, last sequence, batches, and the
//! remote and local paths landing in one table.

mod common;

use std::time::Duration;

use common::*;
use hrl_replay::{
    BatchSource, ChunkSink, GrpcChunkSink, ShmBatchSource, ShmChunkSink, SinkOptions, SourceError,
    SourceOptions, TableConfig,
};

#[test]
fn shm_and_grpc_senders_land_in_the_same_table() {
    let dir = tempfile::tempdir().unwrap();
    let runtime = runtime();
    let service = config(dir.path(), "shm_and_grpc", free_table());
    let prefix = service.server.shm_prefix.clone();
    let server = start(&runtime, service);
    let address = server.grpc_address();

    let mut local = ShmChunkSink::new(&prefix, SinkOptions::default()).unwrap();
    let mut remote = GrpcChunkSink::connect(&address.to_string(), SinkOptions::default()).unwrap();
    for s in 0..6 {
        local.send("train", chunk(1, s).encode()).unwrap();
        remote.send("train", chunk(2, s).encode()).unwrap();
    }
    local.flush(Duration::from_secs(30)).unwrap();
    remote.flush(Duration::from_secs(30)).unwrap();
    assert_eq!((local.stats().stored, remote.stats().stored), (6, 6));
    assert!(local.stats().connected);

    let (table, _) = runtime.block_on(table_stats(address));
    assert_eq!((table.chunks, table.steps), (12, 12 * STEPS as u64));
    assert_eq!(
        runtime.block_on(last_sequence(address, 1)),
        Some(5),
        "the shm actor"
    );
    assert_eq!(
        runtime.block_on(last_sequence(address, 2)),
        Some(5),
        "the gRPC actor"
    );
    assert_eq!(
        local
            .last_sequence("train", 1, Duration::from_secs(5))
            .unwrap(),
        Some(5),
        "last sequence over shm sees both paths' table"
    );
    assert_eq!(
        local
            .last_sequence("train", 2, Duration::from_secs(5))
            .unwrap(),
        Some(5)
    );
    assert_eq!(
        local
            .last_sequence("train", 3, Duration::from_secs(5))
            .unwrap(),
        None
    );

    // Re-sending over shm what is stored is acknowledged as a duplicate and stores nothing.
    local.send("train", chunk(2, 0).encode()).unwrap();
    local.flush(Duration::from_secs(30)).unwrap();
    assert_eq!(local.stats().duplicates, 1);
    assert_eq!(runtime.block_on(table_stats(address)).0.chunks, 12);
    drop((local, remote));
    stop(&runtime, server);
}

#[test]
fn shm_rejections_name_the_problem_and_change_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let runtime = runtime();
    let service = config(dir.path(), "shm_rejections", free_table());
    let prefix = service.server.shm_prefix.clone();
    let server = start(&runtime, service);
    let address = server.grpc_address();

    let mut sink = ShmChunkSink::new(&prefix, SinkOptions::default()).unwrap();
    sink.send("train", chunk(4, 0).encode()).unwrap();
    let mut corrupt = chunk(4, 1).encode();
    corrupt[3000] ^= 0x02;
    sink.send("train", corrupt).unwrap();
    sink.send(
        "train",
        chunk_shaped(4, 1, STEPS, PROPRIO, ACTION + 1).encode(),
    )
    .unwrap();
    sink.flush(Duration::from_secs(30)).unwrap();

    let rejections = sink.take_rejections();
    assert_eq!(rejections.len(), 2, "{rejections:?}");
    assert!(
        rejections[0].reason.contains("chunk CRC32C mismatch"),
        "{}",
        rejections[0].reason
    );
    assert!(
        rejections[1].reason.contains("action_size 3"),
        "{}",
        rejections[1].reason
    );
    assert_eq!((rejections[1].actor_id, rejections[1].sequence), (4, 1));
    let (table, _) = runtime.block_on(table_stats(address));
    assert_eq!((table.chunks, table.log_records), (1, 1));
    assert_eq!(
        (table.rejected["malformed"], table.rejected["wrong_shape"]),
        (1, 1)
    );

    // A table replay does not serve over shm: the sink cannot connect and says why.
    let err = sink
        .last_sequence("eval", 4, Duration::from_millis(300))
        .unwrap_err();
    assert!(err.to_string().contains("a table 'eval'"), "{err}");
    drop(sink);
    stop(&runtime, server);
}

#[test]
fn shm_batch_source_gets_batches_of_the_table_shape_as_the_rate_limiter_allows() {
    let dir = tempfile::tempdir().unwrap();
    let runtime = runtime();
    let table = TableConfig {
        samples_per_insert: 1.0,
        min_size: 8,
        tolerance: 8.0,
        ..free_table()
    };
    let service = config(dir.path(), "shm_batches", table);
    let prefix = service.server.shm_prefix.clone();
    let server = start(&runtime, service);
    let address = server.grpc_address();

    let mut sink = ShmChunkSink::new(&prefix, SinkOptions::default()).unwrap();
    for s in 0..2 {
        sink.send("train", chunk(9, s).encode()).unwrap();
    }
    sink.flush(Duration::from_secs(30)).unwrap();

    let mut source = ShmBatchSource::new(&prefix, SourceOptions::new("train")).unwrap();
    for _ in 0..2 {
        let batch = source.next_batch(Duration::from_secs(30)).unwrap();
        assert_eq!((batch.b, batch.t, batch.proprio_size), (2, 4, PROPRIO));
        for row in batch.reward.chunks(4) {
            assert!(row.windows(2).all(|w| w[1] == w[0] + 1.0), "{row:?}");
        }
    }
    eventually("the third sample waits on the rate limiter", || {
        runtime
            .block_on(table_stats(address))
            .0
            .samples_rate_limited
            >= 1
    });
    assert!(matches!(
        source.next_batch(Duration::from_millis(300)),
        Err(SourceError::Timeout { .. })
    ));
    assert_eq!(runtime.block_on(table_stats(address)).0.sampled_batches, 2);
    sink.send("train", chunk(9, 2).encode()).unwrap();
    sink.flush(Duration::from_secs(30)).unwrap();
    let batch = source.next_batch(Duration::from_secs(30)).unwrap();
    assert_eq!((batch.b, batch.t), (2, 4));

    let mut shaped = ShmBatchSource::new(&prefix, SourceOptions::new("train").shape(4, 8)).unwrap();
    let err = shaped.next_batch(Duration::from_secs(30)).unwrap_err();
    assert!(err.to_string().contains("can never fit"), "{err}");
    drop((sink, source, shaped));
    stop(&runtime, server);
}

#[test]
fn shm_sink_resends_after_replay_restarts_and_nothing_is_stored_twice() {
    let dir = tempfile::tempdir().unwrap();
    let runtime = runtime();
    let service = config(dir.path(), "shm_restart", free_table());
    let prefix = service.server.shm_prefix.clone();
    let server = start(&runtime, service.clone());
    let options = SinkOptions {
        reconnect_min: Duration::from_millis(20),
        reconnect_max: Duration::from_millis(200),
        ..SinkOptions::default()
    };
    let mut sink = ShmChunkSink::new(&prefix, options).unwrap();
    for s in 0..4 {
        sink.send("train", chunk(6, s).encode()).unwrap();
    }
    sink.flush(Duration::from_secs(30)).unwrap();
    stop(&runtime, server);

    for s in 4..8 {
        sink.send("train", chunk(6, s).encode()).unwrap();
    }
    assert!(
        sink.flush(Duration::from_millis(300)).is_err(),
        "replay is down"
    );
    let mut service = service;
    service.server.grpc_listen = "127.0.0.1:0".into();
    let server = start(&runtime, service);
    sink.flush(Duration::from_secs(30)).unwrap();
    assert_eq!(sink.stats().acknowledged(), 8);
    let (table, _) = runtime.block_on(table_stats(server.grpc_address()));
    assert_eq!((table.chunks, table.recovered_chunks), (8, 4));
    drop(sink);
    stop(&runtime, server);
}
