//! The run directory's checkpoints: `checkpoints/step-<update>.ckpt`, newest kept, oldest
//! pruned, and the newest found again on start (resume).
//!
//! Each file is written by `Agent::save`, which writes a temporary file, fsyncs and renames,
//! so a crash never leaves a torn checkpoint under a final name; leftover `*.tmp` files are
//! ignored (and removed by the next prune).

use std::path::{Path, PathBuf};

use thiserror::Error;

#[derive(Debug, Error)]
pub enum CheckpointDirError {
    #[error("checkpoint directory {path}: cannot {action}: {source}")]
    Io {
        action: &'static str,
        path: PathBuf,
        source: std::io::Error,
    },
}

/// The checkpoints of one run.
#[derive(Clone, Debug)]
pub struct CheckpointDir {
    dir: PathBuf,
    keep: usize,
}

const PREFIX: &str = "step-";
const SUFFIX: &str = ".ckpt";

impl CheckpointDir {
    /// Creates `dir` if needed; `keep` (>= 1) checkpoints survive each prune.
    pub fn open(dir: &Path, keep: usize) -> Result<CheckpointDir, CheckpointDirError> {
        std::fs::create_dir_all(dir).map_err(|source| CheckpointDirError::Io {
            action: "create",
            path: dir.to_path_buf(),
            source,
        })?;
        Ok(CheckpointDir {
            dir: dir.to_path_buf(),
            keep: keep.max(1),
        })
    }

    /// Where the checkpoint of update `step` goes.
    pub fn path_for(&self, step: u64) -> PathBuf {
        self.dir.join(format!("{PREFIX}{step:010}{SUFFIX}"))
    }

    /// Every finished checkpoint, oldest first, with its step.
    pub fn list(&self) -> Result<Vec<(u64, PathBuf)>, CheckpointDirError> {
        let entries = std::fs::read_dir(&self.dir).map_err(|source| CheckpointDirError::Io {
            action: "list",
            path: self.dir.clone(),
            source,
        })?;
        let mut found: Vec<(u64, PathBuf)> = entries
            .filter_map(Result::ok)
            .filter_map(|entry| {
                let name = entry.file_name().into_string().ok()?;
                let step = name
                    .strip_prefix(PREFIX)?
                    .strip_suffix(SUFFIX)?
                    .parse()
                    .ok()?;
                Some((step, entry.path()))
            })
            .collect();
        found.sort();
        Ok(found)
    }

    /// The newest checkpoint, if any.
    pub fn latest(&self) -> Result<Option<(u64, PathBuf)>, CheckpointDirError> {
        Ok(self.list()?.pop())
    }

    /// Deletes all but the newest `keep` checkpoints and any leftover temporary files.
    pub fn prune(&self) -> Result<usize, CheckpointDirError> {
        let all = self.list()?;
        let mut removed = 0;
        let old = all.len().saturating_sub(self.keep);
        let leftovers = std::fs::read_dir(&self.dir)
            .into_iter()
            .flatten()
            .filter_map(Result::ok)
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|e| e == "tmp"));
        for path in all.into_iter().take(old).map(|(_, p)| p).chain(leftovers) {
            std::fs::remove_file(&path).map_err(|source| CheckpointDirError::Io {
                action: "remove an old checkpoint",
                path: path.clone(),
                source,
            })?;
            removed += 1;
        }
        Ok(removed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latest_is_the_highest_step_and_prune_keeps_the_newest() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = CheckpointDir::open(&tmp.path().join("checkpoints"), 2).unwrap();
        assert_eq!(dir.latest().unwrap(), None);
        for step in [5u64, 100, 20] {
            std::fs::write(dir.path_for(step), b"x").unwrap();
        }
        std::fs::write(
            tmp.path().join("checkpoints/step-0000000200.ckpt.tmp"),
            b"torn",
        )
        .unwrap();
        std::fs::write(tmp.path().join("checkpoints/notes.txt"), b"kept").unwrap();
        assert_eq!(dir.latest().unwrap().unwrap().0, 100);
        assert_eq!(dir.prune().unwrap(), 2); // step 5 and the .tmp
        let steps: Vec<u64> = dir.list().unwrap().into_iter().map(|(s, _)| s).collect();
        assert_eq!(steps, vec![20, 100]);
        assert!(tmp.path().join("checkpoints/notes.txt").exists());
    }
}
