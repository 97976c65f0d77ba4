//! Removers: when stored chunks leave a table.
//!
//! Why this exists: capacity is a policy of its own (Reverb's "remover"), separate from how
//! sequences are sampled and how fast. The store keeps chunks in arrival order and drops only
//! the oldest, which is what FIFO and the log's whole-segment eviction both need; a remover
//! decides *when* the oldest chunk must go.

use crate::store::ChunkStore;

/// Decides eviction of the oldest stored chunk.
pub trait Remover: Send + std::fmt::Debug {
    /// Whether a chunk of `steps` steps can be held at all (else inserting it is refused).
    fn can_hold(&self, steps: usize) -> bool;
    /// Whether the oldest chunk must be evicted now, given what is stored.
    fn must_evict_oldest(&self, store: &ChunkStore) -> bool;
}

/// First in, first out at `max_steps`: after an insert, whole oldest chunks are evicted until
/// at most `max_steps` steps remain, so the table keeps the newest data it has room for.
#[derive(Debug, Clone)]
pub struct FifoRemover {
    pub max_steps: u64,
}

impl Remover for FifoRemover {
    fn can_hold(&self, steps: usize) -> bool {
        steps as u64 <= self.max_steps
    }

    fn must_evict_oldest(&self, store: &ChunkStore) -> bool {
        store.steps() > self.max_steps
    }
}
