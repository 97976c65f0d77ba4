//! Replay core benchmark: insert throughput into a table with its log on disk, and batch
//! sample latency, each printed next to a baseline measured in the same run.
//!
//! - insert: `Replay::insert` (decode + validate + dedupe + log append + store) of 64-step
//!   chunks, fsync `never` and `every_n = 64`; baseline: appending the same bytes to a plain
//!   file with the same fsync cadence.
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

fn chunk(sequence: u64, rng: &mut ChaCha8Rng) -> Chunk {
    let episode = sequence / 16; // 1024-step episodes, like DMC's 1000
    let mut is_first = vec![0u8; STEPS];
    let mut is_last = vec![0u8; STEPS];
    is_first[0] = sequence.is_multiple_of(16) as u8;
    is_last[STEPS - 1] = (sequence % 16 == 15) as u8;
    Chunk {
        actor_id: 1,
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
        .map(|s| chunk(s, &mut rng).encode())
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
        fsync: FsyncPolicy::Never,
    };
    let (mut log, _) =
        SegmentLog::open(dir.path(), options, |_, _| Ok::<(), LogError>(())).unwrap();
    let started = Instant::now();
    for bytes in &encoded {
        log.append(bytes).unwrap();
    }
    println!(
        "log append alone (fsync never): {:.0} MB/s",
        mb / started.elapsed().as_secs_f64()
    );
    drop((log, dir));

    for (name, fsync, every) in [
        ("never", FsyncPolicy::Never, 0u64),
        ("every_n=64", FsyncPolicy::EveryN(64), 64),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let replay = Replay::open(config(dir.path(), fsync)).unwrap();
        let started = Instant::now();
        for bytes in &encoded {
            replay.insert("train", bytes).unwrap();
        }
        let insert_s = started.elapsed().as_secs_f64();

        let path = dir.path().join("baseline.bin");
        let mut file = File::create(&path).unwrap();
        let started = Instant::now();
        for (i, bytes) in encoded.iter().enumerate() {
            file.write_all(&(bytes.len() as u32).to_le_bytes()).unwrap();
            file.write_all(&[0; 4]).unwrap();
            file.write_all(bytes).unwrap();
            if every > 0 && (i as u64 + 1).is_multiple_of(every) {
                file.sync_data().unwrap();
            }
        }
        let baseline_s = started.elapsed().as_secs_f64();
        let stats = replay.stats();
        println!(
            "insert fsync={name:<11} {INSERT_CHUNKS} chunks: {:>7.0} MB/s {:>7.0} chunks/s | plain file append {:>7.0} MB/s | replay/plain {:.2} (log: {} segments, table: {} chunks)",
            mb / insert_s,
            INSERT_CHUNKS as f64 / insert_s,
            mb / baseline_s,
            baseline_s / insert_s,
            stats.logs["train"].segments,
            stats.tables["train"].chunks,
        );
    }

    let dir = tempfile::tempdir().unwrap();
    let replay = Replay::open(config(dir.path(), FsyncPolicy::Never)).unwrap();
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
