//! The job store: jobs, their events, metric rows, processes and evaluation rows in one
//! SQLite file. It is the source of truth: the API answers from it, launchers write to it,
//! and a restarted orchestrator finds every job in it.
//!
//! Schema changes are numbered migrations recorded in the `migrations` table; opening a
//! store applies the ones it has not applied yet, so opening twice changes nothing. The file
//! is in WAL mode, so that readers (GetJob, WatchJob) never wait for the launcher's writes.
//!
//! State changes are guarded in SQL: a job moves PENDING -> RUNNING -> SUCCEEDED | FAILED |
//! CANCELLED and never out of a final state, so a supervisor that finishes after a cancel
//! cannot overwrite CANCELLED.

use std::path::Path;
use std::sync::Mutex;
use std::time::{SystemTime, UNIX_EPOCH};

use hrl_proto::v1 as pb;
use prost::Message;
use rusqlite::{params, Connection, OptionalExtension};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum StoreError {
    #[error("job store {what}: {source}")]
    Sqlite {
        what: &'static str,
        source: rusqlite::Error,
    },
    #[error("job store holds a job spec that does not decode: {0}")]
    Corrupt(String),
}

type Result<T> = std::result::Result<T, StoreError>;

fn sql(what: &'static str) -> impl FnOnce(rusqlite::Error) -> StoreError {
    move |source| StoreError::Sqlite { what, source }
}

/// Numbered schema migrations, applied in order, each once.
const MIGRATIONS: &[(i64, &str, &str)] = &[
    (
        1,
        "jobs, events, metrics, processes, evaluations",
        r#"
    CREATE TABLE jobs (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        kind TEXT NOT NULL,
        spec BLOB NOT NULL,
        state TEXT NOT NULL,
        reason TEXT NOT NULL DEFAULT '',
        created_ms INTEGER NOT NULL,
        started_ms INTEGER NOT NULL DEFAULT 0,
        finished_ms INTEGER NOT NULL DEFAULT 0,
        work_dir TEXT NOT NULL DEFAULT ''
    );
    CREATE TABLE events (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        job_id INTEGER NOT NULL REFERENCES jobs(id),
        time_ms INTEGER NOT NULL,
        kind TEXT NOT NULL,
        message TEXT NOT NULL
    );
    CREATE INDEX events_by_job ON events(job_id, id);
    CREATE TABLE metrics (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        job_id INTEGER NOT NULL REFERENCES jobs(id),
        source TEXT NOT NULL,
        step INTEGER NOT NULL,
        time_ms INTEGER NOT NULL,
        metric_values TEXT NOT NULL,
        UNIQUE (job_id, source, step)
    );
    CREATE TABLE processes (
        job_id INTEGER NOT NULL REFERENCES jobs(id),
        name TEXT NOT NULL,
        pid INTEGER NOT NULL,
        restarts INTEGER NOT NULL,
        running INTEGER NOT NULL,
        PRIMARY KEY (job_id, name)
    );
    CREATE TABLE evaluations (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        job_id INTEGER NOT NULL REFERENCES jobs(id),
        task TEXT NOT NULL,
        task_mode TEXT NOT NULL,
        task_params TEXT NOT NULL,
        episode INTEGER NOT NULL,
        metric TEXT NOT NULL,
        value REAL NOT NULL
    );
    "#,
    ),
    (
        2,
        "jobs.solved_step: the step a FineTune first met its solve criterion",
        "ALTER TABLE jobs ADD COLUMN solved_step INTEGER NOT NULL DEFAULT 0;",
    ),
    (
        3,
        "top_down: navigation episodes of an evaluation seen from above (path, targets, walls)",
        r#"
    CREATE TABLE top_down (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        job_id INTEGER NOT NULL REFERENCES jobs(id),
        task TEXT NOT NULL,
        task_mode TEXT NOT NULL,
        task_params TEXT NOT NULL,
        episode INTEGER NOT NULL,
        path BLOB NOT NULL,
        targets BLOB NOT NULL,
        walls BLOB NOT NULL
    );
    "#,
    ),
];

/// f32s as little-endian bytes (the `top_down` BLOB columns).
fn f32_blob(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

fn blob_f32(bytes: &[u8]) -> Vec<f32> {
    bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

pub fn now_ms() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as i64)
}

/// `job-<n>` for row id n.
pub fn job_name(id: i64) -> String {
    format!("job-{id}")
}

/// The row id of `job-<n>`; anything else names no job.
pub fn parse_job_name(name: &str) -> Option<i64> {
    name.strip_prefix("job-")?.parse().ok()
}

fn state_name(state: pb::JobState) -> &'static str {
    state.as_str_name()
}

fn state_from_name(name: &str) -> pb::JobState {
    pb::JobState::from_str_name(name).unwrap_or(pb::JobState::Unspecified)
}

fn kind_name(spec: &pb::JobSpec) -> &'static str {
    match spec.kind {
        Some(pb::job_spec::Kind::Train(_)) => "train",
        Some(pb::job_spec::Kind::Evaluate(_)) => "evaluate",
        Some(pb::job_spec::Kind::Finetune(_)) => "finetune",
        None => "none",
    }
}

pub struct Store {
    connection: Mutex<Connection>,
}

impl Store {
    /// Opens (creating if missing) the store at `path` and applies pending migrations.
    pub fn open(path: &Path) -> Result<Store> {
        let connection = Connection::open(path).map_err(sql("open"))?;
        Self::with_connection(connection)
    }

    /// A store in memory (tests).
    pub fn in_memory() -> Result<Store> {
        Self::with_connection(Connection::open_in_memory().map_err(sql("open"))?)
    }

    fn with_connection(connection: Connection) -> Result<Store> {
        connection
            .pragma_update(None, "journal_mode", "WAL")
            .map_err(sql("setting WAL mode"))?;
        connection
            .pragma_update(None, "foreign_keys", "ON")
            .map_err(sql("enabling foreign keys"))?;
        connection
            .busy_timeout(std::time::Duration::from_secs(10))
            .map_err(sql("setting the busy timeout"))?;
        let store = Store {
            connection: Mutex::new(connection),
        };
        store.migrate()?;
        Ok(store)
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Connection> {
        // A panic while holding the lock leaves SQLite consistent (every change is one
        // statement or one transaction), so a poisoned lock is still usable.
        self.connection.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Applies the migrations not yet recorded; returns how many it applied.
    pub fn migrate(&self) -> Result<usize> {
        let mut connection = self.lock();
        let tx = connection.transaction().map_err(sql("migrating"))?;
        tx.execute_batch(
            "CREATE TABLE IF NOT EXISTS migrations (
                version INTEGER PRIMARY KEY,
                name TEXT NOT NULL,
                applied_ms INTEGER NOT NULL
            )",
        )
        .map_err(sql("creating the migrations table"))?;
        let mut applied = 0;
        for (version, name, text) in MIGRATIONS {
            let done: bool = tx
                .query_row(
                    "SELECT EXISTS (SELECT 1 FROM migrations WHERE version = ?1)",
                    [version],
                    |row| row.get(0),
                )
                .map_err(sql("reading migrations"))?;
            if done {
                continue;
            }
            tx.execute_batch(text)
                .map_err(sql("applying a migration"))?;
            tx.execute(
                "INSERT INTO migrations (version, name, applied_ms) VALUES (?1, ?2, ?3)",
                params![version, name, now_ms()],
            )
            .map_err(sql("recording a migration"))?;
            applied += 1;
        }
        tx.commit().map_err(sql("committing migrations"))?;
        Ok(applied)
    }

    /// The journal mode SQLite reports ("wal" for a file; "memory" for an in-memory store).
    pub fn journal_mode(&self) -> Result<String> {
        self.lock()
            .query_row("PRAGMA journal_mode", [], |row| row.get(0))
            .map_err(sql("reading the journal mode"))
    }

    /// Rows of `table` (tests and checks that a refused request changed nothing).
    pub fn count(&self, table: &str) -> Result<i64> {
        assert!(
            [
                "jobs",
                "events",
                "metrics",
                "processes",
                "evaluations",
                "top_down",
                "migrations"
            ]
            .contains(&table),
            "no table {table}"
        );
        self.lock()
            .query_row(&format!("SELECT COUNT(*) FROM {table}"), [], |row| {
                row.get(0)
            })
            .map_err(sql("counting rows"))
    }

    /// Inserts a PENDING job; `work_dir(id)` names its working directory.
    pub fn insert_job(
        &self,
        spec: &pb::JobSpec,
        work_dir: impl FnOnce(&str) -> String,
    ) -> Result<String> {
        let mut connection = self.lock();
        let tx = connection.transaction().map_err(sql("inserting a job"))?;
        let now = now_ms();
        tx.execute(
            "INSERT INTO jobs (kind, spec, state, created_ms) VALUES (?1, ?2, ?3, ?4)",
            params![
                kind_name(spec),
                spec.encode_to_vec(),
                state_name(pb::JobState::Pending),
                now
            ],
        )
        .map_err(sql("inserting a job"))?;
        let id = tx.last_insert_rowid();
        let name = job_name(id);
        tx.execute(
            "UPDATE jobs SET work_dir = ?2 WHERE id = ?1",
            params![id, work_dir(&name)],
        )
        .map_err(sql("setting a job's work dir"))?;
        tx.execute(
            "INSERT INTO events (job_id, time_ms, kind, message) VALUES (?1, ?2, 'state', 'PENDING: submitted')",
            params![id, now],
        )
        .map_err(sql("recording an event"))?;
        tx.commit().map_err(sql("inserting a job"))?;
        Ok(name)
    }

    /// Moves `job` to `state` if the move is allowed (PENDING -> RUNNING; PENDING or RUNNING
    /// -> a final state), with a `state` event; returns whether it moved.
    pub fn set_state(&self, job: &str, state: pb::JobState, reason: &str) -> Result<bool> {
        let Some(id) = parse_job_name(job) else {
            return Ok(false);
        };
        let from: &[pb::JobState] = match state {
            pb::JobState::Running => &[pb::JobState::Pending],
            pb::JobState::Succeeded | pb::JobState::Failed | pb::JobState::Cancelled => {
                &[pb::JobState::Pending, pb::JobState::Running]
            }
            pb::JobState::Pending | pb::JobState::Unspecified => &[],
        };
        let mut connection = self.lock();
        let tx = connection
            .transaction()
            .map_err(sql("changing a job's state"))?;
        let current: Option<String> = tx
            .query_row("SELECT state FROM jobs WHERE id = ?1", [id], |row| {
                row.get(0)
            })
            .optional()
            .map_err(sql("reading a job's state"))?;
        let Some(current) = current else {
            return Ok(false);
        };
        if !from.contains(&state_from_name(&current)) {
            return Ok(false);
        }
        let now = now_ms();
        let (started, finished) = match state {
            pb::JobState::Running => (now, 0),
            _ => (0, now),
        };
        tx.execute(
            "UPDATE jobs SET state = ?2, reason = ?3,
                started_ms = CASE WHEN ?4 > 0 THEN ?4 ELSE started_ms END,
                finished_ms = CASE WHEN ?5 > 0 THEN ?5 ELSE finished_ms END
             WHERE id = ?1",
            params![id, state_name(state), reason, started, finished],
        )
        .map_err(sql("changing a job's state"))?;
        let message = if reason.is_empty() {
            state_name(state).to_string()
        } else {
            format!("{}: {reason}", state_name(state))
        };
        tx.execute(
            "INSERT INTO events (job_id, time_ms, kind, message) VALUES (?1, ?2, 'state', ?3)",
            params![id, now, message],
        )
        .map_err(sql("recording an event"))?;
        tx.commit().map_err(sql("changing a job's state"))?;
        Ok(true)
    }

    /// Every PENDING or RUNNING job, oldest first: what a previous orchestrator run left
    /// unfinished, when a new one starts (see `resume.rs`).
    pub fn unfinished_jobs(&self) -> Result<Vec<pb::Job>> {
        let mut jobs = self.list_jobs(pb::JobState::Running)?;
        jobs.extend(self.list_jobs(pb::JobState::Pending)?);
        jobs.sort_by_key(|job| parse_job_name(&job.id).unwrap_or_default());
        Ok(jobs)
    }

    /// Marks every process of `job` as not running (pid 0): its processes are gone.
    pub fn clear_processes(&self, job: &str) -> Result<()> {
        let Some(id) = parse_job_name(job) else {
            return Ok(());
        };
        self.lock()
            .execute(
                "UPDATE processes SET running = 0, pid = 0 WHERE job_id = ?1",
                [id],
            )
            .map_err(sql("clearing processes"))?;
        Ok(())
    }

    pub fn add_event(&self, job: &str, kind: &str, message: &str) -> Result<()> {
        let Some(id) = parse_job_name(job) else {
            return Ok(());
        };
        self.lock()
            .execute(
                "INSERT INTO events (job_id, time_ms, kind, message) VALUES (?1, ?2, ?3, ?4)",
                params![id, now_ms(), kind, message],
            )
            .map_err(sql("recording an event"))?;
        Ok(())
    }

    /// Records one metrics record of `source`; a record of the same step replaces the
    /// earlier one (a learner resumed from a checkpoint repeats a few steps).
    pub fn put_metric(
        &self,
        job: &str,
        source: &str,
        step: i64,
        time_ms: i64,
        values: &std::collections::BTreeMap<String, f64>,
    ) -> Result<()> {
        let Some(id) = parse_job_name(job) else {
            return Ok(());
        };
        let text = serde_json::to_string(values).unwrap_or_else(|_| "{}".into());
        self.lock()
            .execute(
                "INSERT INTO metrics (job_id, source, step, time_ms, metric_values)
                 VALUES (?1, ?2, ?3, ?4, ?5)
                 ON CONFLICT (job_id, source, step)
                 DO UPDATE SET time_ms = excluded.time_ms, metric_values = excluded.metric_values",
                params![id, source, step, time_ms, text],
            )
            .map_err(sql("recording a metric row"))?;
        Ok(())
    }

    pub fn set_process(&self, job: &str, process: &pb::JobProcess) -> Result<()> {
        let Some(id) = parse_job_name(job) else {
            return Ok(());
        };
        self.lock()
            .execute(
                "INSERT INTO processes (job_id, name, pid, restarts, running) VALUES (?1, ?2, ?3, ?4, ?5)
                 ON CONFLICT (job_id, name)
                 DO UPDATE SET pid = excluded.pid, restarts = excluded.restarts, running = excluded.running",
                params![id, process.name, process.pid, process.restarts, process.running],
            )
            .map_err(sql("recording a process"))?;
        Ok(())
    }

    pub fn get_job(&self, job: &str) -> Result<Option<pb::Job>> {
        let Some(id) = parse_job_name(job) else {
            return Ok(None);
        };
        let connection = self.lock();
        let row = connection
            .query_row(
                "SELECT id, spec, state, reason, created_ms, started_ms, finished_ms, work_dir,
                        (SELECT COALESCE(MAX(step), 0) FROM metrics WHERE job_id = jobs.id),
                        (SELECT COUNT(*) FROM metrics WHERE job_id = jobs.id),
                        solved_step
                 FROM jobs WHERE id = ?1",
                [id],
                job_row,
            )
            .optional()
            .map_err(sql("reading a job"))?;
        let Some(row) = row else {
            return Ok(None);
        };
        let mut job = row.into_job()?;
        let mut statement = connection
            .prepare("SELECT name, pid, restarts, running FROM processes WHERE job_id = ?1 ORDER BY name")
            .map_err(sql("reading processes"))?;
        job.processes = statement
            .query_map([id], |row| {
                Ok(pb::JobProcess {
                    name: row.get(0)?,
                    pid: row.get(1)?,
                    restarts: row.get(2)?,
                    running: row.get(3)?,
                })
            })
            .and_then(Iterator::collect)
            .map_err(sql("reading processes"))?;
        Ok(Some(job))
    }

    /// Jobs in `state` (Unspecified: all), oldest first, each with its processes.
    pub fn list_jobs(&self, state: pb::JobState) -> Result<Vec<pb::Job>> {
        Ok(self.list_jobs_page(state, None, usize::MAX)?.0)
    }

    /// At most `limit` jobs in `state` (Unspecified: any) newer than the job `after`, oldest
    /// first, and whether more follow. `after` is a job id; one that was never issued (not
    /// `job-N`) lists from the oldest.
    pub fn list_jobs_page(
        &self,
        state: pb::JobState,
        after: Option<&str>,
        limit: usize,
    ) -> Result<(Vec<pb::Job>, bool)> {
        let after = after.and_then(parse_job_name).unwrap_or(0);
        let ids: Vec<i64> = {
            let connection = self.lock();
            let mut statement = connection
                .prepare(
                    "SELECT id FROM jobs WHERE (?1 = '' OR state = ?1) AND id > ?2 \
                     ORDER BY id LIMIT ?3",
                )
                .map_err(sql("listing jobs"))?;
            let filter = match state {
                pb::JobState::Unspecified => "",
                other => state_name(other),
            };
            // One more than asked for tells whether another page follows.
            let fetch = i64::try_from(limit.saturating_add(1)).unwrap_or(i64::MAX);
            statement
                .query_map(params![filter, after, fetch], |row| row.get(0))
                .and_then(Iterator::collect)
                .map_err(sql("listing jobs"))?
        };
        let more = ids.len() > limit;
        let mut jobs = Vec::with_capacity(ids.len().min(limit));
        for id in ids.into_iter().take(limit) {
            if let Some(job) = self.get_job(&job_name(id))? {
                jobs.push(job);
            }
        }
        Ok((jobs, more))
    }

    /// Events of `job` with an id above `after`, oldest first.
    pub fn events_after(&self, job: &str, after: i64) -> Result<Vec<pb::JobEvent>> {
        let Some(id) = parse_job_name(job) else {
            return Ok(Vec::new());
        };
        let connection = self.lock();
        let mut statement = connection
            .prepare("SELECT id, time_ms, kind, message FROM events WHERE job_id = ?1 AND id > ?2 ORDER BY id")
            .map_err(sql("reading events"))?;
        statement
            .query_map(params![id, after], |row| {
                Ok(pb::JobEvent {
                    id: row.get(0)?,
                    job_id: job.to_string(),
                    time_ms: row.get(1)?,
                    kind: row.get(2)?,
                    message: row.get(3)?,
                })
            })
            .and_then(Iterator::collect)
            .map_err(sql("reading events"))
    }

    /// Metric rows of `job` with an id above `after`, oldest first.
    pub fn metrics_after(&self, job: &str, after: i64) -> Result<Vec<pb::MetricRow>> {
        let Some(id) = parse_job_name(job) else {
            return Ok(Vec::new());
        };
        let connection = self.lock();
        let mut statement = connection
            .prepare("SELECT id, step, time_ms, metric_values FROM metrics WHERE job_id = ?1 AND id > ?2 ORDER BY id")
            .map_err(sql("reading metrics"))?;
        statement
            .query_map(params![id, after], |row| {
                let text: String = row.get(3)?;
                Ok(pb::MetricRow {
                    id: row.get(0)?,
                    job_id: job.to_string(),
                    step: row.get(1)?,
                    time_ms: row.get(2)?,
                    values: serde_json::from_str(&text).unwrap_or_default(),
                })
            })
            .and_then(Iterator::collect)
            .map_err(sql("reading metrics"))
    }

    /// Records the step at which the job first met its solve criterion; false (and no change)
    /// if it already had one or the job does not exist.
    pub fn set_solved(&self, job: &str, step: i64) -> Result<bool> {
        let Some(id) = parse_job_name(job) else {
            return Ok(false);
        };
        let changed = self
            .lock()
            .execute(
                "UPDATE jobs SET solved_step = ?2 WHERE id = ?1 AND solved_step = 0",
                params![id, step.max(1)],
            )
            .map_err(sql("recording the solved step"))?;
        Ok(changed == 1)
    }

    /// Records a finished evaluation's rows and top-down views in one transaction: all of
    /// them or none.
    pub fn add_evaluations(
        &self,
        job: &str,
        rows: &[pb::EvaluationRow],
        top_down: &[pb::TopDownView],
    ) -> Result<()> {
        let Some(id) = parse_job_name(job) else {
            return Ok(());
        };
        let task_columns = |task: &Option<pb::TaskSpec>| {
            let task = task.clone().unwrap_or_default();
            let params = serde_json::to_string(&task.params).unwrap_or_else(|_| "{}".into());
            (task.name, task.mode, params)
        };
        let mut connection = self.lock();
        let transaction = connection
            .transaction()
            .map_err(sql("recording evaluation rows"))?;
        {
            let mut insert = transaction
                .prepare(
                    "INSERT INTO evaluations (job_id, task, task_mode, task_params, episode, metric, value)
                     VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
                )
                .map_err(sql("recording evaluation rows"))?;
            for row in rows {
                let (name, mode, params_text) = task_columns(&row.task);
                insert
                    .execute(params![
                        id,
                        name,
                        mode,
                        params_text,
                        row.episode,
                        row.metric,
                        row.value
                    ])
                    .map_err(sql("recording an evaluation row"))?;
            }
            let mut insert = transaction
                .prepare(
                    "INSERT INTO top_down (job_id, task, task_mode, task_params, episode, path, targets, walls)
                     VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
                )
                .map_err(sql("recording top-down views"))?;
            for view in top_down {
                let (name, mode, params_text) = task_columns(&view.task);
                insert
                    .execute(params![
                        id,
                        name,
                        mode,
                        params_text,
                        view.episode,
                        f32_blob(&view.path),
                        f32_blob(&view.targets),
                        f32_blob(&view.walls)
                    ])
                    .map_err(sql("recording a top-down view"))?;
            }
        }
        transaction
            .commit()
            .map_err(sql("recording evaluation rows"))
    }

    /// The top-down views of an evaluation, in the order they were recorded.
    pub fn top_down(&self, job: &str) -> Result<Vec<pb::TopDownView>> {
        let Some(id) = parse_job_name(job) else {
            return Ok(Vec::new());
        };
        let connection = self.lock();
        let mut statement = connection
            .prepare(
                "SELECT task, task_mode, task_params, episode, path, targets, walls FROM top_down
                 WHERE job_id = ?1 ORDER BY id",
            )
            .map_err(sql("reading top-down views"))?;
        statement
            .query_map([id], |row| {
                let params_text: String = row.get(2)?;
                let blob = |i: usize| row.get::<_, Vec<u8>>(i).map(|b| blob_f32(&b));
                Ok(pb::TopDownView {
                    task: Some(pb::TaskSpec {
                        name: row.get(0)?,
                        mode: row.get(1)?,
                        params: serde_json::from_str(&params_text).unwrap_or_default(),
                    }),
                    episode: row.get(3)?,
                    path: blob(4)?,
                    targets: blob(5)?,
                    walls: blob(6)?,
                })
            })
            .and_then(Iterator::collect)
            .map_err(sql("reading top-down views"))
    }

    pub fn evaluations(&self, job: &str) -> Result<Vec<pb::EvaluationRow>> {
        let Some(id) = parse_job_name(job) else {
            return Ok(Vec::new());
        };
        let connection = self.lock();
        let mut statement = connection
            .prepare(
                "SELECT task, task_mode, task_params, episode, metric, value FROM evaluations
                 WHERE job_id = ?1 ORDER BY id",
            )
            .map_err(sql("reading evaluations"))?;
        statement
            .query_map([id], |row| {
                let params_text: String = row.get(2)?;
                Ok(pb::EvaluationRow {
                    job_id: job.to_string(),
                    task: Some(pb::TaskSpec {
                        name: row.get(0)?,
                        mode: row.get(1)?,
                        params: serde_json::from_str(&params_text).unwrap_or_default(),
                    }),
                    episode: row.get(3)?,
                    metric: row.get(4)?,
                    value: row.get(5)?,
                })
            })
            .and_then(Iterator::collect)
            .map_err(sql("reading evaluations"))
    }
}

/// A `jobs` row before its spec is decoded.
struct JobRow {
    id: i64,
    spec: Vec<u8>,
    state: String,
    reason: String,
    created_ms: i64,
    started_ms: i64,
    finished_ms: i64,
    work_dir: String,
    step: i64,
    metric_rows: i64,
    solved_step: i64,
}

fn job_row(row: &rusqlite::Row<'_>) -> rusqlite::Result<JobRow> {
    Ok(JobRow {
        id: row.get(0)?,
        spec: row.get(1)?,
        state: row.get(2)?,
        reason: row.get(3)?,
        created_ms: row.get(4)?,
        started_ms: row.get(5)?,
        finished_ms: row.get(6)?,
        work_dir: row.get(7)?,
        step: row.get(8)?,
        metric_rows: row.get(9)?,
        solved_step: row.get(10)?,
    })
}

impl JobRow {
    fn into_job(self) -> Result<pb::Job> {
        let spec = pb::JobSpec::decode(self.spec.as_slice())
            .map_err(|e| StoreError::Corrupt(format!("{}: {e}", job_name(self.id))))?;
        Ok(pb::Job {
            id: job_name(self.id),
            spec: Some(spec),
            state: state_from_name(&self.state) as i32,
            reason: self.reason,
            created_ms: self.created_ms,
            started_ms: self.started_ms,
            finished_ms: self.finished_ms,
            step: self.step,
            work_dir: self.work_dir,
            processes: Vec::new(),
            metric_rows: self.metric_rows,
            solved_step: self.solved_step,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn train_spec() -> pb::JobSpec {
        pb::JobSpec {
            kind: Some(pb::job_spec::Kind::Train(pb::TrainJob {
                agent: "dreamerv3".into(),
                task: "walker_speed".into(),
                preset: "tiny".into(),
                steps: 10,
                actors: 1,
                ..Default::default()
            })),
        }
    }

    #[test]
    fn migrations_apply_once_and_reopening_keeps_the_rows() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("orchestrator.sqlite");
        let store = Store::open(&path).unwrap();
        assert_eq!(store.count("migrations").unwrap(), MIGRATIONS.len() as i64);
        assert_eq!(
            store.migrate().unwrap(),
            0,
            "a second migrate applies nothing"
        );
        assert_eq!(store.journal_mode().unwrap(), "wal");
        let job = store
            .insert_job(&train_spec(), |id| format!("/data/jobs/{id}"))
            .unwrap();
        drop(store);

        let store = Store::open(&path).unwrap();
        assert_eq!(store.count("migrations").unwrap(), MIGRATIONS.len() as i64);
        assert_eq!(store.count("jobs").unwrap(), 1);
        let back = store.get_job(&job).unwrap().unwrap();
        assert_eq!(back.id, "job-1");
        assert_eq!(back.spec, Some(train_spec()));
        assert_eq!(back.state, pb::JobState::Pending as i32);
        assert_eq!(back.work_dir, "/data/jobs/job-1");
    }

    #[test]
    fn a_version_1_database_is_upgraded_in_place_and_keeps_its_jobs() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("orchestrator.sqlite");
        {
            // What the first release wrote: migration 1 only, one job.
            let connection = Connection::open(&path).unwrap();
            connection
                .execute_batch(
                    "CREATE TABLE migrations (version INTEGER PRIMARY KEY, name TEXT NOT NULL,
                     applied_ms INTEGER NOT NULL)",
                )
                .unwrap();
            connection.execute_batch(MIGRATIONS[0].2).unwrap();
            connection
                .execute(
                    "INSERT INTO migrations (version, name, applied_ms) VALUES (1, 'v1', 0)",
                    [],
                )
                .unwrap();
            connection
                .execute(
                    "INSERT INTO jobs (kind, spec, state, created_ms) VALUES ('train', ?1, 'RUNNING', 5)",
                    [train_spec().encode_to_vec()],
                )
                .unwrap();
        }
        let store = Store::open(&path).unwrap();
        assert_eq!(store.count("migrations").unwrap(), MIGRATIONS.len() as i64);
        let job = store.get_job("job-1").unwrap().unwrap();
        assert_eq!((job.created_ms, job.solved_step), (5, 0));
        assert!(store.set_solved("job-1", 40).unwrap());
        assert!(
            !store.set_solved("job-1", 90).unwrap(),
            "the first solve step stays"
        );
        assert_eq!(store.get_job("job-1").unwrap().unwrap().solved_step, 40);
        assert!(!store.set_solved("job-7", 1).unwrap());
    }

    #[test]
    fn a_final_state_is_never_left() {
        let store = Store::in_memory().unwrap();
        let job = store
            .insert_job(&train_spec(), |id| id.to_string())
            .unwrap();
        assert!(store.set_state(&job, pb::JobState::Running, "").unwrap());
        assert!(!store.set_state(&job, pb::JobState::Running, "").unwrap());
        assert!(store
            .set_state(&job, pb::JobState::Cancelled, "by request")
            .unwrap());
        assert!(!store.set_state(&job, pb::JobState::Succeeded, "").unwrap());
        let back = store.get_job(&job).unwrap().unwrap();
        assert_eq!(back.state, pb::JobState::Cancelled as i32);
        assert_eq!(back.reason, "by request");
        let kinds: Vec<String> = store
            .events_after(&job, 0)
            .unwrap()
            .into_iter()
            .map(|e| e.message)
            .collect();
        assert_eq!(
            kinds,
            ["PENDING: submitted", "RUNNING", "CANCELLED: by request"]
        );
    }

    #[test]
    fn unfinished_jobs_are_the_pending_and_running_ones_oldest_first() {
        let store = Store::in_memory().unwrap();
        let insert = || {
            store
                .insert_job(&train_spec(), |id| id.to_string())
                .unwrap()
        };
        let (running, done, pending, also_running) = (insert(), insert(), insert(), insert());
        for job in [&running, &also_running] {
            store.set_state(job, pb::JobState::Running, "").unwrap();
        }
        store.set_state(&done, pb::JobState::Succeeded, "").unwrap();
        let row = pb::JobProcess {
            name: "learner".into(),
            pid: 4242,
            restarts: 0,
            running: true,
        };
        store.set_process(&running, &row).unwrap();
        let ids: Vec<String> = store
            .unfinished_jobs()
            .unwrap()
            .into_iter()
            .map(|j| j.id)
            .collect();
        assert_eq!(ids, [running.clone(), pending, also_running]);
        store.clear_processes(&running).unwrap();
        let processes = store.get_job(&running).unwrap().unwrap().processes;
        assert_eq!(processes.len(), 1);
        assert_eq!((processes[0].pid, processes[0].running), (0, false));
    }

    #[test]
    fn metric_rows_of_a_repeated_step_replace_the_earlier_one() {
        let store = Store::in_memory().unwrap();
        let job = store
            .insert_job(&train_spec(), |id| id.to_string())
            .unwrap();
        let values = |loss: f64| [("model_loss".to_string(), loss)].into_iter().collect();
        store
            .put_metric(&job, "learner", 1, 10, &values(3.0))
            .unwrap();
        store
            .put_metric(&job, "learner", 2, 20, &values(2.0))
            .unwrap();
        store
            .put_metric(&job, "learner", 2, 30, &values(1.5))
            .unwrap();
        let rows = store.metrics_after(&job, 0).unwrap();
        assert_eq!(rows.iter().map(|r| r.step).collect::<Vec<_>>(), [1, 2]);
        assert_eq!(rows[1].values["model_loss"], 1.5);
        let back = store.get_job(&job).unwrap().unwrap();
        assert_eq!((back.step, back.metric_rows), (2, 2));
    }

    #[test]
    fn evaluation_rows_and_top_down_views_round_trip_in_one_transaction() {
        let store = Store::in_memory().unwrap();
        let job = store
            .insert_job(&train_spec(), |id| id.to_string())
            .unwrap();
        let task = pb::TaskSpec {
            name: "ant_box5".into(),
            mode: "eval".into(),
            params: [("target_x".to_string(), 1.5)].into_iter().collect(),
        };
        let row = pb::EvaluationRow {
            job_id: job.clone(),
            task: Some(task.clone()),
            episode: 2,
            metric: "success".into(),
            value: 1.0,
        };
        let view = pb::TopDownView {
            task: Some(task),
            episode: 2,
            path: vec![0.0, -1.25, 0.5, 1e-7],
            targets: vec![1.5, 2.0],
            walls: vec![0.0, 5.0, 5.0, 0.25],
        };
        store
            .add_evaluations(&job, &[row.clone()], &[view.clone()])
            .unwrap();
        assert_eq!(store.evaluations(&job).unwrap(), [row]);
        assert_eq!(store.top_down(&job).unwrap(), [view], "bit-exact f32s");
        assert!(store.top_down("job-9").unwrap().is_empty());
    }
}
