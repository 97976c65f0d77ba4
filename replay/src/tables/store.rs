//! The chunks a table holds, in arrival order, and how their steps link into episodes.
//!
//! Why this exists: the sampler, the remover and the batch copy all need the same view of
//! the stored steps: a global step index for uniform picks, which chunk directly follows
//! which in the same env (so sequences stitch across chunk boundaries), and where episodes
//! break. Keeping that view here lets each policy stay a small, separate type.
//!
//! Invariants:
//! - Chunks are kept oldest first and leave only from the front (FIFO storage; the log's
//!   whole-segment eviction relies on the same order).
//! - `next` of a chunk points to the chunk of the same (actor, env) stream whose
//!   `first_env_step` is this chunk's `first_env_step + steps`, when that chunk is stored.
//!   A successor is always newer, so it is evicted after its predecessor and a link never
//!   dangles.
//! - Two consecutive steps belong to the same run of an episode iff the first is not
//!   `is_last`, the second is not `is_first`, and their `episode_id`s are equal.

use std::collections::{HashMap, VecDeque};
use std::sync::Arc;

use crate::chunk::Chunk;

/// A stored chunk and its place among the others.
#[derive(Debug, Clone)]
pub struct StoredChunk {
    pub chunk: Arc<Chunk>,
    /// Global index of this chunk's first step among all steps ever stored in this table.
    pub first_step: u64,
    /// Arrival index of the chunk that continues this one's env stream, if stored.
    pub next: Option<u64>,
}

/// One step: the arrival index of its chunk and its offset in the chunk.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StepRef {
    pub chunk: u64,
    pub offset: usize,
}

/// A contiguous run of steps inside one chunk: the unit the batch copy works in.
#[derive(Debug, Clone)]
pub struct Span {
    pub chunk: Arc<Chunk>,
    pub offset: usize,
    pub len: usize,
}

/// The stored chunks of one table (see the module doc).
#[derive(Debug, Default)]
pub struct ChunkStore {
    chunks: VecDeque<StoredChunk>,
    /// Arrival index of `chunks[0]`.
    first_index: u64,
    /// Global step index of the first step of `chunks[0]`.
    first_step: u64,
    steps: u64,
    latest_by_stream: HashMap<(u64, u32), u64>,
    episode_steps: HashMap<(u64, u32, u64), u64>,
}

/// Whether step `i` of `a` is followed, in the same episode, by step `j` of `b`.
pub fn continues(a: &Chunk, i: usize, b: &Chunk, j: usize) -> bool {
    a.is_last[i] == 0 && b.is_first[j] == 0 && a.episode_id[i] == b.episode_id[j]
}

impl ChunkStore {
    /// Stored steps.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Stored chunks.
    pub fn chunks(&self) -> usize {
        self.chunks.len()
    }

    /// Distinct (actor, env, episode id) among the stored steps.
    pub fn episodes(&self) -> usize {
        self.episode_steps.len()
    }

    /// Arrival index of the oldest stored chunk (the next one to be evicted).
    pub fn first_index(&self) -> u64 {
        self.first_index
    }

    /// The chunk with this arrival index, if still stored.
    pub fn get(&self, index: u64) -> Option<&StoredChunk> {
        let position = index.checked_sub(self.first_index)?;
        self.chunks.get(usize::try_from(position).ok()?)
    }

    /// Stored chunks, oldest first, with their arrival indices.
    pub fn iter(&self) -> impl DoubleEndedIterator<Item = (u64, &StoredChunk)> + ExactSizeIterator {
        self.chunks
            .iter()
            .enumerate()
            .map(|(k, c)| (self.first_index + k as u64, c))
    }

    /// The step at position `n` (0-based, oldest first) among the stored steps.
    pub fn locate(&self, n: u64) -> Option<StepRef> {
        if n >= self.steps {
            return None;
        }
        let global = self.first_step + n;
        let position = self.chunks.partition_point(|c| c.first_step <= global) - 1;
        let stored = &self.chunks[position];
        Some(StepRef {
            chunk: self.first_index + position as u64,
            offset: (global - stored.first_step) as usize,
        })
    }

    /// How many steps follow `start` in the same episode run, counting at most `limit`.
    /// Walks across linked chunks; costs O(limit).
    pub fn following(&self, start: StepRef, limit: usize) -> usize {
        let mut count = 0;
        let Some(mut stored) = self.get(start.chunk) else {
            return 0;
        };
        let mut offset = start.offset;
        loop {
            let chunk = &stored.chunk;
            while offset + 1 < chunk.steps() {
                if count >= limit || !continues(chunk, offset, chunk, offset + 1) {
                    return count;
                }
                offset += 1;
                count += 1;
            }
            if count >= limit {
                return count;
            }
            let Some(next) = stored.next.and_then(|n| self.get(n)) else {
                return count;
            };
            if !continues(chunk, offset, &next.chunk, 0) {
                return count;
            }
            stored = next;
            offset = 0;
            count += 1;
        }
    }

    /// The spans holding `len` steps from `start` on, following links. The caller has
    /// checked with [`ChunkStore::following`] that `len - 1` steps follow `start`.
    pub fn spans(&self, start: StepRef, len: usize) -> Vec<Span> {
        let mut out = Vec::with_capacity(2);
        let mut left = len;
        let mut index = Some(start.chunk);
        let mut offset = start.offset;
        while left > 0 {
            let stored = index
                .and_then(|i| self.get(i))
                .expect("spans called past the end of a run");
            let take = left.min(stored.chunk.steps() - offset);
            out.push(Span {
                chunk: Arc::clone(&stored.chunk),
                offset,
                len: take,
            });
            left -= take;
            index = stored.next;
            offset = 0;
        }
        out
    }

    /// Adds a chunk as the newest; links it to its stream predecessor if that directly
    /// precedes it.
    pub(crate) fn push(&mut self, chunk: Arc<Chunk>) {
        let index = self.first_index + self.chunks.len() as u64;
        let stream = (chunk.actor_id, chunk.env_index);
        if let Some(&previous) = self.latest_by_stream.get(&stream) {
            let position = (previous - self.first_index) as usize;
            if let Some(stored) = self.chunks.get_mut(position) {
                let end = stored
                    .chunk
                    .first_env_step
                    .checked_add(stored.chunk.steps() as u64);
                if end == Some(chunk.first_env_step) {
                    stored.next = Some(index);
                }
            }
        }
        self.latest_by_stream.insert(stream, index);
        for (episode, steps) in episode_runs(&chunk) {
            *self
                .episode_steps
                .entry((chunk.actor_id, chunk.env_index, episode))
                .or_default() += steps;
        }
        let first_step = self.first_step + self.steps;
        self.steps += chunk.steps() as u64;
        self.chunks.push_back(StoredChunk {
            chunk,
            first_step,
            next: None,
        });
    }

    /// Removes and returns the oldest chunk.
    pub(crate) fn pop_oldest(&mut self) -> Option<Arc<Chunk>> {
        let stored = self.chunks.pop_front()?;
        let chunk = stored.chunk;
        let stream = (chunk.actor_id, chunk.env_index);
        if self.latest_by_stream.get(&stream) == Some(&self.first_index) {
            self.latest_by_stream.remove(&stream);
        }
        for (episode, steps) in episode_runs(&chunk) {
            let key = (chunk.actor_id, chunk.env_index, episode);
            if let Some(count) = self.episode_steps.get_mut(&key) {
                *count -= steps;
                if *count == 0 {
                    self.episode_steps.remove(&key);
                }
            }
        }
        self.first_index += 1;
        self.first_step += chunk.steps() as u64;
        self.steps -= chunk.steps() as u64;
        Some(chunk)
    }
}

/// (episode id, steps) for each run of equal episode ids in the chunk.
fn episode_runs(chunk: &Chunk) -> Vec<(u64, u64)> {
    let mut runs: Vec<(u64, u64)> = Vec::new();
    for &id in &chunk.episode_id {
        match runs.last_mut() {
            Some((last, n)) if *last == id => *n += 1,
            _ => runs.push((id, 1)),
        }
    }
    runs
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::chunk::tests::test_chunk;

    #[test]
    fn locate_maps_step_positions_across_chunks_and_after_eviction() {
        let mut store = ChunkStore::default();
        for s in 0..3 {
            store.push(Arc::new(test_chunk(1, s, 4, 0, 1)));
        }
        assert_eq!(
            store.locate(0),
            Some(StepRef {
                chunk: 0,
                offset: 0
            })
        );
        assert_eq!(
            store.locate(5),
            Some(StepRef {
                chunk: 1,
                offset: 1
            })
        );
        assert_eq!(
            store.locate(11),
            Some(StepRef {
                chunk: 2,
                offset: 3
            })
        );
        assert_eq!(store.locate(12), None);
        store.pop_oldest();
        assert_eq!(store.steps(), 8);
        assert_eq!(
            store.locate(0),
            Some(StepRef {
                chunk: 1,
                offset: 0
            })
        );
        assert_eq!(
            store.locate(7),
            Some(StepRef {
                chunk: 2,
                offset: 3
            })
        );
    }

    #[test]
    fn adjacent_chunks_of_one_stream_link_and_a_gap_does_not() {
        let mut store = ChunkStore::default();
        store.push(Arc::new(test_chunk(1, 0, 4, 0, 1))); // steps 0..4
        store.push(Arc::new(test_chunk(2, 0, 4, 0, 1))); // another actor
        store.push(Arc::new(test_chunk(1, 1, 4, 0, 1))); // steps 4..8 of actor 1
        store.push(Arc::new(test_chunk(1, 3, 4, 0, 1))); // steps 12..16: chunk 2 is missing
        assert_eq!(store.get(0).unwrap().next, Some(2));
        assert_eq!(store.get(1).unwrap().next, None);
        assert_eq!(store.get(2).unwrap().next, None);
        assert_eq!(
            store.following(
                StepRef {
                    chunk: 0,
                    offset: 1
                },
                100
            ),
            6
        );
        assert_eq!(
            store.following(
                StepRef {
                    chunk: 0,
                    offset: 1
                },
                3
            ),
            3
        );
    }

    #[test]
    fn episode_boundaries_stop_a_run_and_episodes_are_counted() {
        let mut a = test_chunk(1, 0, 4, 0, 1);
        a.episode_id = vec![5, 5, 6, 6];
        a.is_last[1] = 1;
        a.is_first[2] = 1;
        let mut store = ChunkStore::default();
        store.push(Arc::new(a));
        assert_eq!(
            store.following(
                StepRef {
                    chunk: 0,
                    offset: 0
                },
                10
            ),
            1
        );
        assert_eq!(
            store.following(
                StepRef {
                    chunk: 0,
                    offset: 2
                },
                10
            ),
            1
        );
        assert_eq!(store.episodes(), 2);
        store.pop_oldest();
        assert_eq!(store.episodes(), 0);
    }
}
