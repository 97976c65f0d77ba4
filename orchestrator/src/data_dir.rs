//! The orchestrator's data directory, held for as long as the orchestrator runs.
//!
//! [`DataDir::open`] creates the directory, resolves it to an absolute canonical path (the
//! jobs' processes run in their own working directories, so a relative `data_dir` would
//! name a different place for each of them), and takes an exclusive lock on
//! `<data_dir>/orchestrator.lock`. A second orchestrator on the same directory is refused
//! before it touches the store: on start an orchestrator marks the jobs a previous run left
//! unfinished as FAILED, which would fail the jobs of the one still running. The lock is
//! the kernel's (`flock`), so it goes with the process however the process ends; the pid in
//! the file is only there for the error message.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

use thiserror::Error;

/// The lock file's name inside the data directory.
pub const LOCK_FILE: &str = "orchestrator.lock";

#[derive(Debug, Error)]
pub enum DataDirError {
    #[error("data_dir {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(
        "data_dir {path} is in use by another hrl-orchestrator (pid {holder}, lock {lock}); \
         stop it first, or give this one another data_dir"
    )]
    InUse {
        path: PathBuf,
        lock: PathBuf,
        holder: String,
    },
}

/// An open, locked data directory; the lock is released when this is dropped.
#[derive(Debug)]
pub struct DataDir {
    path: PathBuf,
    _lock: File,
}

impl DataDir {
    /// Creates `path` if needed, canonicalises it and locks it; `InUse` if another process
    /// (or another `DataDir` of this one) holds it.
    pub fn open(path: &Path) -> Result<DataDir, DataDirError> {
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| DataDirError::Io { path, source }
        };
        std::fs::create_dir_all(path).map_err(io(path))?;
        let path = std::fs::canonicalize(path).map_err(io(path))?;
        let lock_path = path.join(LOCK_FILE);
        let mut lock = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&lock_path)
            .map_err(io(&lock_path))?;
        match lock.try_lock() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                let mut holder = String::new();
                let _ = lock.read_to_string(&mut holder);
                let holder = holder.trim();
                return Err(DataDirError::InUse {
                    path,
                    lock: lock_path,
                    holder: if holder.is_empty() {
                        "unknown".into()
                    } else {
                        holder.into()
                    },
                });
            }
            Err(TryLockError::Error(source)) => {
                return Err(DataDirError::Io {
                    path: lock_path,
                    source,
                })
            }
        }
        let record = |lock: &mut File| -> std::io::Result<()> {
            lock.set_len(0)?;
            lock.rewind()?;
            writeln!(lock, "{}", std::process::id())?;
            lock.sync_all()
        };
        record(&mut lock).map_err(io(&lock_path))?;
        Ok(DataDir { path, _lock: lock })
    }

    /// The absolute, canonical path.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_relative_dir_becomes_absolute_and_a_second_holder_is_refused_until_the_first_goes() {
        let tmp = tempfile::tempdir().unwrap();
        let nested = tmp.path().join("a/../data");
        let first = DataDir::open(&nested).unwrap();
        assert!(first.path().is_absolute());
        assert_eq!(
            first.path(),
            std::fs::canonicalize(tmp.path()).unwrap().join("data")
        );
        let lock_text = std::fs::read_to_string(first.path().join(LOCK_FILE)).unwrap();
        assert_eq!(lock_text.trim(), std::process::id().to_string());

        let e = DataDir::open(&tmp.path().join("data")).unwrap_err();
        let DataDirError::InUse { holder, .. } = &e else {
            panic!("expected InUse, got {e}");
        };
        assert_eq!(holder, &std::process::id().to_string());
        assert!(
            e.to_string().contains("in use by another hrl-orchestrator"),
            "{e}"
        );

        drop(first);
        let again = DataDir::open(&tmp.path().join("data")).unwrap();
        assert!(again.path().join(LOCK_FILE).is_file());
    }
}
