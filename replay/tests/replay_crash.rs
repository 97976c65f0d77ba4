//! The real `hrl-replay` process: `kill -9` in the middle of two actors' streams (one over
//! gRPC, one over shm), restart, and every acknowledged chunk is there, each once; SIGTERM
//! drains, flushes and exits 0; a torn log tail is cut and reported at startup.
//!
//! This sits beside the binary's package (not in `tests/`) so that Cargo builds the binary
//! for it and hands over its path (`CARGO_BIN_EXE_hrl-replay`).

mod common;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Barrier, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use common::*;
use hrl_replay::{ChunkSink, GrpcChunkSink, ShmChunkSink, SinkOptions, SinkStats};

const CHUNKS_PER_ACTOR: u64 = 120;

/// A running `hrl-replay`, its address, and its stderr lines as they arrive.
struct Process {
    child: Child,
    address: String,
    stderr: Arc<Mutex<Vec<String>>>,
    stderr_reader: Option<JoinHandle<()>>,
}

impl Process {
    fn start(config: &Path) -> Process {
        let mut child = Command::new(env!("CARGO_BIN_EXE_hrl-replay"))
            .arg("--config")
            .arg(config)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start hrl-replay");
        let stderr = Arc::new(Mutex::new(Vec::new()));
        let lines = stderr.clone();
        let pipe = child.stderr.take().unwrap();
        let stderr_reader = std::thread::spawn(move || {
            for line in BufReader::new(pipe).lines().map_while(Result::ok) {
                lines.lock().unwrap().push(line);
            }
        });
        let mut first = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut first)
            .unwrap();
        let address = first
            .trim()
            .strip_prefix("hrl-replay listening on ")
            .unwrap_or_else(|| {
                panic!(
                    "unexpected first line {first:?}; stderr: {:?}",
                    stderr.lock().unwrap()
                )
            })
            .to_string();
        Process {
            child,
            address,
            stderr,
            stderr_reader: Some(stderr_reader),
        }
    }

    fn kill_9(mut self) {
        self.child.kill().unwrap(); // SIGKILL
        self.child.wait().unwrap();
    }

    /// SIGTERM, then the exit status and everything it wrote to stderr.
    fn terminate(mut self) -> (std::process::ExitStatus, Vec<String>) {
        let pid = self.child.id() as libc::pid_t;
        assert_eq!(unsafe { libc::kill(pid, libc::SIGTERM) }, 0);
        let status = self.child.wait().unwrap();
        self.stderr_reader.take().unwrap().join().unwrap();
        let lines = self.stderr.lock().unwrap().clone();
        (status, lines)
    }

    fn stderr_has(&self, text: &str) -> bool {
        self.stderr.lock().unwrap().iter().any(|l| l.contains(text))
    }
}

/// `tolerance` is the rate limiter's, in steps: with no learner sampling, inserts stop once
/// the table is that far ahead of the (1 step per step) ratio, so actors stall mid-stream.
fn write_config(dir: &Path, listen: &str, prefix: &str, tolerance: f64) -> PathBuf {
    let path = dir.join("replay.toml");
    std::fs::write(
        &path,
        format!(
            "[server]\ngrpc_listen = \"{listen}\"\nshm_prefix = \"{prefix}\"\ndrain_timeout_secs = 5.0\nauthenticate = false\n\
             [log]\ndir = \"{}\"\n\
             [tables.train]\nmax_steps = 100000\nsamples_per_insert = 1.0\ntolerance = {tolerance:?}\n\
             min_size = 0\nseq_len = 4\nbatch_size = 2\nproprio_size = {PROPRIO}\naction_size = {ACTION}\n",
            dir.join("log").display()
        ),
    )
    .unwrap();
    path
}

fn sink_options() -> SinkOptions {
    SinkOptions {
        ack_timeout: Duration::from_millis(1000),
        reconnect_min: Duration::from_millis(20),
        reconnect_max: Duration::from_millis(200),
        ..SinkOptions::default()
    }
}

/// Chunks each actor sends and flushes before both stream the rest, so that both have some
/// stored before the rate limiter stops them.
const FIRST_CHUNKS: u64 = 10;

/// An actor thread: sends its chunks in order (the first `FIRST_CHUNKS` flushed, then
/// waiting for the other actor at `barrier`), publishing its sink's stats after each send,
/// then flushes.
fn actor(
    mut sink: Box<dyn ChunkSink>,
    actor_id: u64,
    published: Arc<Mutex<SinkStats>>,
    barrier: Arc<Barrier>,
) -> JoinHandle<SinkStats> {
    std::thread::spawn(move || {
        for s in 0..CHUNKS_PER_ACTOR {
            sink.send("train", chunk(actor_id, s).encode()).unwrap();
            if s + 1 == FIRST_CHUNKS {
                sink.flush(Duration::from_secs(60)).unwrap();
                barrier.wait();
            }
            *published.lock().unwrap() = sink.stats();
        }
        sink.flush(Duration::from_secs(60)).unwrap();
        sink.stats()
    })
}

#[test]
fn kill_9_mid_stream_loses_no_acknowledged_chunk_and_actors_resume_without_duplicates() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = shm_prefix("kill_9");
    // 400 steps of tolerance: the two actors together get 51 chunks of 8 steps stored, then
    // the rate limiter holds them (mid-stream, deterministically) until the restart below
    // lifts the limit.
    let config = write_config(dir.path(), "127.0.0.1:0", &prefix, 400.0);
    let replay = Process::start(&config);
    let address = replay.address.clone();
    let socket: std::net::SocketAddr = address.parse().unwrap();
    let runtime = runtime();

    let remote_stats = Arc::new(Mutex::new(SinkStats::default()));
    let local_stats = Arc::new(Mutex::new(SinkStats::default()));
    let barrier = Arc::new(Barrier::new(2));
    let remote = actor(
        Box::new(GrpcChunkSink::connect(&address, sink_options()).unwrap()),
        1,
        remote_stats.clone(),
        barrier.clone(),
    );
    let local = actor(
        Box::new(ShmChunkSink::new(&prefix, sink_options()).unwrap()),
        2,
        local_stats.clone(),
        barrier,
    );
    eventually(
        "both actors stored chunks and the rate limiter holds them back",
        || {
            remote_stats.lock().unwrap().acknowledged() >= FIRST_CHUNKS
                && local_stats.lock().unwrap().acknowledged() >= FIRST_CHUNKS
                && runtime.block_on(table_stats(socket)).0.rejected["rate_limited"] >= 1
        },
    );
    // Each actor's last published count is a lower bound of what it was told is stored.
    let acked = (
        remote_stats.lock().unwrap().acknowledged(),
        local_stats.lock().unwrap().acknowledged(),
    );
    replay.kill_9();
    assert!(
        acked.0 < CHUNKS_PER_ACTOR && acked.1 < CHUNKS_PER_ACTOR,
        "killed mid-stream: {acked:?}"
    );

    let config = write_config(dir.path(), &address, &prefix, 1e12);
    let replay = Process::start(&config);
    assert_eq!(replay.address, address);
    let (recovered, _) = runtime.block_on(table_stats(socket));
    for (actor_id, acked) in [(1, acked.0), (2, acked.1)] {
        let last = runtime.block_on(last_sequence(socket, actor_id));
        assert!(
            last.is_some_and(|l| l + 1 >= acked),
            "actor {actor_id}: {acked} chunks were acknowledged, replay holds up to {last:?}"
        );
    }
    assert!(recovered.recovered_chunks >= acked.0 + acked.1);

    let remote = remote.join().unwrap();
    let local = local.join().unwrap();
    for stats in [&remote, &local] {
        assert_eq!(stats.acknowledged(), CHUNKS_PER_ACTOR, "{stats:?}");
        assert!(stats.disconnects >= 1, "{stats:?}");
        assert_eq!(stats.rejected, 0);
    }
    let (table, _) = runtime.block_on(table_stats(socket));
    assert_eq!(
        table.chunks,
        2 * CHUNKS_PER_ACTOR,
        "every sequence of both actors stored exactly once"
    );
    assert_eq!(
        runtime.block_on(last_sequence(socket, 1)),
        Some(CHUNKS_PER_ACTOR - 1)
    );
    assert_eq!(
        runtime.block_on(last_sequence(socket, 2)),
        Some(CHUNKS_PER_ACTOR - 1)
    );
    assert!(replay.stderr_has("log recovered"));

    let (status, stderr) = replay.terminate();
    assert!(status.success(), "exit {status:?}; stderr: {stderr:#?}");
    assert!(
        stderr.iter().any(|l| l.contains("shutdown complete")),
        "{stderr:#?}"
    );
}

#[test]
fn sigterm_flushes_and_exits_zero_and_a_torn_tail_is_cut_and_reported_on_restart() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = shm_prefix("sigterm");
    let config = write_config(dir.path(), "127.0.0.1:0", &prefix, 1e12);
    let replay = Process::start(&config);
    let mut sink = GrpcChunkSink::connect(&replay.address, sink_options()).unwrap();
    for s in 0..3 {
        sink.send("train", chunk(1, s).encode()).unwrap();
    }
    sink.flush(Duration::from_secs(30)).unwrap();
    let (status, stderr) = replay.terminate();
    assert!(status.success(), "exit {status:?}; stderr: {stderr:#?}");
    assert!(stderr.iter().any(|l| l.contains("SIGTERM")), "{stderr:#?}");

    // A crash in the middle of an append: a record header and part of a chunk.
    let segment = std::fs::read_dir(dir.path().join("log/train"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|e| e == "log"))
        .unwrap();
    let partial = chunk(1, 3).encode();
    let mut torn = (partial.len() as u32).to_le_bytes().to_vec();
    torn.extend_from_slice(&crc32c::crc32c(&partial).to_le_bytes());
    torn.extend_from_slice(&partial[..500]);
    let mut file = std::fs::OpenOptions::new()
        .append(true)
        .open(&segment)
        .unwrap();
    std::io::Write::write_all(&mut file, &torn).unwrap();
    drop(file);

    let replay = Process::start(&config);
    let runtime = runtime();
    let (table, _) = runtime.block_on(table_stats(replay.address.parse().unwrap()));
    assert_eq!(table.recovered_chunks, 3);
    let (status, stderr) = replay.terminate();
    assert!(status.success());
    let report = stderr
        .iter()
        .find(|l| l.contains("torn tail cut"))
        .unwrap_or_else(|| panic!("no torn-tail report in {stderr:#?}"));
    assert!(report.contains("truncated_bytes=508"), "{report}");
}

/// A chunk sent over shm just after replay was killed goes nowhere (the dead server's queue),
/// while the next one, sent once a new replay serves the same service, is stored by it. The
/// actor must still get the lost one stored: before, its reconnection asked replay for the
/// highest stored sequence number and dropped every buffered chunk at or below it as "already
/// stored", so the lost chunk was counted as acknowledged and never sent again (the
/// intermittent loss in `tests/tests/data_plane.rs`'s kill -9 test, issue 15).
#[test]
fn a_chunk_lost_with_a_killed_replay_is_sent_again_though_later_ones_reached_the_new_one() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = shm_prefix("lost_in_flight");
    let config = write_config(dir.path(), "127.0.0.1:0", &prefix, 1e12);
    let replay = Process::start(&config);
    let address = replay.address.clone();
    let socket: std::net::SocketAddr = address.parse().unwrap();
    let runtime = runtime();
    // Long enough that the restart below happens before the lost chunk's ack is overdue.
    let options = SinkOptions {
        ack_timeout: Duration::from_secs(4),
        ..sink_options()
    };
    let mut sink = ShmChunkSink::new(&prefix, options).unwrap();
    for s in 0..4 {
        sink.send("train", chunk(3, s).encode()).unwrap();
    }
    sink.flush(Duration::from_secs(30)).unwrap();
    replay.kill_9();
    sink.send("train", chunk(3, 4).encode()).unwrap();

    let config = write_config(dir.path(), &address, &prefix, 1e12);
    let replay = Process::start(&config);
    for s in 5..8 {
        sink.send("train", chunk(3, s).encode()).unwrap();
    }
    sink.flush(Duration::from_secs(60)).unwrap();
    let stats = sink.stats();
    assert_eq!((stats.acknowledged(), stats.rejected), (8, 0), "{stats:?}");
    let (table, _) = runtime.block_on(table_stats(socket));
    assert_eq!(
        table.chunks, 8,
        "every acknowledged chunk is stored: {table:?}; sink {stats:?}"
    );
    let (status, stderr) = replay.terminate();
    assert!(status.success(), "exit {status:?}; stderr: {stderr:#?}");
}
