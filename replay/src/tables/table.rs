//! A table: stored chunks plus a sampler, a remover and a rate limiter, behind one lock.
//!
//! Why this exists: it is the composition point (Reverb's `Table`). "Uniform + FIFO +
//! samples-per-insert" is three boxed policies handed to [`Table::new`], not branches in here.
//! The table also owns the two rules every insert path must share: refuse a chunk of the
//! wrong shape, and drop (but acknowledge) a chunk whose (actor id, sequence number) it
//! already has, so actors can retry without duplicating.
//!
//! Concurrency: all state sits in one `Mutex`; a `Condvar` is notified after every insert and
//! sample, which is what the blocking variants wait on (the rate limiter's waits). A sample
//! picks its sequences under the lock but copies them into the batch after releasing it
//! (chunks are shared `Arc`s), so a large batch copy does not hold up inserts.
//!
//! A refused insert (wrong shape, rate limited, or its `before_store` step failing) changes
//! nothing stored; only the rejection counters move.

use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use hrl_agent::Batch;
use rand::RngCore;
use thiserror::Error;

use crate::batch::fill_batch;
use crate::chunk::Chunk;
use crate::config::TableConfig;
use crate::episodes::{EpisodeLog, EpisodesSince};
use crate::rate_limiter::{RateLimiter, SampleToInsertRatio};
use crate::remover::{FifoRemover, Remover};
use crate::sampler::{Sampler, UniformSampler};
use crate::sequences::{SequenceRefusal, SequenceSet};
use crate::stats::{RateMeter, Rejections, TableStats};
use crate::store::{ChunkStore, Span};

/// What happened to an accepted insert.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InsertOutcome {
    /// Stored; `evicted_chunks` oldest chunks made room for it.
    Inserted { evicted_chunks: usize },
    /// This (actor id, sequence number) was accepted before: nothing stored, acknowledge it.
    Duplicate,
}

/// Why a table refused an insert or a sample. Messages name the table and the fix.
#[derive(Debug, Error)]
pub enum TableError {
    #[error(
        "table '{table}': chunk has {field} {got}, but this table holds {field} {expected} ({origin}); \
         send chunks of that shape or configure another table"
    )]
    WrongShape {
        table: String,
        field: &'static str,
        expected: usize,
        got: usize,
        origin: &'static str,
    },
    #[error("table '{table}': a chunk of {steps} steps cannot be held ({remover:?}); raise max_steps or send shorter chunks")]
    ChunkTooLarge {
        table: String,
        steps: usize,
        remover: String,
    },
    #[error(
        "table '{table}': the rate limiter did not admit this {operation} of {steps} steps within {waited:?}: \
         {why}; retry later (nothing was changed)"
    )]
    RateLimited {
        table: String,
        operation: &'static str,
        steps: u64,
        waited: Duration,
        why: &'static str,
    },
    #[error(
        "table '{table}': no stored step has {} following steps in its episode ({stored_steps} steps stored); \
         wait for more data or sample shorter sequences", .seq_len.saturating_sub(1)
    )]
    NoValidSequence {
        table: String,
        seq_len: usize,
        stored_steps: u64,
    },
    #[error("table '{table}': invalid sample request: {detail}")]
    InvalidRequest { table: String, detail: String },
    #[error(
        "table '{table}': chunk of actor {actor_id} with sequence number {sequence} refused: {why}"
    )]
    Sequence {
        table: String,
        actor_id: u64,
        sequence: u64,
        why: SequenceRefusal,
    },
}

/// Stored chunks and the policies that govern them (see the module doc).
#[derive(Debug)]
pub struct Table {
    name: String,
    state: Mutex<TableState>,
    changed: Condvar,
}

#[derive(Debug)]
struct TableState {
    store: ChunkStore,
    sequences: SequenceSet,
    sampler: Box<dyn Sampler>,
    remover: Box<dyn Remover>,
    rate_limiter: Box<dyn RateLimiter>,
    proprio_size: Option<usize>,
    action_size: Option<usize>,
    /// Whether the sizes came from the config (else from the first chunk).
    sizes_configured: (bool, bool),
    counters: Counters,
    episodes: EpisodeLog,
}

#[derive(Debug)]
struct Counters {
    inserted_steps: u64,
    inserted_chunks: u64,
    recovered_steps: u64,
    recovered_chunks: u64,
    evicted_steps: u64,
    evicted_chunks: u64,
    sampled_steps: u64,
    sampled_sequences: u64,
    sampled_batches: u64,
    samples_rate_limited: u64,
    rejected: Rejections,
    insert_rate: RateMeter,
    sample_rate: RateMeter,
}

/// Where a stored chunk came from: a live insert (rate limited) or the log on start (not).
#[derive(Clone, Copy, PartialEq, Eq)]
enum Origin {
    Insert,
    Recovery,
}

impl Table {
    /// A table of the given parts. `proprio_size` / `action_size`: fixed sizes, or `None` to
    /// take them from the first chunk.
    pub fn new(
        name: impl Into<String>,
        sampler: Box<dyn Sampler>,
        remover: Box<dyn Remover>,
        rate_limiter: Box<dyn RateLimiter>,
        proprio_size: Option<usize>,
        action_size: Option<usize>,
    ) -> Table {
        let now = Instant::now();
        let state = TableState {
            store: ChunkStore::default(),
            sequences: SequenceSet::default(),
            sampler,
            remover,
            rate_limiter,
            proprio_size,
            action_size,
            sizes_configured: (proprio_size.is_some(), action_size.is_some()),
            counters: Counters {
                inserted_steps: 0,
                inserted_chunks: 0,
                recovered_steps: 0,
                recovered_chunks: 0,
                evicted_steps: 0,
                evicted_chunks: 0,
                sampled_steps: 0,
                sampled_sequences: 0,
                sampled_batches: 0,
                samples_rate_limited: 0,
                rejected: Rejections::default(),
                insert_rate: RateMeter::new(now),
                sample_rate: RateMeter::new(now),
            },
            episodes: EpisodeLog::default(),
        };
        Table {
            name: name.into(),
            state: Mutex::new(state),
            changed: Condvar::new(),
        }
    }

    /// The composition DESIGN.md asks for: uniform sampler, FIFO at `max_steps`,
    /// samples-per-insert limiter. The config is assumed validated ([`crate::ReplayConfig::validate`]).
    pub fn from_config(name: impl Into<String>, config: &TableConfig) -> Table {
        Table::new(
            name,
            Box::new(UniformSampler),
            Box::new(FifoRemover {
                max_steps: config.max_steps,
            }),
            Box::new(SampleToInsertRatio::new(
                config.samples_per_insert,
                config.min_size,
                config.tolerance,
            )),
            config.proprio_size,
            config.action_size,
        )
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// Inserts without waiting: a chunk the rate limiter does not admit now is refused.
    pub fn insert(&self, chunk: Chunk) -> Result<InsertOutcome, TableError> {
        self.insert_timeout(chunk, Duration::ZERO)
    }

    /// Inserts, waiting up to `timeout` for the rate limiter to admit the chunk.
    pub fn insert_timeout(
        &self,
        chunk: Chunk,
        timeout: Duration,
    ) -> Result<InsertOutcome, TableError> {
        self.insert_with(chunk, timeout, |_| Ok::<(), TableError>(()))
    }

    /// Inserts, running `before_store` under the table lock after every check has passed and
    /// before the chunk is stored. If it fails, nothing is stored and its error is returned.
    /// Replay passes the log append here, which makes "logged" and "in the table" one step
    /// as seen by every other insert and sample.
    pub(crate) fn insert_with<E: From<TableError>>(
        &self,
        chunk: Chunk,
        timeout: Duration,
        before_store: impl FnOnce(&Chunk) -> Result<(), E>,
    ) -> Result<InsertOutcome, E> {
        let started = Instant::now();
        let deadline = started.checked_add(timeout);
        let steps = chunk.steps() as u64;
        let mut state = self.lock();
        loop {
            if let Err(e) = state.check_shape(&self.name, &chunk) {
                state.counters.rejected.wrong_shape += 1;
                return Err(e.into());
            }
            if state.sequences.contains(chunk.actor_id, chunk.sequence) {
                state.counters.rejected.duplicate += 1;
                return Ok(InsertOutcome::Duplicate);
            }
            if let Err(why) = state.sequences.check_next(chunk.actor_id, chunk.sequence) {
                state.counters.rejected.sequence += 1;
                return Err(TableError::Sequence {
                    table: self.name.clone(),
                    actor_id: chunk.actor_id,
                    sequence: chunk.sequence,
                    why,
                }
                .into());
            }
            if state.rate_limiter.can_insert(steps) {
                break;
            }
            match self.wait(state, deadline) {
                Ok(s) => state = s,
                Err(mut s) => {
                    s.counters.rejected.rate_limited += 1;
                    return Err(TableError::RateLimited {
                        table: self.name.clone(),
                        operation: "insert",
                        steps,
                        waited: started.elapsed(),
                        why: "the learner is more than the tolerance behind the samples-per-insert ratio",
                    }
                    .into());
                }
            }
        }
        before_store(&chunk)?;
        let evicted = state.store_chunk(chunk, Origin::Insert);
        drop(state);
        self.changed.notify_all();
        Ok(InsertOutcome::Inserted {
            evicted_chunks: evicted,
        })
    }

    /// Stores a chunk read back from the durable log on start: shape and duplicate checks
    /// apply; the sequence rule does not (what the log holds was acknowledged, and a log
    /// written before the rule may hold any numbers); the rate limiter does not (see [`RateLimiter::on_recover`]).
    pub fn restore(&self, chunk: Chunk) -> Result<InsertOutcome, TableError> {
        let mut state = self.lock();
        state.check_shape(&self.name, &chunk)?;
        if state.sequences.contains(chunk.actor_id, chunk.sequence) {
            return Ok(InsertOutcome::Duplicate);
        }
        let evicted = state.store_chunk(chunk, Origin::Recovery);
        drop(state);
        self.changed.notify_all();
        Ok(InsertOutcome::Inserted {
            evicted_chunks: evicted,
        })
    }

    /// Counts bytes that were meant for this table but did not decode.
    pub(crate) fn count_malformed(&self) {
        self.lock().counters.rejected.malformed += 1;
    }

    /// Counts a chunk refused because its header names another actor than the sender's
    /// credential.
    pub(crate) fn count_foreign_actor(&self) {
        self.lock().counters.rejected.foreign_actor += 1;
    }

    /// Counts a chunk dropped unstored because its sender hung up before it was admitted.
    pub(crate) fn count_abandoned(&self) {
        self.lock().counters.rejected.abandoned += 1;
    }

    /// Samples `batch_size` sequences of `seq_len` steps without waiting.
    pub fn sample(
        &self,
        batch_size: usize,
        seq_len: usize,
        rng: &mut dyn RngCore,
    ) -> Result<Batch, TableError> {
        self.sample_timeout(batch_size, seq_len, rng, Duration::ZERO)
    }

    /// Samples, waiting up to `timeout` for the rate limiter and for a long enough episode.
    pub fn sample_timeout(
        &self,
        batch_size: usize,
        seq_len: usize,
        rng: &mut dyn RngCore,
        timeout: Duration,
    ) -> Result<Batch, TableError> {
        let mut batch = Batch::zeros(0, 0, 0, 0);
        self.sample_into(&mut batch, batch_size, seq_len, rng, timeout)?;
        Ok(batch)
    }

    /// Like [`Table::sample_timeout`], reusing `out`'s allocations (a learner's steady state).
    /// On error `out` is left as it was.
    ///
    /// Each of the `batch_size` sequences starts at a step drawn by the sampler
    /// independently (with replacement); the batch counts `batch_size x seq_len` sampled steps.
    pub fn sample_into(
        &self,
        out: &mut Batch,
        batch_size: usize,
        seq_len: usize,
        rng: &mut dyn RngCore,
        timeout: Duration,
    ) -> Result<(), TableError> {
        let invalid = |detail: String| TableError::InvalidRequest {
            table: self.name.clone(),
            detail,
        };
        if batch_size == 0 || seq_len == 0 {
            return Err(invalid(format!(
                "batch_size {batch_size} and seq_len {seq_len} must both be at least 1"
            )));
        }
        let steps = (batch_size as u64).saturating_mul(seq_len as u64);
        let started = Instant::now();
        let deadline = started.checked_add(timeout);
        let mut state = self.lock();
        state
            .rate_limiter
            .check_sample_request(steps)
            .map_err(invalid)?;
        let sequences = loop {
            let admitted = state.rate_limiter.can_sample(steps);
            if admitted {
                if let Some(sequences) = state.pick_sequences(batch_size, seq_len, rng) {
                    break sequences;
                }
            }
            match self.wait(state, deadline) {
                Ok(s) => state = s,
                Err(mut s) if !admitted => {
                    s.counters.samples_rate_limited += 1;
                    return Err(TableError::RateLimited {
                        table: self.name.clone(),
                        operation: "sample",
                        steps,
                        waited: started.elapsed(),
                        why: "fewer than min_size steps are stored, or sampling is more than the tolerance \
                              ahead of the samples-per-insert ratio",
                    });
                }
                Err(s) => {
                    return Err(TableError::NoValidSequence {
                        table: self.name.clone(),
                        seq_len,
                        stored_steps: s.store.steps(),
                    })
                }
            }
        };
        state.rate_limiter.on_sample(steps);
        let counters = &mut state.counters;
        counters.sampled_steps += steps;
        counters.sampled_sequences += batch_size as u64;
        counters.sampled_batches += 1;
        counters.sample_rate.add(steps, Instant::now());
        let proprio_size = state.proprio_size.unwrap_or(0);
        let action_size = state.action_size.unwrap_or(0);
        drop(state);
        self.changed.notify_all();
        fill_batch(out, &sequences, seq_len, proprio_size, action_size);
        Ok(())
    }

    /// Whether an insert of `steps` steps would be admitted now.
    pub fn can_insert(&self, steps: u64) -> bool {
        self.lock().rate_limiter.can_insert(steps)
    }

    /// Whether a sample of `steps` steps would be admitted by the rate limiter now.
    pub fn can_sample(&self, steps: u64) -> bool {
        let state = self.lock();
        state.store.steps() > 0 && state.rate_limiter.can_sample(steps)
    }

    /// Waits up to `timeout` until [`Table::can_insert`]; returns whether it became true.
    /// A hint for back-pressure (e.g. before taking the next chunk off a queue): the insert
    /// itself checks again.
    pub fn wait_can_insert(&self, steps: u64, timeout: Duration) -> bool {
        self.wait_until(timeout, |s| s.rate_limiter.can_insert(steps))
    }

    /// Waits up to `timeout` until [`Table::can_sample`]; returns whether it became true.
    pub fn wait_can_sample(&self, steps: u64, timeout: Duration) -> bool {
        self.wait_until(timeout, |s| {
            s.store.steps() > 0 && s.rate_limiter.can_sample(steps)
        })
    }

    /// The highest sequence number accepted from `actor_id` (stored, evicted or recovered);
    /// an actor resumes after it.
    /// The proprio and action sizes chunks must have: configured, or set by the first chunk
    /// (`None` until then).
    pub fn sizes(&self) -> (Option<usize>, Option<usize>) {
        let state = self.lock();
        (state.proprio_size, state.action_size)
    }

    pub fn max_sequence(&self, actor_id: u64) -> Option<u64> {
        self.lock().sequences.max(actor_id)
    }

    /// The highest actor id this table holds (or held) chunks from.
    pub fn max_actor_id(&self) -> Option<u64> {
        self.lock().sequences.max_actor_id()
    }

    /// Stored chunks (used by replay to decide which log segments are no longer needed).
    pub fn chunks(&self) -> usize {
        self.lock().store.chunks()
    }

    /// The finished episodes after the `after`-th, at most `limit` (see [`crate::episodes`]).
    pub fn episodes_after(&self, after: u64, limit: usize) -> EpisodesSince {
        self.lock().episodes.after(after, limit)
    }

    pub fn stats(&self) -> TableStats {
        let state = self.lock();
        let c = &state.counters;
        let now = Instant::now();
        TableStats {
            name: self.name.clone(),
            steps: state.store.steps(),
            chunks: state.store.chunks() as u64,
            episodes: state.store.episodes() as u64,
            inserted_steps: c.inserted_steps,
            inserted_chunks: c.inserted_chunks,
            recovered_steps: c.recovered_steps,
            recovered_chunks: c.recovered_chunks,
            evicted_steps: c.evicted_steps,
            evicted_chunks: c.evicted_chunks,
            sampled_steps: c.sampled_steps,
            sampled_sequences: c.sampled_sequences,
            sampled_batches: c.sampled_batches,
            samples_rate_limited: c.samples_rate_limited,
            rejected: c.rejected.clone(),
            samples_per_insert: if c.inserted_steps == 0 {
                0.0
            } else {
                c.sampled_steps as f64 / c.inserted_steps as f64
            },
            insert_steps_per_sec: c.insert_rate.rate(now),
            sample_steps_per_sec: c.sample_rate.rate(now),
        }
    }

    fn lock(&self) -> MutexGuard<'_, TableState> {
        // Nothing under this lock panics on input; were something to, a service is better off
        // carrying on with the state than failing every later call on a poisoned mutex.
        self.state
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    /// Waits for a change until `deadline` (`None`: forever). `Err` once the deadline passed.
    fn wait<'a>(
        &self,
        state: MutexGuard<'a, TableState>,
        deadline: Option<Instant>,
    ) -> Result<MutexGuard<'a, TableState>, MutexGuard<'a, TableState>> {
        let Some(deadline) = deadline else {
            return Ok(self.changed.wait(state).unwrap_or_else(|p| p.into_inner()));
        };
        let now = Instant::now();
        if now >= deadline {
            return Err(state);
        }
        let (state, _) = self
            .changed
            .wait_timeout(state, deadline - now)
            .unwrap_or_else(|p| p.into_inner());
        Ok(state)
    }

    fn wait_until(&self, timeout: Duration, ready: impl Fn(&TableState) -> bool) -> bool {
        let deadline = Instant::now().checked_add(timeout);
        let mut state = self.lock();
        loop {
            if ready(&state) {
                return true;
            }
            match self.wait(state, deadline) {
                Ok(s) => state = s,
                Err(_) => return false,
            }
        }
    }
}

impl TableState {
    fn check_shape(&self, table: &str, chunk: &Chunk) -> Result<(), TableError> {
        let origin = |configured: bool| {
            if configured {
                "set in its config"
            } else {
                "set by its first chunk"
            }
        };
        for (field, expected, got, configured) in [
            (
                "proprio_size",
                self.proprio_size,
                chunk.proprio_size,
                self.sizes_configured.0,
            ),
            (
                "action_size",
                self.action_size,
                chunk.action_size,
                self.sizes_configured.1,
            ),
        ] {
            if let Some(expected) = expected.filter(|&e| e != got) {
                return Err(TableError::WrongShape {
                    table: table.into(),
                    field,
                    expected,
                    got,
                    origin: origin(configured),
                });
            }
        }
        if !self.remover.can_hold(chunk.steps()) {
            return Err(TableError::ChunkTooLarge {
                table: table.into(),
                steps: chunk.steps(),
                remover: format!("{:?}", self.remover),
            });
        }
        Ok(())
    }

    /// Stores a checked chunk, then evicts what the remover says. Returns evicted chunks.
    fn store_chunk(&mut self, chunk: Chunk, origin: Origin) -> usize {
        let steps = chunk.steps() as u64;
        self.proprio_size.get_or_insert(chunk.proprio_size);
        self.action_size.get_or_insert(chunk.action_size);
        self.sequences.insert(chunk.actor_id, chunk.sequence);
        self.episodes.observe(&chunk);
        self.store.push(Arc::new(chunk));
        match origin {
            Origin::Insert => {
                self.rate_limiter.on_insert(steps);
                self.counters.inserted_steps += steps;
                self.counters.inserted_chunks += 1;
                self.counters.insert_rate.add(steps, Instant::now());
            }
            Origin::Recovery => {
                self.rate_limiter.on_recover(steps);
                self.counters.recovered_steps += steps;
                self.counters.recovered_chunks += 1;
            }
        }
        let mut evicted = 0;
        while self.remover.must_evict_oldest(&self.store) {
            let Some(old) = self.store.pop_oldest() else {
                break;
            };
            let old_steps = old.steps() as u64;
            self.rate_limiter.on_evict(old_steps);
            self.counters.evicted_steps += old_steps;
            self.counters.evicted_chunks += 1;
            evicted += 1;
        }
        evicted
    }

    /// `batch_size` sequences as spans, or `None` if the store has no valid start at all.
    fn pick_sequences(
        &mut self,
        batch_size: usize,
        seq_len: usize,
        rng: &mut dyn RngCore,
    ) -> Option<Vec<Vec<Span>>> {
        let TableState { store, sampler, .. } = self;
        (0..batch_size)
            .map(|_| {
                sampler
                    .sample_start(store, seq_len, rng)
                    .map(|start| store.spans(start, seq_len))
            })
            .collect()
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use std::thread;

    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::chunk::tests::test_chunk;
    use crate::chunk::IMAGE_BYTES;

    pub(crate) fn table(
        max_steps: u64,
        samples_per_insert: f64,
        min_size: u64,
        tolerance: f64,
    ) -> Table {
        let config = TableConfig {
            max_steps,
            samples_per_insert,
            min_size,
            tolerance,
            ..TableConfig::default()
        };
        Table::from_config("train", &config)
    }

    /// A table whose rate limiter never gets in the way.
    pub(crate) fn free_table(max_steps: u64) -> Table {
        table(max_steps, 1.0, 0, 1e15)
    }

    /// Stats with the time-dependent rates zeroed, for before/after comparisons.
    pub(crate) fn timeless(mut stats: TableStats) -> TableStats {
        stats.insert_steps_per_sec = 0.0;
        stats.sample_steps_per_sec = 0.0;
        stats
    }

    /// One env stream: chunks of `steps` steps with rewards `episode * 1000 + step in stream`,
    /// episodes of the given lengths laid end to end (so an episode can span many chunks).
    fn stream_chunks(
        actor_id: u64,
        env_index: u32,
        steps: usize,
        episode_lengths: &[usize],
    ) -> Vec<Chunk> {
        let mut flat = Vec::new(); // (episode, is_first, is_last)
        for (e, &len) in episode_lengths.iter().enumerate() {
            for k in 0..len {
                flat.push((e as u64, k == 0, k + 1 == len));
            }
        }
        flat.chunks(steps)
            .enumerate()
            .map(|(i, part)| {
                let mut c = test_chunk(
                    actor_id,
                    (i as u64) * 2 + env_index as u64,
                    part.len(),
                    2,
                    1,
                );
                c.env_index = env_index;
                c.first_env_step = (i * steps) as u64;
                for (k, &(e, first, last)) in part.iter().enumerate() {
                    let stream_step = (i * steps + k) as u64;
                    c.episode_id[k] = e + 100 * env_index as u64;
                    c.is_first[k] = first as u8;
                    c.is_last[k] = last as u8;
                    c.reward[k] = ((e + 100 * env_index as u64) * 1000 + stream_step) as f32;
                    c.image[k * IMAGE_BYTES] = stream_step as u8;
                }
                c
            })
            .collect()
    }

    #[test]
    fn sequences_stitch_across_chunk_boundaries_and_never_cross_an_episode_boundary() {
        let table = free_table(1_000_000);
        // Two envs of one actor, interleaved on arrival. Env 0: episodes of 20 and 30 steps in
        // chunks of 8, so the first episode spans 3 chunks and the second starts mid-chunk.
        let env0 = stream_chunks(1, 0, 8, &[20, 30]);
        let env1 = stream_chunks(1, 1, 8, &[13, 13, 14]);
        for i in 0..env0.len().max(env1.len()) {
            for chunk in [env0.get(i), env1.get(i)].into_iter().flatten() {
                table.insert(chunk.clone()).unwrap();
            }
        }
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let seq_len = 12; // longer than a chunk: every sequence crosses at least one boundary
        let mut crossed_two_boundaries = false;
        let mut starts = std::collections::HashSet::new();
        for _ in 0..200 {
            let batch = table.sample(8, seq_len, &mut rng).unwrap();
            assert_eq!(
                (batch.b, batch.t, batch.proprio_size, batch.action_size),
                (8, seq_len, 2, 1)
            );
            for row in 0..batch.b {
                let r = &batch.reward[row * seq_len..(row + 1) * seq_len];
                let episode = (r[0] as u64) / 1000;
                for t in 0..seq_len {
                    assert_eq!(
                        (r[t] as u64) / 1000,
                        episode,
                        "row crosses an episode: {r:?}"
                    );
                    if t > 0 {
                        assert_eq!(r[t], r[t - 1] + 1.0, "steps not consecutive: {r:?}");
                        assert_eq!(batch.is_first[row * seq_len + t], 0);
                    }
                    if t + 1 < seq_len {
                        assert_eq!(batch.is_last[row * seq_len + t], 0);
                    }
                    let stream_step = (r[t] as u64) % 1000;
                    assert_eq!(
                        batch.image[(row * seq_len + t) * IMAGE_BYTES],
                        stream_step as u8,
                        "image is from another step"
                    );
                }
                let first = (r[0] as u64) % 1000;
                let last = (r[seq_len - 1] as u64) % 1000;
                crossed_two_boundaries |= last / 8 - first / 8 == 2;
                starts.insert(r[0] as u64);
            }
        }
        assert!(
            crossed_two_boundaries,
            "some sequence should span three chunks"
        );
        // Valid starts: env 0 has 20-11 + 30-11 = 28, env 1 has 2 + 2 + 3 = 7.
        assert_eq!(starts.len(), 35, "every valid start is reachable");
    }

    #[test]
    fn a_missing_chunk_breaks_the_stitch() {
        let table = free_table(1_000_000);
        let chunks = stream_chunks(1, 0, 8, &[24]);
        table.insert(chunks[0].clone()).unwrap();
        table.insert(chunks[2].clone()).unwrap(); // chunk 1 never arrives
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        assert!(matches!(
            table.sample(1, 9, &mut rng),
            Err(TableError::NoValidSequence {
                seq_len: 9,
                stored_steps: 16,
                ..
            })
        ));
        assert!(table.sample(1, 8, &mut rng).is_ok());
    }

    #[test]
    fn fifo_keeps_the_newest_max_steps_in_whole_chunks() {
        let table = free_table(20);
        for s in 0..6 {
            let outcome = table.insert(test_chunk(1, s, 8, 0, 1)).unwrap();
            let expected_evictions = if s >= 2 { 1 } else { 0 };
            assert_eq!(
                outcome,
                InsertOutcome::Inserted {
                    evicted_chunks: expected_evictions
                }
            );
        }
        let stats = table.stats();
        assert_eq!(
            (
                stats.steps,
                stats.chunks,
                stats.evicted_chunks,
                stats.evicted_steps
            ),
            (16, 2, 4, 32)
        );
        // Only chunks 4 and 5 remain: rewards 32..48.
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let batch = table.sample(64, 1, &mut rng).unwrap();
        assert!(
            batch.reward.iter().all(|&r| (32.0..48.0).contains(&r)),
            "{:?}",
            batch.reward
        );
        // Evicted sequence numbers are still duplicates.
        assert_eq!(
            table.insert(test_chunk(1, 0, 8, 0, 1)).unwrap(),
            InsertOutcome::Duplicate
        );
    }

    #[test]
    fn chunk_larger_than_capacity_is_refused_and_counted() {
        let table = free_table(4);
        let err = table.insert(test_chunk(1, 0, 8, 0, 1)).unwrap_err();
        assert!(
            matches!(err, TableError::ChunkTooLarge { steps: 8, .. }),
            "{err}"
        );
        assert!(err.to_string().contains("max_steps: 4"), "{err}");
        assert_eq!(table.stats().rejected.wrong_shape, 1);
        assert_eq!(table.stats().chunks, 0);
    }

    #[test]
    fn rate_limiter_refuses_samples_beyond_the_allowance_until_more_inserts() {
        // 4 sampled steps per inserted step; sampling starts at 16 stored steps; tolerance 32.
        let table = table(1000, 4.0, 16, 32.0);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        table.insert(test_chunk(1, 0, 8, 0, 1)).unwrap();
        assert!(
            matches!(
                table.sample(1, 4, &mut rng),
                Err(TableError::RateLimited {
                    operation: "sample",
                    ..
                })
            ),
            "below min_size"
        );
        table.insert(test_chunk(1, 1, 8, 0, 1)).unwrap();
        // diff = 16 x 4 = 64 = offset; allowed down to offset - tolerance = 32: 32 steps = 8 samples of 4.
        for i in 0..8 {
            table
                .sample(1, 4, &mut rng)
                .unwrap_or_else(|e| panic!("sample {i}: {e}"));
        }
        assert!(!table.can_sample(4));
        let err = table.sample(1, 4, &mut rng).unwrap_err();
        assert!(
            matches!(
                err,
                TableError::RateLimited {
                    operation: "sample",
                    steps: 4,
                    ..
                }
            ),
            "{err}"
        );
        assert!(err.to_string().contains("table 'train'"), "{err}");
        table.insert(test_chunk(1, 2, 8, 0, 1)).unwrap(); // +8 steps = +32 sampled steps allowed
        for _ in 0..8 {
            table.sample(1, 4, &mut rng).unwrap();
        }
        assert!(table.sample(1, 4, &mut rng).is_err());
        let stats = table.stats();
        assert_eq!(
            (
                stats.sampled_steps,
                stats.inserted_steps,
                stats.samples_rate_limited
            ),
            (64, 24, 3)
        );
        assert_eq!(stats.samples_per_insert, 64.0 / 24.0);
    }

    #[test]
    fn rate_limiter_refuses_inserts_when_the_learner_is_too_far_behind() {
        let table = table(1000, 4.0, 16, 32.0);
        // offset 64, so inserts are admitted while diff <= 96.
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for s in 0..4 {
            table.insert(test_chunk(1, s, 8, 0, 1)).unwrap(); // diff 32, 64, 96, then 128
        }
        let err = table.insert(test_chunk(1, 4, 8, 0, 1)).unwrap_err();
        assert!(
            matches!(
                err,
                TableError::RateLimited {
                    operation: "insert",
                    ..
                }
            ),
            "{err}"
        );
        assert_eq!(table.stats().rejected.rate_limited, 1);
        assert_eq!(table.stats().chunks, 4, "a refused insert stores nothing");
        table.sample(4, 4, &mut rng).unwrap(); // diff 112: still too far ahead
        assert!(!table.can_insert(8));
        table.sample(4, 4, &mut rng).unwrap(); // diff 96
        assert!(table.can_insert(8));
        table.insert(test_chunk(1, 4, 8, 0, 1)).unwrap();
    }

    #[test]
    fn blocked_sample_proceeds_when_another_thread_inserts() {
        let table = Arc::new(table(1000, 4.0, 8, 32.0));
        let sampler = {
            let table = Arc::clone(&table);
            thread::spawn(move || {
                let mut rng = ChaCha8Rng::seed_from_u64(1);
                table
                    .sample_timeout(2, 4, &mut rng, Duration::from_secs(60))
                    .map(|b| b.reward)
            })
        };
        assert!(!table.wait_can_sample(8, Duration::from_millis(1)));
        table.insert(test_chunk(1, 0, 8, 0, 1)).unwrap();
        let rewards = sampler.join().unwrap().unwrap();
        assert_eq!(rewards.len(), 8);
        assert_eq!(table.stats().sampled_steps, 8);
    }

    #[test]
    fn blocked_insert_times_out_with_rate_limited_and_stores_nothing() {
        let table = table(1000, 4.0, 8, 8.0);
        table.insert(test_chunk(1, 0, 8, 0, 1)).unwrap(); // diff 32 = offset
        table.insert(test_chunk(1, 1, 8, 0, 1)).unwrap(); // diff 64 > offset + 8
        let before = timeless(table.stats());
        let err = table
            .insert_timeout(test_chunk(1, 2, 8, 0, 1), Duration::from_millis(20))
            .unwrap_err();
        assert!(
            matches!(
                err,
                TableError::RateLimited {
                    operation: "insert",
                    ..
                }
            ),
            "{err}"
        );
        let mut after = timeless(table.stats());
        assert_eq!(after.rejected.rate_limited, 1);
        after.rejected.rate_limited = 0;
        assert_eq!(after, before);
    }

    #[test]
    fn duplicate_sequence_numbers_are_dropped_counted_and_change_nothing() {
        let table = free_table(1000);
        table.insert(test_chunk(1, 0, 8, 0, 1)).unwrap();
        table.insert(test_chunk(1, 1, 8, 0, 1)).unwrap();
        table.insert(test_chunk(2, 0, 8, 0, 1)).unwrap(); // same sequence, other actor: not a duplicate
        let before = timeless(table.stats());
        let mut changed = test_chunk(1, 1, 8, 0, 1);
        changed.reward[0] = -5.0; // a retry is identified by (actor, sequence), not content
        assert_eq!(table.insert(changed).unwrap(), InsertOutcome::Duplicate);
        assert_eq!(
            table.insert(test_chunk(1, 0, 8, 0, 1)).unwrap(),
            InsertOutcome::Duplicate
        );
        let after = timeless(table.stats());
        assert_eq!(after.rejected.duplicate, 2);
        assert_eq!(
            (after.chunks, after.inserted_chunks),
            (before.chunks, before.inserted_chunks)
        );
        assert_eq!(table.max_sequence(1), Some(1));
        assert_eq!(table.max_sequence(3), None);
    }

    #[test]
    fn wrong_shape_is_refused_by_name_counted_and_changes_nothing() {
        let table = free_table(1000);
        table.insert(test_chunk(1, 0, 8, 3, 2)).unwrap();
        let batch_before = table
            .sample(4, 4, &mut ChaCha8Rng::seed_from_u64(9))
            .unwrap();
        let before = timeless(table.stats());
        let err = table.insert(test_chunk(1, 1, 8, 4, 2)).unwrap_err();
        assert_eq!(
            err.to_string(),
            "table 'train': chunk has proprio_size 4, but this table holds proprio_size 3 (set by its first chunk); \
             send chunks of that shape or configure another table"
        );
        let err = table.insert(test_chunk(1, 1, 8, 3, 1)).unwrap_err();
        assert!(matches!(
            err,
            TableError::WrongShape {
                field: "action_size",
                expected: 2,
                got: 1,
                ..
            }
        ));
        let mut after = timeless(table.stats());
        assert_eq!(after.rejected.wrong_shape, 2);
        after.rejected.wrong_shape = 0;
        // Only the first sample differs: compare against the stats taken after it.
        assert_eq!(after, before);
        let batch_after = table
            .sample(4, 4, &mut ChaCha8Rng::seed_from_u64(9))
            .unwrap();
        assert_eq!(batch_after, batch_before);
        assert_eq!(
            table.max_sequence(1),
            Some(0),
            "a refused chunk's sequence number is not taken"
        );
    }

    #[test]
    fn configured_sizes_refuse_even_the_first_chunk() {
        let config = TableConfig {
            proprio_size: Some(5),
            ..TableConfig::default()
        };
        let table = Table::from_config("train", &config);
        let err = table.insert(test_chunk(1, 0, 8, 3, 2)).unwrap_err();
        assert!(err.to_string().contains("(set in its config)"), "{err}");
    }

    #[test]
    fn sample_into_reuses_the_batch_and_matches_sample() {
        let table = free_table(1000);
        for s in 0..4 {
            table.insert(test_chunk(1, s, 8, 2, 1)).unwrap();
        }
        let fresh = table
            .sample(3, 5, &mut ChaCha8Rng::seed_from_u64(4))
            .unwrap();
        let mut reused = table
            .sample(16, 2, &mut ChaCha8Rng::seed_from_u64(5))
            .unwrap();
        table
            .sample_into(
                &mut reused,
                3,
                5,
                &mut ChaCha8Rng::seed_from_u64(4),
                Duration::ZERO,
            )
            .unwrap();
        assert_eq!(reused, fresh);
    }

    #[test]
    fn stats_count_episodes_and_report_rates() {
        let table = free_table(1000);
        for chunk in stream_chunks(1, 0, 8, &[20, 30]) {
            table.insert(chunk).unwrap();
        }
        table
            .sample(2, 4, &mut ChaCha8Rng::seed_from_u64(4))
            .unwrap();
        let stats = table.stats();
        assert_eq!((stats.steps, stats.chunks, stats.episodes), (50, 7, 2));
        assert_eq!(
            (
                stats.inserted_steps,
                stats.sampled_steps,
                stats.sampled_sequences,
                stats.sampled_batches
            ),
            (50, 8, 2, 1)
        );
        assert!(stats.insert_steps_per_sec > 0.0 && stats.sample_steps_per_sec > 0.0);
    }

    #[test]
    fn bad_sample_requests_are_refused_up_front() {
        let table = table(1000, 4.0, 8, 8.0);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        assert!(matches!(
            table.sample(0, 4, &mut rng),
            Err(TableError::InvalidRequest { .. })
        ));
        let err = table.sample(4, 5, &mut rng).unwrap_err(); // 20 steps > 2 x tolerance
        assert!(
            err.to_string().contains("raise tolerance to at least 10"),
            "{err}"
        );
    }
}
