//! hrl-e2e: end-to-end tests that start the real `hrl-replay`, `hrl-learner` and `hrl-actor`
//! binaries as processes and check what crosses the process boundaries.
//!
//! This library is the harness: where the binaries are, a child process that announces its
//! address on stdout and can be stopped gracefully or killed, config files for a run that
//! cannot collide with another test, and Stats/LastSequence over replay's gRPC API.
//!
//! The binaries are the ones cargo built for this test run (`target/<profile>/`): each of the
//! three crates has integration tests, so `cargo test` / `cargo nextest run --workspace`
//! builds their binaries before any test runs.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

pub mod host;
pub mod jobs;

use hrl_proto::credential;
use hrl_proto::v1 as pb;

/// `target/<profile>/<name>`, next to the directory of this test executable.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let profile_dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("test executables live in target/<profile>/deps");
    let path = profile_dir.join(name);
    assert!(
        path.exists(),
        "{} is missing: build it with `cargo build --bins` (cargo test builds it with the workspace)",
        path.display()
    );
    path
}

/// A child process whose stdout lines are collected in the background and whose stderr goes
/// to `<dir>/<name>.log`.
pub struct Proc {
    pub name: String,
    child: Child,
    lines: mpsc::Receiver<String>,
    seen: Vec<String>,
    pub log: PathBuf,
}

impl Proc {
    /// Starts `binary --config <config>` in `dir` (its working directory, where relative
    /// paths in its config resolve).
    pub fn spawn(binary: &str, name: &str, config: &Path, dir: &Path) -> Proc {
        Proc::spawn_under(&[], binary, name, config, dir)
    }

    /// [`Proc::spawn`] under a wrapper command that execs its arguments in place (e.g.
    /// `ip netns exec <ns>`: the child's pid stays the binary's, so signals reach it).
    pub fn spawn_under(
        wrapper: &[&str],
        binary: &str,
        name: &str,
        config: &Path,
        dir: &Path,
    ) -> Proc {
        let log = dir.join(format!("{name}.log"));
        let stderr = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log)
            .expect("log file");
        // The job credentials an orchestrator would hand out: the key to the servers, each
        // actor a token bound to its configured actor_id (the shared actor token for
        // actor_id = 0, which registers with replay), the shared actor token to the others.
        let (credential, value) = match binary {
            "hrl-replay" | "hrl-learner" => (credential::KEY_ENV, job_key().to_hex()),
            "hrl-actor" => (credential::TOKEN_ENV, actor_token_for(config)),
            _ => (
                credential::TOKEN_ENV,
                job_key().token(credential::Role::Actor),
            ),
        };
        let mut command = match wrapper.split_first() {
            Some((program, args)) => {
                let mut command = Command::new(program);
                command.args(args).arg(bin(binary));
                command
            }
            None => Command::new(bin(binary)),
        };
        let mut child = command
            .arg("--config")
            .arg(config)
            .current_dir(dir)
            .env_remove(credential::KEY_ENV)
            .env_remove(credential::TOKEN_ENV)
            .env(credential, value)
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {binary}: {e}"));
        let stdout = child.stdout.take().expect("piped stdout");
        let (sender, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if sender.send(line).is_err() {
                    return;
                }
            }
        });
        Proc {
            name: name.to_string(),
            child,
            lines,
            seen: Vec::new(),
            log,
        }
    }

    /// Waits (up to `limit`) for a stdout line starting with `prefix`; returns the rest.
    pub fn wait_line(&mut self, prefix: &str, limit: Duration) -> String {
        if let Some(line) = self.seen.iter().find(|l| l.starts_with(prefix)) {
            return line[prefix.len()..].trim().to_string();
        }
        let deadline = Instant::now() + limit;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    self.seen.push(line.clone());
                    if let Some(rest) = line.strip_prefix(prefix) {
                        return rest.trim().to_string();
                    }
                }
                Err(_) => panic!(
                    "{}: no stdout line '{prefix}...' within {limit:?}; stdout so far {:?}; log:\n{}",
                    self.name,
                    self.seen,
                    tail(&self.log)
                ),
            }
        }
    }

    /// The address from the `<binary> listening on <address>` line.
    pub fn address(&mut self, binary: &str) -> String {
        self.wait_line(&format!("{binary} listening on "), Duration::from_secs(120))
    }

    pub fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    pub fn signal(&self, signal: i32) {
        // SAFETY: kill(2) on our own child's pid has no memory-safety preconditions.
        unsafe {
            libc::kill(self.pid(), signal);
        }
    }

    /// SIGTERM, then waits for the exit.
    pub fn terminate(&mut self, limit: Duration) -> ExitStatus {
        self.signal(libc::SIGTERM);
        self.wait(limit)
    }

    /// SIGKILL (no chance to flush anything), then reaps it.
    pub fn kill9(&mut self) {
        self.signal(libc::SIGKILL);
        let _ = self.child.wait();
    }

    /// Waits for the process to exit by itself (panics after `limit`, killing it).
    pub fn wait(&mut self, limit: Duration) -> ExitStatus {
        let deadline = Instant::now() + limit;
        loop {
            if let Some(status) = self.child.try_wait().expect("try_wait") {
                // Collect what it printed last.
                while let Ok(line) = self.lines.recv_timeout(Duration::from_millis(200)) {
                    self.seen.push(line);
                }
                return status;
            }
            if Instant::now() > deadline {
                self.kill9();
                panic!(
                    "{} did not exit within {limit:?}; log:\n{}",
                    self.name,
                    tail(&self.log)
                );
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    pub fn is_running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if self.is_running() {
            self.kill9();
        }
    }
}

/// The last 40 lines of a log file.
pub fn tail(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(40)..].join("\n")
}

/// Writes `text` to `<dir>/<name>` and returns the path.
pub fn write_config(dir: &Path, name: &str, text: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).expect("write config");
    path
}

/// A name prefix no other test process uses (iceoryx2 services are host-global).
pub fn unique(test: &str) -> String {
    format!("hrl-e2e/{}/{test}", std::process::id())
}

pub fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("tokio runtime")
}

/// The job key of every process [`Proc::spawn`] starts in this test process.
pub fn job_key() -> &'static credential::JobKey {
    static KEY: std::sync::OnceLock<credential::JobKey> = std::sync::OnceLock::new();
    KEY.get_or_init(credential::JobKey::generate)
}

/// What a test sends to replay: the job's shared actor token (Stats, Register).
pub fn actor_credential() -> credential::Credential {
    credential::Credential::token(&job_key().token(credential::Role::Actor))
}

/// The token of the actor an `hrl-actor` config names (`actor_id`; 0 or unreadable: the
/// shared actor token, with which the actor registers).
fn actor_token_for(config: &Path) -> String {
    let id = std::fs::read_to_string(config)
        .ok()
        .and_then(|text| text.parse::<toml::Table>().ok())
        .and_then(|t| t.get("actor_id").and_then(|v| v.as_integer()))
        .and_then(|id| u64::try_from(id).ok())
        .unwrap_or(0);
    match id {
        0 => job_key().token(credential::Role::Actor),
        id => job_key().actor_token(id),
    }
}

/// A gRPC client of the replay at `address`, over TLS trusting `tls` when set.
async fn replay_client(
    address: &str,
    tls: Option<&hrl_proto::tls::ClientTls>,
) -> pb::replay_client::ReplayClient<tonic::transport::Channel> {
    let (uri, host) = hrl_proto::tls::client_uri(address, tls.is_some());
    let mut endpoint = tonic::transport::Endpoint::from_shared(uri).expect("replay address");
    if let Some(tls) = tls {
        endpoint = endpoint
            .tls_config(tls.config(&host).expect("TLS settings"))
            .expect("TLS settings");
    }
    pb::replay_client::ReplayClient::new(endpoint.connect().await.expect("connect to replay"))
}

/// Replay's Stats for table `table`.
pub fn table_stats(address: &str, table: &str) -> pb::TableStats {
    table_stats_over(address, None, table)
}

/// [`table_stats`] of a replay behind TLS (`tls`: the CA to trust).
pub fn table_stats_over(
    address: &str,
    tls: Option<&hrl_proto::tls::ClientTls>,
    table: &str,
) -> pb::TableStats {
    runtime().block_on(async {
        let stats = replay_client(address, tls)
            .await
            .stats(actor_credential().request(pb::StatsRequest {}))
            .await
            .expect("Stats")
            .into_inner();
        stats
            .tables
            .into_iter()
            .find(|t| t.name == table)
            .unwrap_or_else(|| panic!("replay has no table {table}"))
    })
}

/// The highest sequence replay holds from `actor_id` in `table`.
pub fn last_sequence(address: &str, table: &str, actor_id: u64) -> Option<u64> {
    last_sequence_over(address, None, table, actor_id)
}

/// [`last_sequence`] of a replay behind TLS (`tls`: the CA to trust).
pub fn last_sequence_over(
    address: &str,
    tls: Option<&hrl_proto::tls::ClientTls>,
    table: &str,
    actor_id: u64,
) -> Option<u64> {
    runtime().block_on(async {
        let request = pb::LastSequenceRequest {
            actor_id,
            table: table.into(),
        };
        let reply = replay_client(address, tls)
            .await
            .last_sequence(
                credential::Credential::token(&job_key().actor_token(actor_id)).request(request),
            )
            .await
            .expect("LastSequence")
            .into_inner();
        reply.known.then_some(reply.sequence)
    })
}

/// The JSON records of a JSONL file (missing file: none).
pub fn jsonl(path: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .lines()
        .filter_map(|line| serde_json::from_str(line).ok())
        .collect()
}

/// Polls `condition` every 100 ms until it holds; panics with `what` after `limit`.
/// (A bound on waiting for an event, not a timing assertion.)
pub fn eventually(what: &str, limit: Duration, mut condition: impl FnMut() -> bool) {
    let deadline = Instant::now() + limit;
    while !condition() {
        assert!(
            Instant::now() < deadline,
            "never happened within {limit:?}: {what}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// A loopback port that was free a moment ago (for a process that must keep its address
/// across a restart).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("bind a free port")
        .port()
}

/// `key value key value ...` of a summary line, as numbers where they parse.
pub fn numbers(line: &str) -> std::collections::BTreeMap<String, u64> {
    let words: Vec<&str> = line.split_whitespace().collect();
    words
        .windows(2)
        .filter_map(|w| Some((w[0].to_string(), w[1].parse().ok()?)))
        .collect()
}

/// The configs of one run: a replay, a learner and any number of actors on `walker_speed`
/// with the tiny preset, sized so that a run of a few dozen updates takes seconds.
pub struct Run {
    pub dir: PathBuf,
    pub prefix: String,
    pub replay_port: u16,
    /// The learner's gRPC port (Params, Health), fixed so that a restarted learner keeps it.
    pub learner_port: u16,
    pub table: TableSpec,
}

/// The replay table of a [`Run`].
#[derive(Clone, Copy, Debug)]
pub struct TableSpec {
    pub samples_per_insert: f64,
    pub tolerance: f64,
    pub min_size: u64,
    pub batch_size: usize,
    pub seq_len: usize,
    pub chunk_steps: usize,
}

impl Default for TableSpec {
    fn default() -> Self {
        TableSpec {
            samples_per_insert: 4.0,
            tolerance: 512.0,
            min_size: 128,
            batch_size: 4,
            seq_len: 16,
            chunk_steps: 16,
        }
    }
}

/// Agent overrides for walker_speed (6 actions, no proprio).
pub const WALKER_AGENT: &str = r#"preset = "tiny"
overrides = ["action_size=6", "proprio_size=0", "seed=3"]"#;

impl Run {
    pub fn new(dir: &Path, test: &str) -> Run {
        Run {
            dir: dir.to_path_buf(),
            prefix: unique(test),
            replay_port: free_port(),
            learner_port: free_port(),
            table: TableSpec::default(),
        }
    }

    pub fn replay_address(&self) -> String {
        format!("127.0.0.1:{}", self.replay_port)
    }

    pub fn replay_config(&self) -> PathBuf {
        let t = self.table;
        let text = format!(
            r#"[server]
grpc_listen = "{address}"
shm_prefix = "{prefix}/replay"
drain_timeout_secs = 5.0

[log]
dir = "{dir}/replay-log"

[tables.train]
max_steps = 1000000
samples_per_insert = {spi:?}
tolerance = {tolerance:?}
min_size = {min_size}
batch_size = {b}
seq_len = {t_len}
"#,
            address = self.replay_address(),
            prefix = self.prefix,
            dir = self.dir.display(),
            spi = t.samples_per_insert,
            tolerance = t.tolerance,
            min_size = t.min_size,
            b = t.batch_size,
            t_len = t.seq_len,
        );
        write_config(&self.dir, "replay.toml", &text)
    }

    /// Learner on shm replay; `extra` is appended at the top level (before the sections).
    pub fn learner_config(&self, max_updates: u64, extra: &str) -> PathBuf {
        let t = self.table;
        let text = format!(
            r#"run_dir = "{dir}/learner"
max_updates = {max_updates}
log_every = 1
{extra}

[agent]
{agent}

[replay]
transport = "shm"
address = "{replay}"
shm_prefix = "{prefix}/replay"
table = "train"
batch_size = {b}
seq_len = {t_len}

[params]
publish_every = 5
grpc_listen = "127.0.0.1:{learner_port}"
shm_service = "{prefix}/params"
"#,
            learner_port = self.learner_port,
            dir = self.dir.display(),
            agent = WALKER_AGENT,
            replay = self.replay_address(),
            prefix = self.prefix,
            b = t.batch_size,
            t_len = t.seq_len,
        );
        write_config(&self.dir, "learner.toml", &text)
    }

    /// Actor `id` with one walker env; `remote` uses gRPC for chunks and params (the learner
    /// at `learner_address`), otherwise iceoryx2 for both.
    pub fn actor_config(&self, id: u64, remote: bool, learner_address: &str) -> PathBuf {
        self.actor_config_named(&format!("actor-{id}"), id, remote, learner_address)
    }

    /// [`Run::actor_config`] under its own name (file `<name>.toml`, run dir `<name>`):
    /// for actors with `actor_id = 0`, whose id replay assigns.
    pub fn actor_config_named(
        &self,
        name: &str,
        id: u64,
        remote: bool,
        learner_address: &str,
    ) -> PathBuf {
        let transport = if remote { "grpc" } else { "shm" };
        let text = format!(
            r#"actor_id = {id}
run_dir = "{dir}/{name}"
chunk_steps = {chunk}
flush_timeout_secs = 5.0

[envs]
task = "walker_speed"
count = 1
seed = 11
action_repeat = 2

[agent]
{agent}

[replay]
transport = "{transport}"
address = "{replay}"
shm_prefix = "{prefix}/replay"
table = "train"

[params]
transport = "{transport}"
shm_service = "{prefix}/params"
address = "{learner_address}"
"#,
            dir = self.dir.display(),
            chunk = self.table.chunk_steps,
            agent = WALKER_AGENT,
            replay = self.replay_address(),
            prefix = self.prefix,
        );
        write_config(&self.dir, &format!("{name}.toml"), &text)
    }

    /// The learner's last metrics record's step (0: none yet).
    pub fn learner_step(&self) -> u64 {
        jsonl(&self.dir.join("learner/metrics.jsonl"))
            .last()
            .and_then(|r| r["step"].as_u64())
            .unwrap_or(0)
    }

    /// Steps of the checkpoints in the learner's run directory, oldest first.
    pub fn checkpoint_steps(&self) -> Vec<u64> {
        checkpoint_steps(&self.dir.join("learner"))
    }
}

/// Steps of the `checkpoints/step-<N>.ckpt` files in a learner's run directory, oldest first.
pub fn checkpoint_steps(run_dir: &Path) -> Vec<u64> {
    let mut steps: Vec<u64> = std::fs::read_dir(run_dir.join("checkpoints"))
        .into_iter()
        .flatten()
        .filter_map(Result::ok)
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            name.strip_prefix("step-")?
                .strip_suffix(".ckpt")?
                .parse()
                .ok()
        })
        .collect();
    steps.sort();
    steps
}

/// Whether `pid` is a running process: a zombie (a child of a killed orchestrator, say,
/// reparented and not reaped yet) has stopped.
pub fn running(pid: i64) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|stat| {
            let state = stat.rsplit_once(") ")?.1.chars().next()?;
            Some(state != 'Z' && state != 'X')
        })
        .unwrap_or(false)
}

/// `name=<number>` in a tracing line (ANSI colour codes stripped).
pub fn field(line: &str, name: &str) -> Option<u64> {
    let mut plain = String::with_capacity(line.len());
    let mut chars = line.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for c in chars.by_ref() {
                if c == 'm' {
                    break;
                }
            }
        } else {
            plain.push(c);
        }
    }
    let key = format!("{name}=");
    let at = plain
        .match_indices(&key)
        .find(|(i, _)| {
            *i == 0
                || !plain.as_bytes()[i - 1].is_ascii_alphanumeric()
                    && plain.as_bytes()[i - 1] != b'_'
        })?
        .0;
    plain[at + key.len()..]
        .chars()
        .take_while(char::is_ascii_digit)
        .collect::<String>()
        .parse()
        .ok()
}

/// The last line of `log` containing `what`, and its field `name`.
pub fn last_field(log: &str, what: &str, name: &str) -> Option<u64> {
    log.lines()
        .rev()
        .filter(|l| l.contains(what))
        .find_map(|l| field(l, name))
}

/// Prints a fault-suite report and, with `HRL_FAULT_REPORT_DIR=<dir>` (as `make fault-suite`
/// sets it), writes it to `<dir>/<name>.md`.
pub fn report(name: &str, text: &str) {
    println!("{text}");
    if let Ok(dir) = std::env::var("HRL_FAULT_REPORT_DIR") {
        let path = Path::new(&dir).join(format!("{name}.md"));
        std::fs::write(&path, text)
            .unwrap_or_else(|e| panic!("cannot write the report {}: {e}", path.display()));
    }
}
