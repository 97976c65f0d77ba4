//! Samplers: which stored sequences a batch is made of.
//!
//! Why this exists: Reverb keeps "how to pick" apart from "how to store" and "how fast";
//! a table is a composition of a [`Sampler`], a remover and a rate limiter. Here the one
//! sampler DESIGN.md asks for is [`UniformSampler`].

use rand::{Rng, RngCore};

use crate::store::{continues, ChunkStore, StepRef};

/// Picks the start of a sequence of `seq_len` steps among the stored ones.
pub trait Sampler: Send + std::fmt::Debug {
    /// A start step with `seq_len - 1` steps following it in the same episode, or `None`
    /// when the store holds no such step.
    fn sample_start(
        &mut self,
        store: &ChunkStore,
        seq_len: usize,
        rng: &mut dyn RngCore,
    ) -> Option<StepRef>;
}

/// Uniform over all valid start steps: every stored step that has `seq_len - 1` following
/// steps in the same episode (possibly in later chunks of the same env) is equally likely.
///
/// Mechanism: pick a stored step uniformly and accept it if it is a valid start (O(seq_len));
/// after [`UniformSampler::MAX_REJECTIONS`] misses in a row (a table of short episodes), count
/// the valid starts exactly in one O(stored steps) pass and pick among them. Both paths draw
/// from the same uniform distribution over valid starts, so mixing them keeps it uniform.
#[derive(Debug, Default, Clone)]
pub struct UniformSampler;

impl UniformSampler {
    pub const MAX_REJECTIONS: usize = 32;
}

impl Sampler for UniformSampler {
    fn sample_start(
        &mut self,
        store: &ChunkStore,
        seq_len: usize,
        rng: &mut dyn RngCore,
    ) -> Option<StepRef> {
        if store.steps() == 0 || seq_len == 0 {
            return None;
        }
        let need = seq_len - 1;
        for _ in 0..Self::MAX_REJECTIONS {
            let step = store.locate(rng.gen_range(0..store.steps()))?;
            if store.following(step, need) >= need {
                return Some(step);
            }
        }
        exact_uniform_start(store, need, rng)
    }
}

/// Counts, for every stored step, the steps following it in its run (newest chunk first, so
/// each chunk's successor is done before it), then picks one valid start uniformly.
fn exact_uniform_start(store: &ChunkStore, need: usize, rng: &mut dyn RngCore) -> Option<StepRef> {
    let n = store.chunks();
    let first = store.first_index();
    // following[k]: steps following step 0 of chunk k in its run.
    let mut head_following = vec![0usize; n];
    let mut valid = vec![0u64; n];
    let mut scratch = Vec::new();
    for (index, stored) in store.iter().rev() {
        let k = (index - first) as usize;
        following_within(store, index, &head_following, &mut scratch);
        head_following[k] = scratch[0];
        valid[k] = scratch.iter().filter(|&&f| f >= need).count() as u64;
        debug_assert!(stored.chunk.steps() == scratch.len());
    }
    let total: u64 = valid.iter().sum();
    if total == 0 {
        return None;
    }
    let mut pick = rng.gen_range(0..total);
    let k = valid.iter().position(|&v| {
        if pick < v {
            true
        } else {
            pick -= v;
            false
        }
    })?;
    let index = first + k as u64;
    following_within(store, index, &head_following, &mut scratch);
    let offset = scratch
        .iter()
        .enumerate()
        .filter(|(_, &f)| f >= need)
        .nth(pick as usize)?
        .0;
    Some(StepRef {
        chunk: index,
        offset,
    })
}

/// `out[i]` = steps following step i of chunk `index` in its run, given the successor's
/// `head_following` (already computed, as the successor is newer).
fn following_within(
    store: &ChunkStore,
    index: u64,
    head_following: &[usize],
    out: &mut Vec<usize>,
) {
    let stored = store.get(index).expect("index from store.iter()");
    let chunk = &stored.chunk;
    let c = chunk.steps();
    out.clear();
    out.resize(c, 0);
    let mut following = match stored.next.and_then(|n| store.get(n).map(|s| (n, s))) {
        Some((n, next)) if continues(chunk, c - 1, &next.chunk, 0) => {
            1 + head_following[(n - store.first_index()) as usize]
        }
        _ => 0,
    };
    out[c - 1] = following;
    for i in (0..c - 1).rev() {
        following = if continues(chunk, i, chunk, i + 1) {
            following + 1
        } else {
            0
        };
        out[i] = following;
    }
}

#[cfg(test)]
mod tests {
    use std::collections::HashMap;
    use std::sync::Arc;

    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::chunk::tests::test_chunk;

    /// Episodes of 3 steps: for seq_len 3 only their first steps are valid starts. Both the
    /// rejection path and the exact path must pick each of them about equally often and
    /// never anything else.
    #[test]
    fn both_paths_pick_only_valid_starts_each_about_equally_often() {
        let mut store = ChunkStore::default();
        for s in 0..4 {
            let mut chunk = test_chunk(1, s, 6, 0, 1);
            chunk.episode_id = vec![2 * s, 2 * s, 2 * s, 2 * s + 1, 2 * s + 1, 2 * s + 1];
            chunk.is_first = vec![1, 0, 0, 1, 0, 0];
            chunk.is_last = vec![0, 0, 1, 0, 0, 1];
            store.push(Arc::new(chunk));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for exact in [false, true] {
            let mut counts: HashMap<(u64, usize), u32> = HashMap::new();
            for _ in 0..8000 {
                let s = if exact {
                    exact_uniform_start(&store, 2, &mut rng)
                } else {
                    UniformSampler.sample_start(&store, 3, &mut rng)
                };
                let s = s.unwrap();
                *counts.entry((s.chunk, s.offset)).or_default() += 1;
            }
            // Valid starts: offsets 0 and 3 of each of the 4 chunks.
            assert_eq!(counts.len(), 8, "exact path: {exact}");
            for ((_, offset), n) in &counts {
                assert!(*offset == 0 || *offset == 3);
                assert!(
                    (800..1200).contains(n),
                    "count {n} far from 1000 (exact path: {exact})"
                );
            }
        }
        assert_eq!(
            exact_uniform_start(&store, 3, &mut rng),
            None,
            "no run has 4 steps"
        );
    }

    #[test]
    fn no_valid_start_gives_none() {
        let mut store = ChunkStore::default();
        store.push(Arc::new(test_chunk(1, 0, 4, 0, 1)));
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        assert!(UniformSampler.sample_start(&store, 5, &mut rng).is_none());
        assert_eq!(
            UniformSampler.sample_start(&store, 4, &mut rng),
            Some(StepRef {
                chunk: 0,
                offset: 0
            })
        );
    }
}
