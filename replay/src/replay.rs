//! Replay: the named tables and their durable logs, and the one insert path every front end
//! (shm, gRPC) will call.
//!
//! Why this exists: the acknowledgement rule lives here. `insert` is
//! decode -> validate -> dedupe -> append to the table's log -> store in the table ->
//! fsync (group commit) -> ack; a chunk is acknowledged (the call returns `Ok`) only once
//! its bytes are in the log and, under the default `log.fsync = "before_ack"`, on stable
//! storage, and on [`Replay::open`] every table is rebuilt from its log, so an acknowledged
//! chunk survives a crash of the process or of the machine. A stored chunk can be sampled
//! before its fsync finishes; if that fsync fails, the log cuts the unsynced records and
//! refuses inserts until replay restarts (nothing unsynced was acknowledged, so senders
//! retry and the restart rebuilds the table from exactly what is on disk). Each table logs to its own directory `<log.dir>/<table name>/`; when FIFO
//! eviction has emptied a table's oldest log segment of live chunks, that whole segment is
//! deleted.
//!
//! Actor ids: replay assigns one to an actor that registers without one (the gRPC Register
//! call with the job's shared actor token, [`Replay::assign_actor_id`]): the next id above
//! every id it has assigned (remembered in `<log.dir>/actor_ids`, written and fsynced before
//! the id is handed out) and every id its tables hold chunks from, and never below
//! [`ASSIGNED_ACTOR_IDS_FROM`] (the ids under it are the ones a launcher mints tokens for), so
//! two actors never share an id, across replay restarts too.
//!
//! Bad input (undecodable bytes, a wrong shape, an unknown table) gets an error naming the
//! problem, is counted in [`ReplayStats`], and changes nothing stored.
//!
//! Lock order: a table's log mutex, then the table's own mutex. Inserts into one table are
//! serialised by its log (an insert waiting for the rate limiter holds up the inserts behind
//! it, which are waiting for the same thing); the fsync takes the log mutex again after
//! letting it go, which is what lets other inserts write into the same group; samples take
//! only the table mutex.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Condvar, Mutex, MutexGuard};
use std::time::Duration;

use hrl_agent::Batch;
use rand::RngCore;
use thiserror::Error;

use crate::chunk::{Chunk, ChunkError};
use crate::config::{ConfigError, ReplayConfig};
use crate::log::{FsyncPolicy, LogError, LogOptions, RecordId, Recovery, SegmentLog};
use crate::stats::TableStats;
use crate::table::{InsertOutcome, Table, TableError};

/// Why replay refused a call or could not start. Messages name the table and the problem.
#[derive(Debug, Error)]
pub enum ReplayError {
    #[error("unknown table '{name}'; known tables: {}", known.join(", "))]
    UnknownTable { name: String, known: Vec<String> },
    #[error("table '{table}': chunk rejected: {source}")]
    Chunk { table: String, source: ChunkError },
    #[error(transparent)]
    Table(#[from] TableError),
    #[error("table '{table}': {source}")]
    Log { table: String, source: LogError },
    #[error(
        "table '{table}': log record {record} in {dir} cannot be restored: {detail}; \
         fix the table's config to match the log, or move the log directory aside to start empty"
    )]
    Recovery {
        table: String,
        dir: String,
        record: u64,
        detail: String,
    },
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("actor ids file {path}: {detail}")]
    ActorIds { path: String, detail: String },
}

/// The first actor id replay assigns; ids below it are left to launchers that mint a token
/// per actor (the local launcher numbers its actors 1, 2, ...).
pub const ASSIGNED_ACTOR_IDS_FROM: u64 = 1 << 20;

/// The file under `log.dir` that holds the next actor id replay will assign.
pub const ACTOR_IDS_FILE: &str = "actor_ids";

/// Size of one table's log.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LogStats {
    pub segments: usize,
    pub records: u64,
    pub bytes: u64,
    /// fsyncs so far and how many failed (group commit makes the first smaller than the
    /// inserts under `before_ack`).
    pub fsyncs: u64,
    pub fsync_failures: u64,
    /// Why the log refuses inserts until replay restarts, after a failed write or fsync.
    pub poisoned: Option<String>,
}

/// Everything replay reports (the data plane's `Stats` call).
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayStats {
    pub tables: BTreeMap<String, TableStats>,
    pub logs: BTreeMap<String, LogStats>,
    /// Inserts naming a table that does not exist.
    pub unknown_table: u64,
    /// Old log segments that could not be deleted after eviction (retried on later inserts;
    /// the chunks themselves were stored and acknowledged). The last error is kept.
    pub segment_drop_failures: u64,
    pub last_segment_drop_error: Option<String>,
}

/// What an inserted chunk waits for before it is acknowledged (`fsync = "before_ack"`): the
/// records of `table`'s log before `upto` on stable storage ([`Replay::wait_durable`]).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Durability {
    table: String,
    upto: RecordId,
}

/// The replay service's state (see the module doc).
#[derive(Debug)]
pub struct Replay {
    config: ReplayConfig,
    tables: BTreeMap<String, LoggedTable>,
    recovery: BTreeMap<String, Recovery>,
    unknown_table: AtomicU64,
    segment_drops: Mutex<(u64, Option<String>)>,
    /// The next actor id [`Replay::assign_actor_id`] may hand out.
    next_actor_id: Mutex<u64>,
}

#[derive(Debug)]
struct LoggedTable {
    table: Table,
    log: Mutex<SegmentLog>,
    /// Signalled whenever a group-commit fsync finishes (or fails).
    synced: Condvar,
}

impl LoggedTable {
    /// Returns once every record before `upto` is durable (group commit): if no fsync is
    /// running, this caller runs one for everything written so far, with the log lock let
    /// go, so that the inserts that write meanwhile are covered by the next one; otherwise
    /// it waits for the running one and looks again.
    fn wait_durable<'a>(
        &'a self,
        mut log: MutexGuard<'a, SegmentLog>,
        upto: RecordId,
    ) -> Result<(), LogError> {
        loop {
            if let Some(why) = log.poisoned() {
                return Err(LogError::Poisoned {
                    dir: log.dir().to_path_buf(),
                    detail: why.to_string(),
                });
            }
            if log.synced() >= upto {
                return Ok(());
            }
            if log.sync_in_flight() {
                log = self
                    .synced
                    .wait(log)
                    .unwrap_or_else(|poisoned| poisoned.into_inner());
                continue;
            }
            let Some(ticket) = log.begin_sync()? else {
                continue;
            };
            drop(log);
            let result = ticket.run();
            log = lock(&self.log);
            let finished = log.finish_sync(ticket, result);
            self.synced.notify_all();
            finished?;
        }
    }
}

/// One above the highest actor id any table holds chunks from (0 when none holds any).
fn above_held_actor_ids(tables: &BTreeMap<String, LoggedTable>) -> u64 {
    tables
        .values()
        .filter_map(|t| t.table.max_actor_id())
        .max()
        .map_or(0, |id| id.saturating_add(1))
}

/// The next actor id recorded at `path` (0 when there is no file yet).
fn read_actor_ids(path: &std::path::Path) -> Result<u64, ReplayError> {
    let bad = |detail: String| ReplayError::ActorIds {
        path: path.display().to_string(),
        detail,
    };
    match std::fs::read_to_string(path) {
        Ok(text) => text.trim().parse::<u64>().map_err(|_| {
            bad(format!(
                "holds {:?}, not the next actor id as a decimal number; it is written by replay \
                 only",
                text.chars().take(40).collect::<String>()
            ))
        }),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(0),
        Err(e) => Err(bad(e.to_string())),
    }
}

/// Replaces `dir/actor_ids` with `next`, durably (write a temporary file, fsync, rename,
/// fsync the directory).
fn write_actor_ids(dir: &std::path::Path, next: u64) -> std::io::Result<()> {
    use std::io::Write;
    std::fs::create_dir_all(dir)?;
    let temporary = dir.join(format!("{ACTOR_IDS_FILE}.tmp"));
    let mut file = std::fs::File::create(&temporary)?;
    writeln!(file, "{next}")?;
    file.sync_all()?;
    drop(file);
    std::fs::rename(&temporary, dir.join(ACTOR_IDS_FILE))?;
    std::fs::File::open(dir)?.sync_all()
}

/// Why a log record could not be restored, before the table name is attached.
enum RestoreError {
    Log(LogError),
    Record(RecordId, String),
}

impl From<LogError> for RestoreError {
    fn from(e: LogError) -> Self {
        RestoreError::Log(e)
    }
}

impl Replay {
    /// Validates the config, opens every table's log and restores the table from it (a torn
    /// tail is cut; see [`Replay::recovery`]), then drops log segments that hold only
    /// chunks FIFO has already evicted.
    pub fn open(config: ReplayConfig) -> Result<Replay, ReplayError> {
        config.validate()?;
        let options = LogOptions {
            segment_bytes: config.log.segment_bytes,
            fsync: config.log.fsync,
        };
        let mut tables = BTreeMap::new();
        let mut recovery = BTreeMap::new();
        for (name, table_config) in &config.tables {
            let table = Table::from_config(name, table_config);
            let dir = config.log.dir.join(name);
            let opened = SegmentLog::open(&dir, options, |id, payload| {
                let chunk =
                    Chunk::decode(payload).map_err(|e| RestoreError::Record(id, e.to_string()))?;
                match table.restore(chunk) {
                    Ok(InsertOutcome::Inserted { .. }) => Ok(()),
                    Ok(InsertOutcome::Duplicate) => Err(RestoreError::Record(
                        id,
                        "its (actor id, sequence number) is already in the log; the log was written by \
                         something other than this replay"
                            .into(),
                    )),
                    Err(e) => Err(RestoreError::Record(id, e.to_string())),
                }
            });
            let (mut log, found) = opened.map_err(|e| match e {
                RestoreError::Log(source) => ReplayError::Log {
                    table: name.clone(),
                    source,
                },
                RestoreError::Record(record, detail) => ReplayError::Recovery {
                    table: name.clone(),
                    dir: dir.display().to_string(),
                    record: record.0,
                    detail,
                },
            })?;
            drop_evicted_segments(&table, &mut log).map_err(|source| ReplayError::Log {
                table: name.clone(),
                source,
            })?;
            recovery.insert(name.clone(), found);
            tables.insert(
                name.clone(),
                LoggedTable {
                    table,
                    log: Mutex::new(log),
                    synced: Condvar::new(),
                },
            );
        }
        let remembered = read_actor_ids(&config.log.dir.join(ACTOR_IDS_FILE))?;
        let next_actor_id = remembered
            .max(above_held_actor_ids(&tables))
            .max(ASSIGNED_ACTOR_IDS_FROM);
        Ok(Replay {
            config,
            tables,
            recovery,
            unknown_table: AtomicU64::new(0),
            segment_drops: Mutex::new((0, None)),
            next_actor_id: Mutex::new(next_actor_id),
        })
    }

    /// A fresh actor id for an actor that registers without one: above every id assigned
    /// before (this run or an earlier one: the next id is on disk before this one is
    /// returned) and every id the tables hold chunks from. An id above what is on disk may be
    /// skipped after a failed write, never handed out twice.
    pub fn assign_actor_id(&self) -> Result<u64, ReplayError> {
        let mut next = lock(&self.next_actor_id);
        let id = (*next).max(above_held_actor_ids(&self.tables));
        let following = id.checked_add(1).ok_or_else(|| ReplayError::ActorIds {
            path: self.actor_ids_path().display().to_string(),
            detail: "every actor id has been assigned".into(),
        })?;
        // Whatever happens to the write, this id is never offered again.
        *next = following;
        write_actor_ids(&self.config.log.dir, following).map_err(|e| ReplayError::ActorIds {
            path: self.actor_ids_path().display().to_string(),
            detail: format!("could not record the next actor id: {e}"),
        })?;
        Ok(id)
    }

    fn actor_ids_path(&self) -> std::path::PathBuf {
        self.config.log.dir.join(ACTOR_IDS_FILE)
    }

    /// Inserts encoded chunk bytes without waiting for the rate limiter.
    /// `Ok` is the acknowledgement: the chunk is in the log and the table (or was already).
    pub fn insert(&self, table: &str, chunk_bytes: &[u8]) -> Result<InsertOutcome, ReplayError> {
        self.insert_timeout(table, chunk_bytes, Duration::ZERO)
    }

    /// Inserts, waiting up to `timeout` for the rate limiter to admit the chunk.
    pub fn insert_timeout(
        &self,
        table: &str,
        chunk_bytes: &[u8],
        timeout: Duration,
    ) -> Result<InsertOutcome, ReplayError> {
        let (outcome, pending) = self.insert_unsynced(table, chunk_bytes, timeout)?;
        if let Some(pending) = pending {
            self.wait_durable(&pending)?;
        }
        Ok(outcome)
    }

    /// The first half of [`Replay::insert_timeout`]: the chunk is in the log file and the
    /// table (or was already), but under `fsync = "before_ack"` not yet acknowledged: that
    /// waits for [`Replay::wait_durable`] of the returned [`Durability`]. A front end that
    /// waits for it on another task can write a stream's next chunk meanwhile, so one actor's
    /// chunks share fsyncs too (group commit within a stream).
    pub fn insert_unsynced(
        &self,
        table: &str,
        chunk_bytes: &[u8],
        timeout: Duration,
    ) -> Result<(InsertOutcome, Option<Durability>), ReplayError> {
        let logged = self.logged(table)?;
        let chunk = Chunk::decode(chunk_bytes).map_err(|source| {
            logged.table.count_malformed();
            ReplayError::Chunk {
                table: table.to_string(),
                source,
            }
        })?;
        let mut log = lock(&logged.log);
        // A record that closes the segment fsyncs it, which must not overlap a group fsync.
        while log.sync_in_flight() && log.would_roll(chunk_bytes.len()) {
            log = logged
                .synced
                .wait(log)
                .unwrap_or_else(|poisoned| poisoned.into_inner());
        }
        let outcome = logged.table.insert_with(chunk, timeout, |_| {
            log.append(chunk_bytes)
                .map(|_| ())
                .map_err(|source| ReplayError::Log {
                    table: table.to_string(),
                    source,
                })
        })?;
        if let InsertOutcome::Inserted { evicted_chunks } = outcome {
            if evicted_chunks > 0 {
                if let Err(e) = drop_evicted_segments(&logged.table, &mut log) {
                    let mut drops = lock(&self.segment_drops);
                    drops.0 += 1;
                    drops.1 = Some(format!("table '{table}': {e}"));
                }
            }
        }
        // A duplicate waits too: its first copy may not be on disk yet.
        let pending = (self.config.log.fsync == FsyncPolicy::BeforeAck).then(|| Durability {
            table: table.to_string(),
            upto: log.next_record_id(),
        });
        Ok((outcome, pending))
    }

    /// Returns once what `pending` names is on stable storage (group commit: one fsync covers
    /// every record written before it starts), or the log's error; see
    /// [`Replay::insert_unsynced`].
    pub fn wait_durable(&self, pending: &Durability) -> Result<(), ReplayError> {
        let logged = self.logged(&pending.table)?;
        let log = lock(&logged.log);
        logged
            .wait_durable(log, pending.upto)
            .map_err(|source| ReplayError::Log {
                table: pending.table.clone(),
                source,
            })
    }

    /// Samples a batch of the table's configured `batch_size` x `seq_len`, waiting up to
    /// `timeout` for the rate limiter. For other shapes use [`Replay::table`].
    pub fn sample(
        &self,
        table: &str,
        rng: &mut dyn RngCore,
        timeout: Duration,
    ) -> Result<Batch, ReplayError> {
        let logged = self.logged(table)?;
        let config = &self.config.tables[table];
        Ok(logged
            .table
            .sample_timeout(config.batch_size, config.seq_len, rng, timeout)?)
    }

    /// The table itself, for sampling with other shapes, stats or rate-limiter checks.
    pub fn table(&self, name: &str) -> Result<&Table, ReplayError> {
        Ok(&self.logged(name)?.table)
    }

    /// The highest sequence number replay holds from `actor_id` in `table`; an actor that
    /// restarts resumes after it, so it never sends a duplicate it does not know about.
    pub fn max_sequence(&self, table: &str, actor_id: u64) -> Result<Option<u64>, ReplayError> {
        Ok(self.logged(table)?.table.max_sequence(actor_id))
    }

    /// The episodes `table` saw finish after the `after`-th, at most `limit` of them.
    pub fn episodes_after(
        &self,
        table: &str,
        after: u64,
        limit: usize,
    ) -> Result<crate::EpisodesSince, ReplayError> {
        Ok(self.logged(table)?.table.episodes_after(after, limit))
    }

    /// What each table's log held on open (records read, torn tail cut).
    pub fn recovery(&self) -> &BTreeMap<String, Recovery> {
        &self.recovery
    }

    /// Forces every log to stable storage (graceful shutdown). Every table is tried; the
    /// first failure is returned.
    pub fn flush(&self) -> Result<(), ReplayError> {
        let mut first_error = None;
        for (name, logged) in &self.tables {
            if let Err(source) = lock(&logged.log).sync() {
                first_error.get_or_insert(ReplayError::Log {
                    table: name.clone(),
                    source,
                });
            }
        }
        first_error.map_or(Ok(()), Err)
    }

    /// The first table whose log refuses inserts after a failed write or fsync, and why.
    /// Such a replay serves samples but stores nothing until it restarts.
    pub fn poisoned(&self) -> Option<(String, String)> {
        self.tables.iter().find_map(|(name, logged)| {
            lock(&logged.log)
                .poisoned()
                .map(|why| (name.clone(), why.to_string()))
        })
    }

    pub fn config(&self) -> &ReplayConfig {
        &self.config
    }

    pub fn stats(&self) -> ReplayStats {
        let mut tables = BTreeMap::new();
        let mut logs = BTreeMap::new();
        for (name, logged) in &self.tables {
            tables.insert(name.clone(), logged.table.stats());
            let log = lock(&logged.log);
            logs.insert(
                name.clone(),
                LogStats {
                    segments: log.segments().len(),
                    records: log.records(),
                    bytes: log.bytes(),
                    fsyncs: log.fsyncs().0,
                    fsync_failures: log.fsyncs().1,
                    poisoned: log.poisoned().map(str::to_string),
                },
            );
        }
        let drops = lock(&self.segment_drops);
        ReplayStats {
            tables,
            logs,
            unknown_table: self.unknown_table.load(Ordering::Relaxed),
            segment_drop_failures: drops.0,
            last_segment_drop_error: drops.1.clone(),
        }
    }

    fn logged(&self, name: &str) -> Result<&LoggedTable, ReplayError> {
        self.tables.get(name).ok_or_else(|| {
            self.unknown_table.fetch_add(1, Ordering::Relaxed);
            ReplayError::UnknownTable {
                name: name.to_string(),
                known: self.tables.keys().cloned().collect(),
            }
        })
    }
}

/// Deletes oldest log segments while the newer ones still hold every chunk the table keeps.
///
/// Every record in a table's log was stored in the table in log order (inserts log first
/// under the log lock; open restores every record), and the table evicts oldest first, so
/// the table holds exactly the newest `table.chunks()` records of its log.
fn drop_evicted_segments(table: &Table, log: &mut SegmentLog) -> Result<(), LogError> {
    let live = table.chunks() as u64;
    loop {
        let Some(oldest) = log.segments().next().map(|s| s.records) else {
            return Ok(());
        };
        if log.segments().len() < 2 || log.records() - oldest < live {
            return Ok(());
        }
        log.drop_oldest_segment()?;
    }
}

fn lock<T>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    mutex
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

#[cfg(test)]
mod tests {
    use std::fs::{self, OpenOptions};
    use std::io::Write;
    use std::path::Path;

    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::chunk::tests::test_chunk;
    use crate::config::TableConfig;
    use crate::table::tests::timeless;

    /// One table "train" with a rate limiter that never gets in the way.
    fn config(dir: &Path, max_steps: u64, segment_bytes: u64) -> ReplayConfig {
        let mut config = ReplayConfig::default();
        config.log.dir = dir.to_path_buf();
        config.log.segment_bytes = segment_bytes;
        config.log.fsync = FsyncPolicy::LossyOsWriteback;
        config.tables = BTreeMap::from([(
            "train".to_string(),
            TableConfig {
                max_steps,
                samples_per_insert: 1.0,
                min_size: 0,
                tolerance: 1e15,
                seq_len: 4,
                batch_size: 8,
                ..TableConfig::default()
            },
        )]);
        config
    }

    fn sample(replay: &Replay, seed: u64) -> Batch {
        replay
            .sample(
                "train",
                &mut ChaCha8Rng::seed_from_u64(seed),
                Duration::ZERO,
            )
            .unwrap()
    }

    #[test]
    fn acknowledged_chunks_survive_reopen_with_identical_content() {
        let dir = tempfile::tempdir().unwrap();
        let replay = Replay::open(config(dir.path(), 10_000, 1 << 20)).unwrap();
        for s in 0..10 {
            let outcome = replay
                .insert("train", &test_chunk(7, s, 8, 2, 1).encode())
                .unwrap();
            assert_eq!(outcome, InsertOutcome::Inserted { evicted_chunks: 0 });
        }
        let before = sample(&replay, 42);
        drop(replay); // as after kill -9: nothing flushed beyond what append wrote

        let replay = Replay::open(config(dir.path(), 10_000, 1 << 20)).unwrap();
        assert_eq!(replay.recovery()["train"].records, 10);
        assert_eq!(replay.recovery()["train"].truncated_bytes, 0);
        let stats = replay.stats().tables["train"].clone();
        assert_eq!(
            (
                stats.recovered_chunks,
                stats.recovered_steps,
                stats.inserted_chunks,
                stats.steps
            ),
            (10, 80, 0, 80)
        );
        assert_eq!(replay.max_sequence("train", 7).unwrap(), Some(9));
        assert_eq!(sample(&replay, 42), before, "same content, same order");
        // An actor retrying its last chunk after the restart gets Duplicate, and the log does not grow.
        let records = replay.stats().logs["train"].records;
        assert_eq!(
            replay
                .insert("train", &test_chunk(7, 9, 8, 2, 1).encode())
                .unwrap(),
            InsertOutcome::Duplicate
        );
        assert_eq!(replay.stats().logs["train"].records, records);
    }

    #[test]
    fn by_default_a_chunk_is_acknowledged_only_once_an_fsync_covers_it() {
        let dir = tempfile::tempdir().unwrap();
        let mut c = config(dir.path(), 10_000, 1 << 20);
        c.log.fsync = ReplayConfig::default().log.fsync;
        assert_eq!(c.log.fsync, FsyncPolicy::BeforeAck);
        let replay = Replay::open(c).unwrap();
        for s in 0..6 {
            replay
                .insert("train", &test_chunk(7, s, 8, 0, 1).encode())
                .unwrap();
            let log = lock(&replay.tables["train"].log);
            assert_eq!(
                log.synced(),
                log.next_record_id(),
                "chunk {s} acknowledged unsynced"
            );
        }
        // A retry of an acknowledged chunk is a Duplicate, and needs no fsync of its own.
        let fsyncs = replay.stats().logs["train"].fsyncs;
        assert_eq!(
            replay
                .insert("train", &test_chunk(7, 5, 8, 0, 1).encode())
                .unwrap(),
            InsertOutcome::Duplicate
        );
        assert_eq!(replay.stats().logs["train"].fsyncs, fsyncs);
        // The lossy policy acknowledges before the fsync.
        let dir = tempfile::tempdir().unwrap();
        let mut c = config(dir.path(), 10_000, 1 << 20);
        c.log.fsync = FsyncPolicy::LossyEveryN(4);
        let replay = Replay::open(c).unwrap();
        for s in 0..3 {
            replay
                .insert("train", &test_chunk(7, s, 8, 0, 1).encode())
                .unwrap();
        }
        let log = lock(&replay.tables["train"].log);
        assert_eq!(
            (log.synced(), log.next_record_id()),
            (RecordId(0), RecordId(3))
        );
    }

    #[test]
    fn concurrent_inserts_share_fsyncs_and_every_acknowledged_chunk_is_synced() {
        let dir = tempfile::tempdir().unwrap();
        let mut c = config(dir.path(), 1_000_000, 1 << 20);
        c.log.fsync = FsyncPolicy::BeforeAck;
        let replay = Replay::open(c.clone()).unwrap();
        std::thread::scope(|scope| {
            for actor in 1..=8u64 {
                let replay = &replay;
                scope.spawn(move || {
                    for s in 0..25 {
                        replay
                            .insert("train", &test_chunk(actor, s, 8, 0, 1).encode())
                            .unwrap();
                        let log = lock(&replay.tables["train"].log);
                        assert!(log.synced() >= RecordId(1), "acknowledged before any fsync");
                    }
                });
            }
        });
        let stats = replay.stats();
        let log = &stats.logs["train"];
        assert_eq!(log.records, 200);
        assert!(log.fsyncs <= 200 && log.fsync_failures == 0, "{log:?}");
        drop(replay);
        let replay = Replay::open(c).unwrap();
        assert_eq!(replay.recovery()["train"].records, 200);
        for actor in 1..=8u64 {
            assert_eq!(replay.max_sequence("train", actor).unwrap(), Some(24));
        }
    }

    #[test]
    fn a_failed_fsync_acknowledges_nothing_refuses_retries_and_the_restart_stores_each_chunk_once()
    {
        let dir = tempfile::tempdir().unwrap();
        let mut c = config(dir.path(), 10_000, 1 << 20);
        c.log.fsync = FsyncPolicy::BeforeAck;
        let replay = Replay::open(c.clone()).unwrap();
        let chunk = |s| test_chunk(7, s, 8, 0, 1).encode();
        replay.insert("train", &chunk(0)).unwrap();
        lock(&replay.tables["train"].log).fail_next_sync = true;
        let err = replay.insert("train", &chunk(1)).unwrap_err();
        assert!(err.to_string().contains("injected fsync failure"), "{err}");
        // The sender retries: refused again (not logged a second time), with what to do.
        let err = replay.insert("train", &chunk(1)).unwrap_err();
        assert!(err.to_string().contains("restart the process"), "{err}");
        let err = replay.insert("train", &chunk(2)).unwrap_err();
        assert!(err.to_string().contains("restart the process"), "{err}");
        let stats = replay.stats();
        let log = &stats.logs["train"];
        assert_eq!((log.records, log.fsync_failures), (1, 1), "{log:?}");
        assert!(replay.poisoned().unwrap().1.contains("cut off the file"));
        drop(replay);

        let replay = Replay::open(c.clone()).unwrap();
        assert_eq!(replay.recovery()["train"].records, 1);
        assert_eq!(replay.max_sequence("train", 7).unwrap(), Some(0));
        assert!(replay.poisoned().is_none());
        for s in 1..3 {
            assert!(matches!(
                replay.insert("train", &chunk(s)).unwrap(),
                InsertOutcome::Inserted { .. }
            ));
        }
        drop(replay);
        let replay = Replay::open(c).unwrap();
        assert_eq!(replay.recovery()["train"].records, 3);
        assert_eq!(replay.max_sequence("train", 7).unwrap(), Some(2));
    }

    #[test]
    fn torn_tail_after_a_crash_is_cut_and_every_acknowledged_chunk_is_back() {
        let dir = tempfile::tempdir().unwrap();
        let replay = Replay::open(config(dir.path(), 10_000, 1 << 20)).unwrap();
        for s in 0..5 {
            replay
                .insert("train", &test_chunk(7, s, 8, 0, 1).encode())
                .unwrap();
        }
        drop(replay);
        // A crash in the middle of appending chunk 5: its header and part of its bytes made it.
        let segment = fs::read_dir(dir.path().join("train"))
            .unwrap()
            .map(|e| e.unwrap().path())
            .find(|p| p.extension().is_some_and(|e| e == "log"))
            .unwrap();
        let partial = test_chunk(7, 5, 8, 0, 1).encode();
        let mut file = OpenOptions::new().append(true).open(&segment).unwrap();
        file.write_all(&(partial.len() as u32).to_le_bytes())
            .unwrap();
        file.write_all(&crc32c::crc32c(&partial).to_le_bytes())
            .unwrap();
        file.write_all(&partial[..1000]).unwrap();
        drop(file);

        let replay = Replay::open(config(dir.path(), 10_000, 1 << 20)).unwrap();
        let recovery = &replay.recovery()["train"];
        assert_eq!((recovery.records, recovery.truncated_bytes), (5, 1008));
        assert_eq!(recovery.truncated_at.as_ref().unwrap().0, segment);
        assert_eq!(
            replay.max_sequence("train", 7).unwrap(),
            Some(4),
            "the torn chunk was never acknowledged"
        );
        // The actor resends chunk 5 and it is accepted this time.
        assert!(matches!(
            replay.insert("train", &partial).unwrap(),
            InsertOutcome::Inserted { .. }
        ));
        assert_eq!(replay.stats().tables["train"].steps, 48);
    }

    #[test]
    fn bad_crc_wrong_shape_and_unknown_table_are_rejected_counted_and_change_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let replay = Replay::open(config(dir.path(), 10_000, 1 << 20)).unwrap();
        for s in 0..4 {
            replay
                .insert("train", &test_chunk(7, s, 8, 2, 1).encode())
                .unwrap();
        }
        let batch_before = sample(&replay, 1);
        let stats_before = replay.stats();

        let mut corrupt = test_chunk(7, 4, 8, 2, 1).encode();
        corrupt[500] ^= 0x04;
        let err = replay.insert("train", &corrupt).unwrap_err();
        assert!(
            matches!(
                err,
                ReplayError::Chunk {
                    source: ChunkError::CrcMismatch { .. },
                    ..
                }
            ),
            "{err}"
        );
        assert!(
            err.to_string()
                .starts_with("table 'train': chunk rejected: chunk CRC32C mismatch"),
            "{err}"
        );

        let err = replay
            .insert("train", &test_chunk(7, 4, 8, 3, 1).encode())
            .unwrap_err();
        assert!(
            matches!(
                err,
                ReplayError::Table(TableError::WrongShape {
                    field: "proprio_size",
                    ..
                })
            ),
            "{err}"
        );

        let err = replay
            .insert("trian", &test_chunk(7, 4, 8, 2, 1).encode())
            .unwrap_err();
        assert_eq!(
            err.to_string(),
            "unknown table 'trian'; known tables: train"
        );

        let stats_after = replay.stats();
        assert_eq!(stats_after.unknown_table, stats_before.unknown_table + 1);
        let (mut t_after, t_before) = (
            timeless(stats_after.tables["train"].clone()),
            timeless(stats_before.tables["train"].clone()),
        );
        assert_eq!(
            (t_after.rejected.malformed, t_after.rejected.wrong_shape),
            (1, 1)
        );
        t_after.rejected.malformed = 0;
        t_after.rejected.wrong_shape = 0;
        assert_eq!(t_after, t_before, "nothing stored changed");
        assert_eq!(stats_after.logs, stats_before.logs, "nothing was logged");
        assert_eq!(replay.max_sequence("train", 7).unwrap(), Some(3));
        assert_eq!(sample(&replay, 1), batch_before);
    }

    #[test]
    fn log_segments_are_dropped_whole_once_fifo_evicted_all_their_chunks() {
        let dir = tempfile::tempdir().unwrap();
        let chunk_bytes =
            test_chunk(7, 0, 8, 0, 1).encode().len() as u64 + crate::log::RECORD_HEADER_BYTES;
        // Three records per segment; the table keeps 5 chunks of 8 steps.
        let cfg = config(
            dir.path(),
            40,
            crate::log::SEGMENT_HEADER_BYTES + 3 * chunk_bytes,
        );
        let replay = Replay::open(cfg.clone()).unwrap();
        for s in 0..20 {
            replay
                .insert("train", &test_chunk(7, s, 8, 0, 1).encode())
                .unwrap();
            let stats = replay.stats();
            let log = &stats.logs["train"];
            let table = &stats.tables["train"];
            assert!(
                log.records >= table.chunks,
                "the log always holds every stored chunk"
            );
            assert!(
                log.records < table.chunks + 3,
                "at most one segment of evicted chunks is kept"
            );
            assert_eq!(log.records % 3, (s + 1) % 3, "whole segments only: {log:?}");
        }
        let before = sample(&replay, 5);
        drop(replay);
        let replay = Replay::open(cfg).unwrap();
        let stats = replay.stats().tables["train"].clone();
        assert_eq!((stats.chunks, stats.steps), (5, 40));
        assert_eq!(
            sample(&replay, 5),
            before,
            "FIFO over the recovered log gives the same table"
        );
        assert_eq!(replay.max_sequence("train", 7).unwrap(), Some(19));
    }

    #[test]
    fn a_log_that_does_not_fit_the_config_refuses_to_open_and_names_the_record() {
        let dir = tempfile::tempdir().unwrap();
        let replay = Replay::open(config(dir.path(), 10_000, 1 << 20)).unwrap();
        replay
            .insert("train", &test_chunk(7, 0, 8, 2, 1).encode())
            .unwrap();
        drop(replay);
        let mut cfg = config(dir.path(), 10_000, 1 << 20);
        cfg.tables.get_mut("train").unwrap().proprio_size = Some(5);
        let err = Replay::open(cfg).unwrap_err();
        assert!(
            matches!(err, ReplayError::Recovery { record: 0, .. }),
            "{err}"
        );
        assert!(err.to_string().contains("proprio_size 2"), "{err}");
        // The log is untouched: the original config opens it again.
        assert_eq!(
            Replay::open(config(dir.path(), 10_000, 1 << 20))
                .unwrap()
                .recovery()["train"]
                .records,
            1
        );
    }

    #[test]
    fn unknown_table_queries_name_the_known_tables() {
        let dir = tempfile::tempdir().unwrap();
        let replay = Replay::open(config(dir.path(), 10_000, 1 << 20)).unwrap();
        assert!(matches!(
            replay.max_sequence("eval", 1),
            Err(ReplayError::UnknownTable { .. })
        ));
        assert!(replay
            .sample("eval", &mut ChaCha8Rng::seed_from_u64(1), Duration::ZERO)
            .is_err());
        assert_eq!(replay.stats().unknown_table, 2);
    }
}
