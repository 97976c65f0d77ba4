//! The durable segment log: where a chunk is written before replay acknowledges it.
//!
//! Why this exists: DESIGN.md promises that an acknowledged chunk survives a crash of the
//! replay process. Tables live in memory; this log is what they are rebuilt from on start.
//!
//! A log is a directory of append-only segment files `seg-<first record id, 20 digits>.log`.
//! Record ids count every record ever appended to the log, so the file names sort in append
//! order and a missing file in the middle is detectable. Each record is
//!
//! ```text
//! u32 payload length (LE, > 0) | u32 CRC32C of the payload (LE) | payload
//! ```
//!
//! and the payload is an encoded chunk (see `chunk.rs`). The log itself knows nothing of chunks.
//!
//! Durability: [`SegmentLog::append`] returns after the record has been written to the file
//! (the OS page cache), so a killed process loses nothing it acknowledged. [`FsyncPolicy`]
//! decides how much a *machine* crash may lose: `Always` fsyncs every record, `EveryN(n)` at
//! most the last n - 1 records, `Never` whatever the OS had not yet written back.
//!
//! Recovery on open: segments are read in order and every record is handed to the caller.
//! A torn tail (a partial last record, or a bad record in the last segment followed by nothing
//! but zeros, as a crash mid-append leaves) is truncated off and reported in [`Recovery`].
//! Anything else that is wrong (a bad record followed by more data,
//! a damaged record in an older segment, a missing segment) is a [`LogError`] naming the file
//! and offset: it is not a torn write, and silently dropping acknowledged records after it
//! would break the durability promise.
//!
//! Eviction drops whole oldest segments ([`SegmentLog::drop_oldest_segment`]), never part of
//! one. A `LOCK` file held with an exclusive lock keeps a second process off the directory.

use std::collections::VecDeque;
use std::fs::{self, File, OpenOptions};
use std::io::{self, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

const RECORD_HEADER_BYTES: u64 = 8;
const SEGMENT_PREFIX: &str = "seg-";
const SEGMENT_SUFFIX: &str = ".log";
const LOCK_FILE: &str = "LOCK";

/// When appended records are forced to stable storage (fsync).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum FsyncPolicy {
    /// fsync after every record: nothing acknowledged is lost even if the machine dies.
    Always,
    /// fsync after every n-th record, and when a segment is closed.
    EveryN(u64),
    /// Leave write-back to the OS; a process crash still loses nothing acknowledged.
    Never,
}

/// The position of a record in the log: the number of records appended before it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct RecordId(pub u64);

/// How the log writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LogOptions {
    /// A segment is closed and a new one started once a record would take it past this size.
    pub segment_bytes: u64,
    pub fsync: FsyncPolicy,
}

/// One segment file as the log sees it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SegmentInfo {
    pub path: PathBuf,
    pub first: RecordId,
    pub records: u64,
    pub bytes: u64,
}

/// What opening the log found.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Recovery {
    /// Records read back and handed to the caller.
    pub records: u64,
    /// Segment files read.
    pub segments: usize,
    /// Bytes cut off the end of the last segment (0 when the log ended cleanly).
    pub truncated_bytes: u64,
    /// The file and offset where the torn tail began, when there was one.
    pub truncated_at: Option<(PathBuf, u64)>,
}

/// What went wrong with the log. Every variant names the file, and offset where it applies.
#[derive(Debug, Error)]
pub enum LogError {
    #[error("log I/O on {path}: {source}")]
    Io { path: PathBuf, source: io::Error },
    #[error(
        "log directory {dir} is in use by another process (its LOCK file is held); \
         stop that process or point this one at another directory"
    )]
    Locked { dir: PathBuf },
    #[error(
        "corrupt log record in {path} at offset {offset}: {detail}; this is not a torn tail \
         (more data follows or the segment is not the last), so it needs a person: move the \
         file aside to start without it, or restore it"
    )]
    Corrupt {
        path: PathBuf,
        offset: u64,
        detail: String,
    },
    #[error(
        "log segments out of order: {path} starts at record {found} but the segment before it \
         ends at record {expected}; a segment file is missing or was renamed"
    )]
    Gap {
        path: PathBuf,
        expected: u64,
        found: u64,
    },
    #[error("file name {path} starts with 'seg-' but is not seg-<number>.log; move it out of the log directory")]
    BadSegmentName { path: PathBuf },
    #[error("log record of {bytes} bytes cannot be stored: records are 1 byte to 4 GiB - 1")]
    BadRecordSize { bytes: usize },
    #[error("segment_bytes is {segment_bytes}; it must be at least {minimum}")]
    BadOptions { segment_bytes: u64, minimum: u64 },
    #[error(
        "the log at {dir} stopped accepting appends after an earlier write failure that could not be \
         rolled back ({detail}); restart the process to recover from the log on disk"
    )]
    Poisoned { dir: PathBuf, detail: String },
}

/// Smallest accepted `segment_bytes`; anything below only makes one segment per record.
pub const MIN_SEGMENT_BYTES: u64 = 4096;

/// An open, append-only segment log (see the module doc).
#[derive(Debug)]
pub struct SegmentLog {
    dir: PathBuf,
    options: LogOptions,
    segments: VecDeque<SegmentInfo>,
    active: File,
    next_id: RecordId,
    unsynced: u64,
    poisoned: Option<String>,
    _lock: File,
}

impl SegmentLog {
    /// Opens (creating if needed) the log in `dir`, hands every stored record to `visit` in
    /// append order, cuts a torn tail, and returns the log ready to append after the last
    /// good record.
    ///
    /// `visit` may refuse a record by returning an error; opening then stops with that error
    /// and nothing is truncated or written.
    pub fn open<E: From<LogError>>(
        dir: &Path,
        options: LogOptions,
        mut visit: impl FnMut(RecordId, &[u8]) -> Result<(), E>,
    ) -> Result<(SegmentLog, Recovery), E> {
        if options.segment_bytes < MIN_SEGMENT_BYTES {
            return Err(LogError::BadOptions {
                segment_bytes: options.segment_bytes,
                minimum: MIN_SEGMENT_BYTES,
            }
            .into());
        }
        fs::create_dir_all(dir).map_err(io_at(dir))?;
        let lock = lock_dir(dir)?;
        let files = list_segments(dir)?;

        let mut recovery = Recovery {
            segments: files.len(),
            ..Recovery::default()
        };
        let mut segments = VecDeque::with_capacity(files.len());
        let mut next_id = files.first().map_or(0, |(first, _)| *first);
        let mut payload = Vec::new();
        for (index, (first, path)) in files.iter().enumerate() {
            if *first != next_id {
                return Err(LogError::Gap {
                    path: path.clone(),
                    expected: next_id,
                    found: *first,
                }
                .into());
            }
            let is_last = index + 1 == files.len();
            let mut file = File::open(path).map_err(io_at(path))?;
            let file_len = file.metadata().map_err(io_at(path))?.len();
            let mut offset = 0u64;
            let mut records = 0u64;
            while offset < file_len {
                match read_record(&mut file, path, offset, file_len, &mut payload)? {
                    RecordRead::Good { next_offset } => {
                        visit(RecordId(next_id), &payload)?;
                        next_id += 1;
                        records += 1;
                        offset = next_offset;
                    }
                    RecordRead::Bad {
                        detail,
                        reaches_end,
                    } => {
                        if is_last && reaches_end {
                            recovery.truncated_bytes = file_len - offset;
                            recovery.truncated_at = Some((path.clone(), offset));
                            break;
                        }
                        return Err(LogError::Corrupt {
                            path: path.clone(),
                            offset,
                            detail,
                        }
                        .into());
                    }
                }
            }
            recovery.records += records;
            segments.push_back(SegmentInfo {
                path: path.clone(),
                first: RecordId(*first),
                records,
                bytes: offset,
            });
        }

        if let Some((path, offset)) = &recovery.truncated_at {
            let file = OpenOptions::new()
                .write(true)
                .open(path)
                .map_err(io_at(path))?;
            file.set_len(*offset).map_err(io_at(path))?;
            file.sync_all().map_err(io_at(path))?;
        }
        let active = match segments.back() {
            Some(last) => open_for_append(&last.path)?,
            None => {
                let info = new_segment_info(dir, RecordId(next_id));
                let file = create_segment(dir, &info.path)?;
                segments.push_back(info);
                file
            }
        };
        let log = SegmentLog {
            dir: dir.to_path_buf(),
            options,
            segments,
            active,
            next_id: RecordId(next_id),
            unsynced: 0,
            poisoned: None,
            _lock: lock,
        };
        Ok((log, recovery))
    }

    /// Appends one record; returns once it is written (and fsync'd as the policy says).
    /// This is the point where a chunk counts as acknowledged.
    ///
    /// On a failed write the partial record is cut off again, so the file never keeps a torn
    /// record in its middle; if even that fails, the log refuses further appends.
    pub fn append(&mut self, payload: &[u8]) -> Result<RecordId, LogError> {
        if let Some(detail) = &self.poisoned {
            return Err(LogError::Poisoned {
                dir: self.dir.clone(),
                detail: detail.clone(),
            });
        }
        let len = u32::try_from(payload.len()).ok().filter(|&l| l > 0).ok_or(
            LogError::BadRecordSize {
                bytes: payload.len(),
            },
        )?;
        let record_bytes = RECORD_HEADER_BYTES + payload.len() as u64;
        let active_bytes = self.segments.back().map_or(0, |s| s.bytes);
        if active_bytes > 0 && active_bytes + record_bytes > self.options.segment_bytes {
            self.roll()?;
        }

        let mut header = [0u8; RECORD_HEADER_BYTES as usize];
        header[..4].copy_from_slice(&len.to_le_bytes());
        header[4..].copy_from_slice(&crc32c::crc32c(payload).to_le_bytes());
        let segment = self
            .segments
            .back_mut()
            .expect("a log always has an active segment");
        let start = segment.bytes;
        let written = self
            .active
            .write_all(&header)
            .and_then(|()| self.active.write_all(payload));
        if let Err(source) = written {
            let rollback = self
                .active
                .set_len(start)
                .and_then(|()| self.active.seek(SeekFrom::Start(start)).map(|_| ()));
            if let Err(e) = rollback {
                self.poisoned = Some(format!(
                    "write failed: {source}; truncating back failed: {e}"
                ));
            }
            return Err(LogError::Io {
                path: segment.path.clone(),
                source,
            });
        }
        segment.bytes += record_bytes;
        segment.records += 1;
        let id = self.next_id;
        self.next_id.0 += 1;
        self.unsynced += 1;
        let due = match self.options.fsync {
            FsyncPolicy::Always => true,
            FsyncPolicy::EveryN(n) => self.unsynced >= n.max(1),
            FsyncPolicy::Never => false,
        };
        if due {
            self.sync()?;
        }
        Ok(id)
    }

    /// Forces everything appended so far to stable storage (used on graceful shutdown).
    pub fn sync(&mut self) -> Result<(), LogError> {
        let path = &self
            .segments
            .back()
            .expect("a log always has an active segment")
            .path;
        self.active.sync_data().map_err(io_at(path))?;
        self.unsynced = 0;
        Ok(())
    }

    /// Deletes the oldest segment file, unless it is the one being written. Returns what was
    /// dropped, or `None` when only the active segment is left.
    pub fn drop_oldest_segment(&mut self) -> Result<Option<SegmentInfo>, LogError> {
        if self.segments.len() < 2 {
            return Ok(None);
        }
        let oldest = self.segments.pop_front().expect("checked above");
        fs::remove_file(&oldest.path).map_err(io_at(&oldest.path))?;
        sync_dir(&self.dir)?;
        Ok(Some(oldest))
    }

    /// Segments from oldest to newest; the last one is being written.
    pub fn segments(&self) -> impl ExactSizeIterator<Item = &SegmentInfo> {
        self.segments.iter()
    }

    /// Records currently kept in the log's segments.
    pub fn records(&self) -> u64 {
        self.segments.iter().map(|s| s.records).sum()
    }

    /// Bytes currently kept in the log's segments.
    pub fn bytes(&self) -> u64 {
        self.segments.iter().map(|s| s.bytes).sum()
    }

    /// The id the next appended record will get.
    pub fn next_record_id(&self) -> RecordId {
        self.next_id
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Closes the active segment (fsync'd unless the policy is `Never`) and starts the next.
    fn roll(&mut self) -> Result<(), LogError> {
        if self.options.fsync != FsyncPolicy::Never {
            self.sync()?;
        }
        let info = new_segment_info(&self.dir, self.next_id);
        self.active = create_segment(&self.dir, &info.path)?;
        self.segments.push_back(info);
        Ok(())
    }
}

enum RecordRead {
    Good {
        next_offset: u64,
    },
    /// `reaches_end`: nothing but this damage (and zeros) follows, as after a torn append.
    Bad {
        detail: String,
        reaches_end: bool,
    },
}

/// Reads the record at `offset` into `payload`.
fn read_record(
    file: &mut File,
    path: &Path,
    offset: u64,
    file_len: u64,
    payload: &mut Vec<u8>,
) -> Result<RecordRead, LogError> {
    let remaining = file_len - offset;
    if remaining < RECORD_HEADER_BYTES {
        return Ok(RecordRead::Bad {
            detail: format!("{remaining} bytes left, less than a record header"),
            reaches_end: true,
        });
    }
    file.seek(SeekFrom::Start(offset)).map_err(io_at(path))?;
    let mut header = [0u8; RECORD_HEADER_BYTES as usize];
    file.read_exact(&mut header).map_err(io_at(path))?;
    let len = u32::from_le_bytes([header[0], header[1], header[2], header[3]]) as u64;
    let crc = u32::from_le_bytes([header[4], header[5], header[6], header[7]]);
    if len == 0 {
        let rest_is_zero = rest_is_zero(file, path, offset, file_len)?;
        return Ok(RecordRead::Bad {
            detail: "record length is 0".into(),
            reaches_end: rest_is_zero,
        });
    }
    if len > remaining - RECORD_HEADER_BYTES {
        return Ok(RecordRead::Bad {
            detail: format!(
                "record length {len} runs past the end of the file ({remaining} bytes left)"
            ),
            reaches_end: true,
        });
    }
    payload.resize(len as usize, 0);
    file.read_exact(payload).map_err(io_at(path))?;
    let actual = crc32c::crc32c(payload);
    let next_offset = offset + RECORD_HEADER_BYTES + len;
    if actual != crc {
        // A crash can leave the final record half written, and blocks the file had been
        // extended into but never written read back as zeros.
        let reaches_end =
            next_offset == file_len || rest_is_zero(file, path, next_offset, file_len)?;
        return Ok(RecordRead::Bad {
            detail: format!(
                "CRC32C mismatch: record says {crc:#010x}, payload gives {actual:#010x}"
            ),
            reaches_end,
        });
    }
    Ok(RecordRead::Good { next_offset })
}

fn rest_is_zero(
    file: &mut File,
    path: &Path,
    offset: u64,
    file_len: u64,
) -> Result<bool, LogError> {
    file.seek(SeekFrom::Start(offset)).map_err(io_at(path))?;
    let mut buf = vec![0u8; 64 * 1024];
    let mut left = file_len - offset;
    while left > 0 {
        let n = buf.len().min(left as usize);
        file.read_exact(&mut buf[..n]).map_err(io_at(path))?;
        if buf[..n].iter().any(|&b| b != 0) {
            return Ok(false);
        }
        left -= n as u64;
    }
    Ok(true)
}

/// Segment files of `dir`, sorted by first record id.
fn list_segments(dir: &Path) -> Result<Vec<(u64, PathBuf)>, LogError> {
    let mut out = Vec::new();
    for entry in fs::read_dir(dir).map_err(io_at(dir))? {
        let path = entry.map_err(io_at(dir))?.path();
        let Some(name) = path.file_name().and_then(|n| n.to_str()) else {
            continue;
        };
        if !name.starts_with(SEGMENT_PREFIX) {
            continue;
        }
        let first = name
            .strip_prefix(SEGMENT_PREFIX)
            .and_then(|n| n.strip_suffix(SEGMENT_SUFFIX))
            .and_then(|n| n.parse::<u64>().ok())
            .ok_or_else(|| LogError::BadSegmentName { path: path.clone() })?;
        out.push((first, path));
    }
    out.sort();
    Ok(out)
}

fn new_segment_info(dir: &Path, first: RecordId) -> SegmentInfo {
    let path = dir.join(format!("{SEGMENT_PREFIX}{:020}{SEGMENT_SUFFIX}", first.0));
    SegmentInfo {
        path,
        first,
        records: 0,
        bytes: 0,
    }
}

fn create_segment(dir: &Path, path: &Path) -> Result<File, LogError> {
    let file = OpenOptions::new()
        .create_new(true)
        .append(true)
        .open(path)
        .map_err(io_at(path))?;
    sync_dir(dir)?;
    Ok(file)
}

fn open_for_append(path: &Path) -> Result<File, LogError> {
    OpenOptions::new()
        .append(true)
        .open(path)
        .map_err(io_at(path))
}

fn lock_dir(dir: &Path) -> Result<File, LogError> {
    let path = dir.join(LOCK_FILE);
    let file = OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .map_err(io_at(&path))?;
    match file.try_lock() {
        Ok(()) => Ok(file),
        Err(fs::TryLockError::WouldBlock) => Err(LogError::Locked {
            dir: dir.to_path_buf(),
        }),
        Err(fs::TryLockError::Error(source)) => Err(LogError::Io { path, source }),
    }
}

/// Makes a created or removed file name durable.
fn sync_dir(dir: &Path) -> Result<(), LogError> {
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(io_at(dir))
}

fn io_at(path: &Path) -> impl FnOnce(io::Error) -> LogError + '_ {
    move |source| LogError::Io {
        path: path.to_path_buf(),
        source,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const OPTIONS: LogOptions = LogOptions {
        segment_bytes: 4096,
        fsync: FsyncPolicy::Never,
    };

    fn record(i: u64) -> Vec<u8> {
        (0..(100 + i * 37 % 300)).map(|k| (k ^ i) as u8).collect()
    }

    type Opened = (SegmentLog, Recovery, Vec<(RecordId, Vec<u8>)>);

    fn read_all(dir: &Path, options: LogOptions) -> Result<Opened, LogError> {
        let mut seen = Vec::new();
        let (log, recovery) = SegmentLog::open(dir, options, |id, payload| {
            seen.push((id, payload.to_vec()));
            Ok::<(), LogError>(())
        })?;
        Ok((log, recovery, seen))
    }

    fn last_segment(dir: &Path) -> PathBuf {
        list_segments(dir).unwrap().pop().unwrap().1
    }

    #[test]
    fn append_reopen_returns_every_record_identical_and_in_order() {
        let dir = tempfile::tempdir().unwrap();
        let (mut log, recovery, seen) = read_all(dir.path(), OPTIONS).unwrap();
        assert_eq!((recovery.records, seen.len()), (0, 0));
        for i in 0..60 {
            assert_eq!(log.append(&record(i)).unwrap(), RecordId(i));
        }
        assert!(
            log.segments().len() > 3,
            "small segment_bytes should have rolled"
        );
        drop(log);
        let (log, recovery, seen) = read_all(dir.path(), OPTIONS).unwrap();
        assert_eq!(
            recovery,
            Recovery {
                records: 60,
                segments: log.segments().len(),
                ..Recovery::default()
            }
        );
        assert_eq!(seen.len(), 60);
        for (i, (id, payload)) in seen.iter().enumerate() {
            assert_eq!(*id, RecordId(i as u64));
            assert_eq!(payload, &record(i as u64));
        }
        assert_eq!(log.next_record_id(), RecordId(60));
    }

    #[test]
    fn segments_roll_at_segment_bytes_and_are_named_by_first_record() {
        let dir = tempfile::tempdir().unwrap();
        let (mut log, _, _) = read_all(dir.path(), OPTIONS).unwrap();
        let payload = vec![7u8; 1000];
        for _ in 0..9 {
            log.append(&payload).unwrap();
        }
        // 4 records of 1008 bytes fit in 4096; the 5th rolls.
        let segs: Vec<_> = log
            .segments()
            .map(|s| (s.first.0, s.records, s.bytes))
            .collect();
        assert_eq!(segs, vec![(0, 4, 4032), (4, 4, 4032), (8, 1, 1008)]);
        let names: Vec<_> = log
            .segments()
            .map(|s| s.path.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names[1], "seg-00000000000000000004.log");
    }

    #[test]
    fn torn_tail_is_cut_and_reported_and_acknowledged_records_survive() {
        for cut in [1u64, 5, 8, 50] {
            let dir = tempfile::tempdir().unwrap();
            let (mut log, _, _) = read_all(dir.path(), OPTIONS).unwrap();
            for i in 0..20 {
                log.append(&record(i)).unwrap();
            }
            drop(log);
            // Simulate a crash mid-append: the last record lost its final `cut` bytes.
            let last = last_segment(dir.path());
            let len = fs::metadata(&last).unwrap().len();
            OpenOptions::new()
                .write(true)
                .open(&last)
                .unwrap()
                .set_len(len - cut)
                .unwrap();
            let last_record_len = RECORD_HEADER_BYTES + record(19).len() as u64;

            let (mut log, recovery, seen) = read_all(dir.path(), OPTIONS).unwrap();
            assert_eq!(recovery.records, 19, "cut {cut}");
            assert_eq!(recovery.truncated_bytes, last_record_len - cut);
            assert_eq!(recovery.truncated_at.as_ref().unwrap().0, last);
            assert_eq!(
                recovery.truncated_at.as_ref().unwrap().1,
                len - last_record_len
            );
            assert_eq!(fs::metadata(&last).unwrap().len(), len - last_record_len);
            for (i, (_, payload)) in seen.iter().enumerate() {
                assert_eq!(payload, &record(i as u64));
            }
            // Appending continues cleanly after the cut.
            assert_eq!(log.append(&record(99)).unwrap(), RecordId(19));
            drop(log);
            let (_, recovery, seen) = read_all(dir.path(), OPTIONS).unwrap();
            assert_eq!((recovery.records, recovery.truncated_bytes), (20, 0));
            assert_eq!(seen.last().unwrap().1, record(99));
        }
    }

    #[test]
    fn bad_crc_on_the_final_record_and_zero_filled_tail_are_torn_tails() {
        let dir = tempfile::tempdir().unwrap();
        let (mut log, _, _) = read_all(dir.path(), OPTIONS).unwrap();
        for i in 0..3 {
            log.append(&record(i)).unwrap();
        }
        drop(log);
        let last = last_segment(dir.path());
        let mut bytes = fs::read(&last).unwrap();
        let n = bytes.len();
        bytes[n - 1] ^= 0xff;
        bytes.extend_from_slice(&[0u8; 300]);
        fs::write(&last, &bytes).unwrap();
        let (_, recovery, seen) = read_all(dir.path(), OPTIONS).unwrap();
        assert_eq!(seen.len(), 2);
        assert_eq!(recovery.records, 2);
        assert_eq!(
            recovery.truncated_bytes,
            RECORD_HEADER_BYTES + record(2).len() as u64 + 300
        );
        assert_eq!(
            fs::metadata(&last).unwrap().len(),
            n as u64 - RECORD_HEADER_BYTES - record(2).len() as u64
        );
    }

    #[test]
    fn corruption_in_the_middle_of_a_segment_is_an_error_naming_file_and_offset() {
        let dir = tempfile::tempdir().unwrap();
        let (mut log, _, _) = read_all(
            dir.path(),
            LogOptions {
                segment_bytes: 1 << 20,
                ..OPTIONS
            },
        )
        .unwrap();
        for i in 0..5 {
            log.append(&record(i)).unwrap();
        }
        drop(log);
        let seg = last_segment(dir.path());
        let mut bytes = fs::read(&seg).unwrap();
        let second = RECORD_HEADER_BYTES as usize + record(0).len();
        bytes[second + 20] ^= 0x01; // inside the payload of record 1
        fs::write(&seg, &bytes).unwrap();
        let before = bytes.len() as u64;
        match read_all(dir.path(), OPTIONS) {
            Err(LogError::Corrupt {
                path,
                offset,
                detail,
            }) => {
                assert_eq!(path, seg);
                assert_eq!(offset, second as u64);
                assert!(detail.contains("CRC32C mismatch"), "{detail}");
            }
            other => panic!("expected Corrupt, got {:?}", other.map(|(_, r, _)| r)),
        }
        assert_eq!(
            fs::metadata(&seg).unwrap().len(),
            before,
            "a corrupt log must not be truncated"
        );
    }

    #[test]
    fn torn_record_in_an_older_segment_is_corruption_not_a_tail() {
        let dir = tempfile::tempdir().unwrap();
        let (mut log, _, _) = read_all(dir.path(), OPTIONS).unwrap();
        for i in 0..30 {
            log.append(&record(i)).unwrap();
        }
        drop(log);
        let first = list_segments(dir.path()).unwrap()[0].1.clone();
        let len = fs::metadata(&first).unwrap().len();
        OpenOptions::new()
            .write(true)
            .open(&first)
            .unwrap()
            .set_len(len - 3)
            .unwrap();
        assert!(
            matches!(read_all(dir.path(), OPTIONS), Err(LogError::Corrupt { path, .. }) if path == first)
        );
    }

    #[test]
    fn missing_middle_segment_is_a_gap_error() {
        let dir = tempfile::tempdir().unwrap();
        let (mut log, _, _) = read_all(dir.path(), OPTIONS).unwrap();
        for i in 0..40 {
            log.append(&record(i)).unwrap();
        }
        drop(log);
        let segs = list_segments(dir.path()).unwrap();
        fs::remove_file(&segs[1].1).unwrap();
        assert!(
            matches!(read_all(dir.path(), OPTIONS), Err(LogError::Gap { path, .. }) if path == segs[2].1)
        );
    }

    #[test]
    fn drop_oldest_segment_removes_whole_files_only_and_keeps_the_active_one() {
        let dir = tempfile::tempdir().unwrap();
        let (mut log, _, _) = read_all(dir.path(), OPTIONS).unwrap();
        let payload = vec![1u8; 1000];
        for _ in 0..9 {
            log.append(&payload).unwrap();
        }
        let dropped = log.drop_oldest_segment().unwrap().unwrap();
        assert_eq!((dropped.first, dropped.records), (RecordId(0), 4));
        assert!(!dropped.path.exists());
        assert_eq!(log.records(), 5);
        assert_eq!(
            log.drop_oldest_segment().unwrap().unwrap().first,
            RecordId(4)
        );
        assert_eq!(
            log.drop_oldest_segment().unwrap(),
            None,
            "the active segment stays"
        );
        drop(log);
        let (log, recovery, seen) = read_all(dir.path(), OPTIONS).unwrap();
        assert_eq!(recovery.records, 1);
        assert_eq!(
            seen[0].0,
            RecordId(8),
            "record ids continue after dropped segments"
        );
        assert_eq!(log.next_record_id(), RecordId(9));
    }

    #[test]
    fn visitor_refusal_stops_open_and_changes_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let (mut log, _, _) = read_all(dir.path(), OPTIONS).unwrap();
        log.append(&record(0)).unwrap();
        drop(log);
        let result = SegmentLog::open(dir.path(), OPTIONS, |_, _| {
            Err(LogError::BadRecordSize { bytes: 0 })
        });
        assert!(matches!(result, Err(LogError::BadRecordSize { .. })));
        assert_eq!(read_all(dir.path(), OPTIONS).unwrap().1.records, 1);
    }

    #[test]
    fn second_open_of_the_same_directory_is_refused_while_the_first_is_alive() {
        let dir = tempfile::tempdir().unwrap();
        let (log, _, _) = read_all(dir.path(), OPTIONS).unwrap();
        assert!(matches!(
            read_all(dir.path(), OPTIONS),
            Err(LogError::Locked { .. })
        ));
        drop(log);
        assert!(read_all(dir.path(), OPTIONS).is_ok());
    }

    #[test]
    fn every_fsync_policy_reads_back_the_same_records() {
        for fsync in [
            FsyncPolicy::Always,
            FsyncPolicy::EveryN(3),
            FsyncPolicy::Never,
        ] {
            let dir = tempfile::tempdir().unwrap();
            let options = LogOptions {
                segment_bytes: 4096,
                fsync,
            };
            let (mut log, _, _) = read_all(dir.path(), options).unwrap();
            for i in 0..7 {
                log.append(&record(i)).unwrap();
            }
            drop(log);
            let (_, _, seen) = read_all(dir.path(), options).unwrap();
            assert_eq!(seen.len(), 7, "{fsync:?}");
        }
    }

    #[test]
    fn empty_records_and_tiny_segments_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let (mut log, _, _) = read_all(dir.path(), OPTIONS).unwrap();
        assert!(matches!(
            log.append(&[]),
            Err(LogError::BadRecordSize { bytes: 0 })
        ));
        drop(log);
        let tiny = LogOptions {
            segment_bytes: 10,
            fsync: FsyncPolicy::Never,
        };
        assert!(matches!(
            read_all(dir.path(), tiny),
            Err(LogError::BadOptions { .. })
        ));
    }
}
