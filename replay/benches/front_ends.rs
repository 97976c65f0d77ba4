//! Front-end benchmark: what the gRPC and the iceoryx2 paths cost against calling `Replay`
//! in-process, measured in the same run.
//!
//! - insert: N ant-sized chunks (64 steps, proprio 153, action 8, ~830 kB) through
//!   `GrpcChunkSink` (loopback TCP) and `ShmChunkSink` (iceoryx2), each until every chunk is
//!   acknowledged (in the durable log, fsync `lossy_os_writeback`), against `Replay::insert` of the same
//!   bytes. Server and client share this process (the shm path still crosses shared memory,
//!   the gRPC path a real socket).
//! - sample: 16 x 64 batches (~13 MB) through `GrpcBatchSource` and `ShmBatchSource`
//!   (prefetch 1) against `Table::sample` in-process; time per `next_batch` in steady state,
//!   which overlaps one request in flight with the copy out of the previous one.
//!
//! Run: `cargo bench -p hrl-replay --bench front_ends`.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

use hrl_replay::{
    BatchSource, Chunk, ChunkSink, FsyncPolicy, GrpcBatchSource, GrpcChunkSink, Replay,
    ReplayServer, ServerConfig, ServiceConfig, ShmBatchSource, ShmChunkSink, SinkOptions,
    SourceOptions, TableConfig, Task, IMAGE_BYTES,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const STEPS: usize = 64;
const PROPRIO: usize = 153;
const ACTION: usize = 8;
const CHUNKS: u64 = 128;
const BATCH: usize = 16;
const SEQ_LEN: usize = 64;
const BATCHES: usize = 60;

fn chunk(sequence: u64, rng: &mut ChaCha8Rng) -> Chunk {
    let mut is_first = vec![0u8; STEPS];
    is_first[0] = (sequence == 0) as u8;
    Chunk {
        actor_id: 1,
        env_index: 0,
        sequence,
        first_env_step: sequence * STEPS as u64,
        task: Task {
            name: "ant_box5".into(),
            params: BTreeMap::new(),
        },
        proprio_size: PROPRIO,
        action_size: ACTION,
        image: (0..STEPS * IMAGE_BYTES).map(|_| rng.gen()).collect(),
        proprio: (0..STEPS * PROPRIO)
            .map(|_| rng.gen_range(-3.0..3.0))
            .collect(),
        action: (0..STEPS * ACTION)
            .map(|_| rng.gen_range(-1.0..1.0))
            .collect(),
        reward: (0..STEPS).map(|_| rng.gen_range(-1.0..0.0)).collect(),
        is_first,
        is_last: vec![0; STEPS],
        is_terminal: vec![0; STEPS],
        episode_id: vec![0; STEPS],
        policy_version: vec![0; STEPS],
    }
}

fn service_config(dir: &Path, prefix: &str) -> ServiceConfig {
    service_config_with(dir, prefix, FsyncPolicy::LossyOsWriteback)
}

fn service_config_with(dir: &Path, prefix: &str, fsync: FsyncPolicy) -> ServiceConfig {
    let mut config = ServiceConfig::default();
    config.replay.log.dir = dir.to_path_buf();
    config.replay.log.fsync = fsync;
    config.replay.log.segment_bytes = 64 << 20;
    config.replay.tables = BTreeMap::from([(
        "train".to_string(),
        TableConfig {
            max_steps: 64 * STEPS as u64,
            samples_per_insert: 1.0,
            min_size: 0,
            tolerance: 1e15, // mechanics, not the limiter's waits
            seq_len: SEQ_LEN,
            batch_size: BATCH,
            proprio_size: Some(PROPRIO),
            action_size: Some(ACTION),
        },
    )]);
    config.server = ServerConfig {
        grpc_listen: "127.0.0.1:0".into(),
        shm_prefix: format!("hrl-bench/{}/{prefix}", std::process::id()),
        // The credential check runs once per call (one HMAC per Insert stream), not per chunk.
        authenticate: false,
        ..ServerConfig::default()
    };
    config
}

struct Rate {
    seconds: f64,
    bytes: usize,
    chunks: u64,
}

impl Rate {
    fn mb_per_s(&self) -> f64 {
        self.bytes as f64 / 1e6 / self.seconds
    }
    fn chunks_per_s(&self) -> f64 {
        self.chunks as f64 / self.seconds
    }
}

fn insert_in_process(encoded: &[Vec<u8>]) -> Rate {
    let dir = tempfile::tempdir().unwrap();
    let replay = Replay::open(service_config(dir.path(), "baseline").replay).unwrap();
    let started = Instant::now();
    for bytes in encoded {
        replay.insert("train", bytes).unwrap();
    }
    Rate {
        seconds: started.elapsed().as_secs_f64(),
        bytes: encoded.iter().map(Vec::len).sum(),
        chunks: encoded.len() as u64,
    }
}

/// Starts a server, makes a sink for it, sends every chunk and waits for every ack.
fn insert_through(
    runtime: &tokio::runtime::Runtime,
    encoded: &[Vec<u8>],
    name: &str,
    sink: impl Fn(&ReplayServer, &ServiceConfig) -> Box<dyn ChunkSink>,
) -> Rate {
    insert_through_with(runtime, encoded, name, FsyncPolicy::LossyOsWriteback, sink)
}

/// [`insert_through`] with the log's fsync policy `fsync`.
fn insert_through_with(
    runtime: &tokio::runtime::Runtime,
    encoded: &[Vec<u8>],
    name: &str,
    fsync: FsyncPolicy,
    sink: impl Fn(&ReplayServer, &ServiceConfig) -> Box<dyn ChunkSink>,
) -> Rate {
    let dir = tempfile::tempdir().unwrap();
    let config = service_config_with(dir.path(), name, fsync);
    let server = runtime
        .block_on(ReplayServer::start(config.clone()))
        .unwrap();
    let mut sink = sink(&server, &config);
    let copies: Vec<Vec<u8>> = encoded.to_vec();
    let started = Instant::now();
    for bytes in copies {
        sink.send("train", bytes).unwrap();
    }
    sink.flush(Duration::from_secs(120)).unwrap();
    let seconds = started.elapsed().as_secs_f64();
    assert_eq!(sink.stats().stored, encoded.len() as u64);
    drop(sink);
    runtime.block_on(server.shutdown()).unwrap();
    Rate {
        seconds,
        bytes: encoded.iter().map(Vec::len).sum(),
        chunks: encoded.len() as u64,
    }
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn report_latency(name: &str, mut millis: Vec<f64>, baseline_p50: f64) {
    millis.sort_by(f64::total_cmp);
    let p50 = percentile(&millis, 0.5);
    println!(
        "  {name:<28} p50 {p50:7.2} ms  p99 {:7.2} ms  | p50 ratio to in-process {:5.2}",
        percentile(&millis, 0.99),
        p50 / baseline_p50
    );
}

fn main() {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let encoded: Vec<Vec<u8>> = (0..CHUNKS).map(|s| chunk(s, &mut rng).encode()).collect();
    println!(
        "insert: {CHUNKS} chunks of {STEPS} steps, proprio {PROPRIO}, action {ACTION} ({} kB each), fsync lossy_os_writeback",
        encoded[0].len() / 1000
    );
    let baseline = insert_in_process(&encoded);
    let grpc = insert_through(&runtime, &encoded, "insert-grpc", |server, _| {
        Box::new(
            GrpcChunkSink::connect(&server.grpc_address().to_string(), SinkOptions::default())
                .unwrap(),
        )
    });
    let shm = insert_through(&runtime, &encoded, "insert-shm", |_, config| {
        Box::new(ShmChunkSink::new(&config.server.shm_prefix, SinkOptions::default()).unwrap())
    });
    for (name, rate) in [
        ("Replay::insert (in-process)", &baseline),
        ("GrpcChunkSink (loopback)", &grpc),
        ("ShmChunkSink (iceoryx2)", &shm),
    ] {
        println!(
            "  {name:<28} {:7.0} MB/s  {:6.0} chunks/s  | ratio to in-process {:4.2}",
            rate.mb_per_s(),
            rate.chunks_per_s(),
            rate.mb_per_s() / baseline.mb_per_s()
        );
    }

    durable_against_old_default(&runtime);

    println!(
        "sample: {BATCHES} batches of {BATCH} x {SEQ_LEN} (prefetch 1), from 64 stored chunks"
    );
    let dir = tempfile::tempdir().unwrap();
    let config = service_config(dir.path(), "sample");
    let server = runtime
        .block_on(ReplayServer::start(config.clone()))
        .unwrap();
    for bytes in &encoded[..64] {
        server.replay().insert("train", bytes).unwrap();
    }
    let table = server.replay().table("train").unwrap();
    let mut sample_rng = ChaCha8Rng::seed_from_u64(1);
    let in_process: Vec<f64> = (0..BATCHES)
        .map(|_| {
            let started = Instant::now();
            let batch = table.sample(BATCH, SEQ_LEN, &mut sample_rng).unwrap();
            std::hint::black_box(batch);
            started.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    let mut sorted = in_process.clone();
    sorted.sort_by(f64::total_cmp);
    let baseline_p50 = percentile(&sorted, 0.5);
    report_latency("Table::sample (in-process)", in_process, baseline_p50);
    let options = || SourceOptions {
        prefetch: 1,
        ..SourceOptions::new("train")
    };
    let mut sources: Vec<(&str, Box<dyn BatchSource>)> = vec![
        (
            "GrpcBatchSource (loopback)",
            Box::new(
                GrpcBatchSource::connect(&server.grpc_address().to_string(), options()).unwrap(),
            ),
        ),
        (
            "ShmBatchSource (iceoryx2)",
            Box::new(ShmBatchSource::new(&config.server.shm_prefix, options()).unwrap()),
        ),
    ];
    for (name, source) in &mut sources {
        let mut batch = source.next_batch(Duration::from_secs(30)).unwrap(); // warm up
        let millis: Vec<f64> = (0..BATCHES)
            .map(|_| {
                let started = Instant::now();
                source
                    .next_batch_into(&mut batch, Duration::from_secs(30))
                    .unwrap();
                started.elapsed().as_secs_f64() * 1e3
            })
            .collect();
        assert_eq!(
            (batch.b, batch.t, batch.proprio_size),
            (BATCH, SEQ_LEN, PROPRIO)
        );
        report_latency(name, millis, baseline_p50);
    }
    drop(sources);
    runtime.block_on(server.shutdown()).unwrap();
}

/// Rounds of [`durable_against_old_default`] (runs of a second or so are noisy on 2 cores).
const DURABLE_ROUNDS: usize = 7;

/// One actor's sink, the durable default (`before_ack`) against the old default
/// (`lossy_every_n = 64`), same run: [`DURABLE_ROUNDS`] rounds of 256 chunks, the policies'
/// order alternating, medians.
/// Over gRPC a stored chunk's fsync wait overlaps the writing of the stream's next chunks
/// (the server acks in order from another task), so one actor's chunks share fsyncs; the shm
/// front end answers each request before it takes the next.
fn durable_against_old_default(runtime: &tokio::runtime::Runtime) {
    println!(
        "one actor, 256 chunks, fsync before_ack against lossy_every_n=64 (the old default), \
         {DURABLE_ROUNDS} rounds, medians:"
    );
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let encoded: Vec<Vec<u8>> = (0..256).map(|s| chunk(s, &mut rng).encode()).collect();
    let encoded = encoded.as_slice();
    let policies = [
        ("lossy_every_n=64", FsyncPolicy::LossyEveryN(64)),
        ("before_ack", FsyncPolicy::BeforeAck),
    ];
    let mut rates: BTreeMap<(&str, &str), Vec<f64>> = BTreeMap::new();
    for round in 0..DURABLE_ROUNDS {
        let mut order = policies;
        if round % 2 == 1 {
            order.reverse();
        }
        for (policy, fsync) in order {
            let grpc = insert_through_with(runtime, encoded, "durable-grpc", fsync, |server, _| {
                Box::new(
                    GrpcChunkSink::connect(
                        &server.grpc_address().to_string(),
                        SinkOptions::default(),
                    )
                    .unwrap(),
                )
            });
            let shm = insert_through_with(runtime, encoded, "durable-shm", fsync, |_, config| {
                Box::new(
                    ShmChunkSink::new(&config.server.shm_prefix, SinkOptions::default()).unwrap(),
                )
            });
            rates
                .entry((policy, "gRPC"))
                .or_default()
                .push(grpc.chunks_per_s());
            rates
                .entry((policy, "shm"))
                .or_default()
                .push(shm.chunks_per_s());
        }
    }
    let median = |v: &Vec<f64>| {
        let mut v = v.clone();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    for front in ["gRPC", "shm"] {
        let old = median(&rates[&("lossy_every_n=64", front)]);
        let durable = median(&rates[&("before_ack", front)]);
        println!(
            "  {front:<5} lossy_every_n=64 {old:6.0} chunks/s  before_ack {durable:6.0} chunks/s  | before_ack / old default {:4.2}",
            durable / old
        );
    }
}
