//! Replay core benchmark: insert throughput into a table with its log on disk, and batch
//! sample latency, each printed next to a baseline measured in the same run.
//!
//! - insert: `Replay::insert` (decode + validate + dedupe + log append + store, and under
//!   `before_ack` the group-commit fsync) of 64-step chunks from 1 and from 4 inserting
//!   threads (one actor id each, as actors are), for the three fsync policies, run
//!   interleaved for `ROUNDS` rounds: the durable default `before_ack` against the old
//!   default `lossy_every_n = 64` in the same run, and each against appending the same bytes
//!   to a plain file with one thread.
//! - sample: 16 x 64 batches from 8192 stored steps, `sample` (fresh batch) and `sample_into`
//!   (reused batch); baseline: one `copy_from_slice` of the same number of bytes into a
//!   reused buffer.
//!
//! Run: `cargo bench -p hrl-replay --bench replay_core`.

use std::collections::BTreeMap;
use std::fs::File;
use std::hint::black_box;
use std::io::Write;
use std::time::{Duration, Instant};

use hrl_replay::{
    Chunk, FsyncPolicy, LogError, LogOptions, Replay, ReplayConfig, SegmentLog, TableConfig, Task,
    IMAGE_BYTES,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const STEPS: usize = 64;
const PROPRIO: usize = 24;
const ACTION: usize = 6;
const INSERT_CHUNKS: u64 = 192;
const STORED_CHUNKS: u64 = 128;
const BATCH: usize = 16;
const SEQ_LEN: usize = 64;
const SAMPLES: usize = 300;
const ROUNDS: usize = 3;

fn chunk(actor_id: u64, sequence: u64, rng: &mut ChaCha8Rng) -> Chunk {
    let episode = sequence / 16; // 1024-step episodes, like DMC's 1000
    let mut is_first = vec![0u8; STEPS];
    let mut is_last = vec![0u8; STEPS];
    is_first[0] = sequence.is_multiple_of(16) as u8;
    is_last[STEPS - 1] = (sequence % 16 == 15) as u8;
    Chunk {
        actor_id,
        env_index: 0,
        sequence,
        first_env_step: sequence * STEPS as u64,
        task: Task {
            name: "walker_speed".into(),
            params: BTreeMap::from([("v_target".into(), 2.0)]),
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
        reward: (0..STEPS).map(|_| rng.gen_range(0.0..1.0)).collect(),
        is_first,
        is_last,
        is_terminal: vec![0; STEPS],
        episode_id: vec![episode; STEPS],
        policy_version: vec![0; STEPS],
    }
}

fn config(dir: &std::path::Path, fsync: FsyncPolicy) -> ReplayConfig {
    let mut config = ReplayConfig::default();
    config.log.dir = dir.to_path_buf();
    config.log.fsync = fsync;
    config.log.segment_bytes = 64 << 20;
    let table = TableConfig {
        max_steps: STORED_CHUNKS * STEPS as u64,
        samples_per_insert: 1.0,
        min_size: 0,
        tolerance: 1e15, // the benchmark measures mechanics, not the limiter's waits
        seq_len: SEQ_LEN,
        batch_size: BATCH,
        ..TableConfig::default()
    };
    config.tables = BTreeMap::from([("train".to_string(), table)]);
    config
}

fn percentile(sorted: &[Duration], p: f64) -> Duration {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn main() {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let encoded: Vec<Vec<u8>> = (0..INSERT_CHUNKS)
        .map(|s| chunk(1, s, &mut rng).encode())
        .collect();
    // The same number of chunks from 4 actors, 48 each.
    let by_actor: Vec<Vec<Vec<u8>>> = (0..4u64)
        .map(|a| {
            (0..INSERT_CHUNKS / 4)
                .map(|s| chunk(a + 1, s, &mut rng).encode())
                .collect()
        })
        .collect();
    let total_bytes: usize = encoded.iter().map(|b| b.len()).sum();
    let mb = total_bytes as f64 / 1e6;
    println!(
        "replay_core: chunks of {STEPS} steps (64x64x3 image, proprio {PROPRIO}, action {ACTION}), {} bytes each",
        encoded[0].len()
    );

    let started = Instant::now();
    for bytes in &encoded {
        black_box(Chunk::decode(bytes).unwrap());
    }
    let decode_s = started.elapsed().as_secs_f64();
    println!("decode+validate alone: {:.0} MB/s", mb / decode_s);
    let dir = tempfile::tempdir().unwrap();
    let options = LogOptions {
        segment_bytes: 64 << 20,
        fsync: FsyncPolicy::LossyOsWriteback,
    };
    let (mut log, _) =
        SegmentLog::open(dir.path(), options, |_, _| Ok::<(), LogError>(())).unwrap();
    let started = Instant::now();
    for bytes in &encoded {
        log.append(bytes).unwrap();
    }
    println!(
        "log append alone (no fsync): {:.0} MB/s",
        mb / started.elapsed().as_secs_f64()
    );
    drop((log, dir));

    let policies = [
        ("lossy_os_writeback", FsyncPolicy::LossyOsWriteback, 0u64),
        ("lossy_every_n=64", FsyncPolicy::LossyEveryN(64), 64),
        ("before_ack", FsyncPolicy::BeforeAck, 1),
    ];
    // chunks/s per (policy, threads), one entry per round; rounds alternate the order.
    let mut rates: BTreeMap<(usize, usize), Vec<f64>> = BTreeMap::new();
    let mut plain: BTreeMap<usize, Vec<f64>> = BTreeMap::new();
    for round in 0..ROUNDS {
        let mut order: Vec<usize> = (0..policies.len()).collect();
        if round % 2 == 1 {
            order.reverse();
        }
        for &p in &order {
            let (_, fsync, every) = policies[p];
            for threads in [1usize, 4] {
                let dir = tempfile::tempdir().unwrap();
                let replay = Replay::open(config(dir.path(), fsync)).unwrap();
                let started = Instant::now();
                if threads == 1 {
                    for bytes in &encoded {
                        replay.insert("train", bytes).unwrap();
                    }
                } else {
                    std::thread::scope(|scope| {
                        for chunks in &by_actor {
                            let replay = &replay;
                            scope.spawn(move || {
                                for bytes in chunks {
                                    replay.insert("train", bytes).unwrap();
                                }
                            });
                        }
                    });
                }
                let insert_s = started.elapsed().as_secs_f64();
                let stats = replay.stats();
                assert_eq!(stats.tables["train"].inserted_chunks, INSERT_CHUNKS);
                rates
                    .entry((p, threads))
                    .or_default()
                    .push(INSERT_CHUNKS as f64 / insert_s);
                if round == 0 {
                    println!(
                        "  {:<18} {threads} thread(s): {} fsyncs for {INSERT_CHUNKS} chunks",
                        policies[p].0, stats.logs["train"].fsyncs
                    );
                }
                drop(replay);

                if threads == 1 {
                    let path = dir.path().join("baseline.bin");
                    let mut file = File::create(&path).unwrap();
                    let started = Instant::now();
                    for (i, bytes) in encoded.iter().enumerate() {
                        file.write_all(&(bytes.len() as u32).to_le_bytes()).unwrap();
                        file.write_all(&[0; 28]).unwrap();
                        file.write_all(bytes).unwrap();
                        if every > 0 && (i as u64 + 1).is_multiple_of(every) {
                            file.sync_data().unwrap();
                        }
                    }
                    plain
                        .entry(p)
                        .or_default()
                        .push(INSERT_CHUNKS as f64 / started.elapsed().as_secs_f64());
                }
            }
        }
    }
    let median = |v: &[f64]| {
        let mut v = v.to_vec();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let chunk_mb = encoded[0].len() as f64 / 1e6;
    println!("insert, median of {ROUNDS} interleaved rounds (chunks/s, MB/s):");
    for (p, (name, _, _)) in policies.iter().enumerate() {
        for threads in [1usize, 4] {
            let r = median(&rates[&(p, threads)]);
            let extra = if threads == 1 {
                let b = median(&plain[&p]);
                format!(
                    " | plain file, same fsync cadence {b:>6.0} chunks/s | replay/plain {:.2}",
                    r / b
                )
            } else {
                String::new()
            };
            println!(
                "insert fsync={name:<18} {threads} thread(s): {r:>6.0} chunks/s {:>6.0} MB/s{extra}",
                r * chunk_mb
            );
        }
    }
    for threads in [1usize, 4] {
        let durable = median(&rates[&(2, threads)]);
        let old = median(&rates[&(1, threads)]);
        println!(
            "before_ack / lossy_every_n=64 (the old default), {threads} thread(s): {:.2}",
            durable / old
        );
    }

    let dir = tempfile::tempdir().unwrap();
    let replay = Replay::open(config(dir.path(), FsyncPolicy::LossyOsWriteback)).unwrap();
    for bytes in &encoded {
        replay.insert("train", bytes).unwrap();
    }
    let table = replay.table("train").unwrap();
    let batch_bytes = BATCH * SEQ_LEN * (IMAGE_BYTES + 4 * PROPRIO + 4 * ACTION + 4 + 3);

    let mut fresh = Vec::with_capacity(SAMPLES);
    for _ in 0..SAMPLES {
        let started = Instant::now();
        black_box(table.sample(BATCH, SEQ_LEN, &mut rng).unwrap());
        fresh.push(started.elapsed());
    }
    let mut batch = table.sample(BATCH, SEQ_LEN, &mut rng).unwrap();
    let mut reused = Vec::with_capacity(SAMPLES);
    for _ in 0..SAMPLES {
        let started = Instant::now();
        table
            .sample_into(&mut batch, BATCH, SEQ_LEN, &mut rng, Duration::ZERO)
            .unwrap();
        black_box(&batch);
        reused.push(started.elapsed());
    }
    // Baseline: the same bytes in one memcpy, from a source larger than the cache.
    let source: Vec<u8> = (0..batch_bytes * 8).map(|i| i as u8).collect();
    let mut destination = vec![0u8; batch_bytes];
    let mut memcpy = Vec::with_capacity(SAMPLES);
    for i in 0..SAMPLES {
        let from = (i % 8) * batch_bytes;
        let started = Instant::now();
        destination.copy_from_slice(&source[from..from + batch_bytes]);
        black_box(&destination);
        memcpy.push(started.elapsed());
    }
    for v in [&mut fresh, &mut reused, &mut memcpy] {
        v.sort();
    }
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    println!(
        "sample {BATCH}x{SEQ_LEN} ({:.1} MB/batch) from {} steps, {SAMPLES} batches:",
        batch_bytes as f64 / 1e6,
        table.stats().steps
    );
    for (name, v) in [
        ("sample (new batch)", &fresh),
        ("sample_into (reused)", &reused),
        ("memcpy baseline", &memcpy),
    ] {
        println!(
            "  {name:<21} p50 {:>6.2} ms  p99 {:>6.2} ms  | p50 ratio to memcpy {:.2}",
            ms(percentile(v, 0.5)),
            ms(percentile(v, 0.99)),
            percentile(v, 0.5).as_secs_f64() / percentile(&memcpy, 0.5).as_secs_f64()
        );
    }
}
