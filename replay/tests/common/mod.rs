//! Helpers shared by the front-end tests: valid chunks, configs that cannot collide with a
//! test running in parallel, and an in-process server with its own runtime.

#![allow(dead_code)]

use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

use hrl_proto::v1 as pb;
use hrl_replay::{
    Chunk, ReplayServer, ServerConfig, ServiceConfig, TableConfig, Task, IMAGE_BYTES,
};

pub const STEPS: usize = 8;
pub const PROPRIO: usize = 3;
pub const ACTION: usize = 2;

/// A valid chunk of `STEPS` steps; step k has reward `sequence * STEPS + k`, so a sampled
/// sequence that stitches chunks has consecutive rewards.
pub fn chunk(actor_id: u64, sequence: u64) -> Chunk {
    chunk_shaped(actor_id, sequence, STEPS, PROPRIO, ACTION)
}

pub fn chunk_shaped(
    actor_id: u64,
    sequence: u64,
    steps: usize,
    proprio_size: usize,
    action_size: usize,
) -> Chunk {
    let mut is_first = vec![0u8; steps];
    if sequence == 0 {
        is_first[0] = 1;
    }
    Chunk {
        actor_id,
        env_index: 0,
        sequence,
        first_env_step: sequence.wrapping_mul(steps as u64),
        task: Task {
            name: "walker_speed".into(),
            params: BTreeMap::from([("v_target".to_string(), 2.0)]),
        },
        proprio_size,
        action_size,
        image: (0..steps * IMAGE_BYTES)
            .map(|i| (i as u64).wrapping_add(sequence) as u8)
            .collect(),
        proprio: (0..steps * proprio_size).map(|i| i as f32 * 0.5).collect(),
        action: (0..steps * action_size)
            .map(|i| ((i % 5) as f32 - 2.0) / 2.0)
            .collect(),
        reward: (0..steps)
            .map(|k| sequence.wrapping_mul(steps as u64).wrapping_add(k as u64) as f32)
            .collect(),
        is_first,
        is_last: vec![0; steps],
        is_terminal: vec![0; steps],
        episode_id: vec![actor_id; steps],
        policy_version: vec![1; steps],
    }
}

/// A table that never rate-limits (for tests of the transport, not of the limiter).
pub fn free_table() -> TableConfig {
    TableConfig {
        max_steps: 100_000,
        samples_per_insert: 1.0,
        tolerance: 1e12,
        min_size: 0,
        seq_len: 4,
        batch_size: 2,
        proprio_size: Some(PROPRIO),
        action_size: Some(ACTION),
    }
}

/// One table "train", log in `dir`, gRPC on a free loopback port, shm under a prefix no
/// other test (or test process) uses. Credentials are off: these tests are about the
/// transport; `grpc_auth.rs` tests the credential checks of every method.
pub fn config(dir: &Path, test: &str, table: TableConfig) -> ServiceConfig {
    let mut config = ServiceConfig::default();
    config.replay.log.dir = dir.to_path_buf();
    config.replay.log.segment_bytes = 64 << 20;
    config.replay.tables = BTreeMap::from([("train".to_string(), table)]);
    config.server = ServerConfig {
        grpc_listen: "127.0.0.1:0".into(),
        shm_prefix: shm_prefix(test),
        drain_timeout_secs: 5.0,
        authenticate: false,
        ..ServerConfig::default()
    };
    config
}

pub fn shm_prefix(test: &str) -> String {
    format!("hrl-test/{}/{test}", std::process::id())
}

pub fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

pub fn start(runtime: &tokio::runtime::Runtime, config: ServiceConfig) -> ReplayServer {
    runtime.block_on(ReplayServer::start(config)).unwrap()
}

pub fn stop(runtime: &tokio::runtime::Runtime, server: ReplayServer) {
    runtime.block_on(server.shutdown()).unwrap();
}

pub async fn grpc_client(
    address: std::net::SocketAddr,
) -> pb::replay_client::ReplayClient<tonic::transport::Channel> {
    pb::replay_client::ReplayClient::connect(format!("http://{address}"))
        .await
        .unwrap()
        .max_decoding_message_size(64 << 20)
}

pub async fn table_stats(address: std::net::SocketAddr) -> (pb::TableStats, u64) {
    let stats = grpc_client(address)
        .await
        .stats(pb::StatsRequest {})
        .await
        .unwrap()
        .into_inner();
    (stats.tables[0].clone(), stats.unknown_table)
}

pub async fn last_sequence(address: std::net::SocketAddr, actor_id: u64) -> Option<u64> {
    let reply = grpc_client(address)
        .await
        .last_sequence(pb::LastSequenceRequest {
            actor_id,
            table: "train".into(),
        })
        .await
        .unwrap()
        .into_inner();
    reply.known.then_some(reply.sequence)
}

/// Polls `condition` every 10 ms for up to 30 s; panics with `what` if it never holds.
/// (A bound on a wait for an event, not a timing assertion.)
pub fn eventually(what: &str, mut condition: impl FnMut() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(30);
    while !condition() {
        assert!(Instant::now() < deadline, "never happened: {what}");
        std::thread::sleep(Duration::from_millis(10));
    }
}
