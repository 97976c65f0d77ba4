//! Helpers of the `Agent` API tests of both agents: varied batches and observations,
//! temporary directories, and checkpoint snapshots to compare components bit for bit.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use hrl_agent::{Agent, Batch, Obs};

/// A batch with varied content: moving blobs in the images, rewards, an episode boundary.
pub fn batch(b: usize, t: usize, salt: u32) -> Batch {
    let mut batch = Batch::zeros(b, t, 3, 2);
    for (i, px) in batch.image.iter_mut().enumerate() {
        *px = ((i as u32).wrapping_mul(2654435761).wrapping_add(salt) >> 24) as u8;
    }
    for (i, v) in batch.proprio.iter_mut().enumerate() {
        *v = ((i as f32) * 0.1 + salt as f32).sin();
    }
    for (i, v) in batch.action.iter_mut().enumerate() {
        *v = ((i as f32) * 0.7 + salt as f32).cos();
    }
    for (i, v) in batch.reward.iter_mut().enumerate() {
        *v = ((i % 5) as f32) * 0.5;
    }
    batch.is_first[t / 2] = 1;
    batch.is_terminal[t / 2 - 1] = 1;
    batch.is_last[t / 2 - 1] = 1;
    for row in 0..b {
        for step in 0..t {
            if batch.is_first[row * t + step] == 1 {
                batch.action[(row * t + step) * 2] = 0.0;
                batch.action[(row * t + step) * 2 + 1] = 0.0;
            }
        }
    }
    batch
}

pub struct TempDir(PathBuf);

impl TempDir {
    pub fn new(name: &str) -> TempDir {
        let dir = std::env::temp_dir().join(format!("hrl-agent-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        TempDir(dir)
    }
    pub fn path(&self, file: &str) -> PathBuf {
        self.0.join(file)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Every tensor of a checkpoint, by name, as raw bytes.
pub fn tensors_of(path: &Path) -> BTreeMap<String, Vec<u8>> {
    let bytes = std::fs::read(path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    st.tensors()
        .into_iter()
        .map(|(name, view)| (name, view.data().to_vec()))
        .collect()
}

pub fn snapshot(agent: &dyn Agent, dir: &TempDir, name: &str) -> BTreeMap<String, Vec<u8>> {
    let path = dir.path(name);
    agent.save(&path).unwrap();
    tensors_of(&path)
}

/// Names with `prefix` whose bytes differ between two snapshots, and how many have it.
pub fn changed(
    before: &BTreeMap<String, Vec<u8>>,
    after: &BTreeMap<String, Vec<u8>>,
    prefix: &str,
) -> (usize, usize) {
    let names: Vec<_> = before.keys().filter(|n| n.starts_with(prefix)).collect();
    let changed = names.iter().filter(|n| before[**n] != after[**n]).count();
    (changed, names.len())
}

pub fn assert_unchanged(
    agent: &dyn Agent,
    dir: &TempDir,
    before: &BTreeMap<String, Vec<u8>>,
    step: u64,
) {
    assert_eq!(&snapshot(agent, dir, "check.ckpt"), before, "agent changed");
    assert_eq!(agent.step(), step);
}

pub fn obs(n: usize, salt: u8, first: u8) -> Obs {
    Obs {
        n,
        image: (0..n * 64 * 64 * 3)
            .map(|i| (i as u8).wrapping_mul(31).wrapping_add(salt))
            .collect(),
        proprio: (0..n * 3).map(|i| i as f32 * 0.1).collect(),
        reward: vec![0.5; n],
        is_first: vec![first; n],
    }
}
