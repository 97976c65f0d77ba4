//! The durable segment log: where a chunk is written before replay acknowledges it.
//!
//! Why this exists: DESIGN.md promises that an acknowledged chunk survives a crash of the
//! replay process, and with the default policy a crash of the machine too. Tables live in
//! memory; this log is what they are rebuilt from on start.
//!
//! A log is a directory of append-only segment files `seg-<first record id, 20 digits>.log`.
//! Record ids count every record ever appended to the log, so the file names sort in append
//! order and a missing file in the middle is detectable. A segment (format 2) is
//!
//! ```text
//! "HRLLOG02" | u64 first record id (LE)                        16-byte segment header
//! then records, each:
//! "HRLR" | u32 payload length (> 0) | u64 record id | u64 durable before |
//! u32 CRC32C of the payload | u32 CRC32C of the 28 header bytes before it | payload
//! ```
//!
//! (all integers little-endian). The payload is an encoded chunk (see `chunk.rs`); the log
//! itself knows nothing of chunks. `durable before` is how many records of the log were on
//! stable storage (fsync'd) when this record was written: it is how recovery tells a torn
//! tail from damage to an acknowledged record. Segments of format 1 (no segment header,
//! 8-byte record headers) are refused with an error saying so.
//!
//! Durability: [`SegmentLog::append`] returns after the record has been written to the file
//! (the OS page cache), so a killed process loses nothing it acknowledged. [`FsyncPolicy`]
//! decides what a *machine* crash may lose: with `BeforeAck` (the default) the caller
//! acknowledges a record only after [`SegmentLog::sync_through`] covers it, and concurrent
//! callers share one fsync (group commit: whoever syncs first syncs everything written so
//! far); the two `Lossy*` policies acknowledge records before they are on disk.
//!
//! A failed write is cut off again. A failed fsync poisons the log (no further appends until
//! the process restarts) and, under `BeforeAck`, cuts every record written since the last
//! good fsync off the file, so the file holds exactly what was made durable: none of the
//! cut records was acknowledged, their senders retry, and a restart finds a log whose every
//! record is stored once. (After a failed fsync the kernel may have dropped the dirty pages,
//! so retrying the fsync would prove nothing; PostgreSQL makes the same choice.)
//!
//! Recovery on open: segments are read in order and every record is handed to the caller.
//! Damage in the last segment is a torn tail, cut off and reported in [`Recovery`], when no
//! intact record after it says that the damaged one had been made durable (its `durable
//! before` is not past the damaged record's id); that is what a crash mid-write leaves,
//! and none of the cut records was acknowledged under `BeforeAck`. Anything else that is
//! wrong (damage that a later record proves durable, a damaged record in an older segment,
//! a missing segment) is a [`LogError`] naming the file and offset: it is not a torn write,
//! and silently dropping acknowledged records after it would break the durability promise.
//!
//! Eviction drops whole oldest segments ([`SegmentLog::drop_oldest_segment`]), never part of
//! one. A `LOCK` file held with an exclusive lock keeps a second process off the directory.

use std::collections::VecDeque;
use std::fs::{self, File, OpenOptions};
use std::io::{self, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

const SEGMENT_MAGIC: &[u8; 8] = b"HRLLOG02";
pub(crate) const SEGMENT_HEADER_BYTES: u64 = 16;
const RECORD_MAGIC: &[u8; 4] = b"HRLR";
pub(crate) const RECORD_HEADER_BYTES: u64 = 32;
const SEGMENT_PREFIX: &str = "seg-";
const SEGMENT_SUFFIX: &str = ".log";
const LOCK_FILE: &str = "LOCK";

/// When appended records are forced to stable storage (fsync), and so what a machine crash
/// (power loss, kernel panic) may lose. A killed process loses nothing under any policy.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum FsyncPolicy {
    /// A record is acknowledged only once an fsync covers it; concurrent inserts share one
    /// fsync (group commit). A machine crash loses nothing acknowledged.
    BeforeAck,
    /// Acknowledge at once and fsync after every n-th record and when a segment is closed:
    /// a machine crash may lose up to the last n - 1 acknowledged records.
    LossyEveryN(u64),
    /// Acknowledge at once and leave write-back to the OS: a machine crash may lose every
    /// acknowledged record the OS had not yet written (typically the last 30 s).
    LossyOsWriteback,
}

/// The position of a record in the log: the number of records appended before it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct RecordId(pub u64);

/// One group-commit fsync in flight (see [`SegmentLog::begin_sync`]).
#[derive(Debug)]
pub struct SyncTicket {
    file: File,
    path: PathBuf,
    upto: RecordId,
    segment_first: RecordId,
    bytes: u64,
    synced_before: RecordId,
    synced_bytes_before: u64,
    #[cfg(test)]
    fail: bool,
}

impl SyncTicket {
    /// The fsync itself; run it without holding the log's lock.
    pub fn run(&self) -> io::Result<()> {
        #[cfg(test)]
        if self.fail {
            return Err(io::Error::other("injected fsync failure (test)"));
        }
        self.file.sync_data()
    }

    /// Records before this one are durable once the fsync succeeds.
    pub fn upto(&self) -> RecordId {
        self.upto
    }
}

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
    /// File length, the segment header included.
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
    /// Intact records found after the tear and cut with it: they were written after the
    /// last fsync that any record shows, so none of them was acknowledged under `BeforeAck`.
    pub intact_records_cut: u64,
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
         (a later record shows it had been made durable, or the segment is not the last), so it \
         needs a person: move the file aside to start without it, or restore it"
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
    #[error(
        "{path} is not a format-2 log segment ({detail}); segments written by hrl before the \
         durable-log change (format 1, no segment header) are not read by this replay: finish that \
         run with the binaries that wrote it, or move the log directory aside to start empty"
    )]
    BadSegmentHeader { path: PathBuf, detail: String },
    #[error(
        "log at {dir}: this record would close the segment while a group fsync is in flight; \
         wait for its finish_sync first (replay does)"
    )]
    SyncInFlight { dir: PathBuf },
    #[error("log record of {bytes} bytes cannot be stored: records are 1 byte to 4 GiB - 1")]
    BadRecordSize { bytes: usize },
    #[error("segment_bytes is {segment_bytes}; it must be at least {minimum}")]
    BadOptions { segment_bytes: u64, minimum: u64 },
    #[error(
        "the log at {dir} stopped accepting appends after a write or fsync failure ({detail}); \
         nothing after the last good fsync was acknowledged; restart the process to recover from \
         the log on disk"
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
    /// Records before this one are on stable storage.
    synced: RecordId,
    /// The active segment's length as of the last good fsync (every unsynced record is in
    /// the active segment: closing a segment fsyncs it, except under `LossyOsWriteback`).
    synced_bytes: u64,
    unsynced: u64,
    fsyncs: u64,
    fsync_failures: u64,
    /// A [`SyncTicket`] is out: its fsync runs without the caller's lock on this log.
    sync_in_flight: bool,
    poisoned: Option<String>,
    /// Tests make the next fsync fail with this.
    #[cfg(test)]
    pub(crate) fail_next_sync: bool,
    _lock: File,
}

impl SegmentLog {
    /// Opens (creating if needed) the log in `dir`, hands every stored record to `visit` in
    /// append order, cuts a torn tail, and returns the log ready to append after the last
    /// good record, with everything it holds fsync'd.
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
        // A last segment whose header a crash cut short: rewritten empty below.
        let mut rewrite_header = None;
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
            match read_segment_header(&mut file, path, file_len, *first)? {
                HeaderRead::Good => {}
                HeaderRead::Torn if is_last => {
                    recovery.truncated_bytes = file_len;
                    recovery.truncated_at = Some((path.clone(), 0));
                    rewrite_header = Some(path.clone());
                    segments.push_back(SegmentInfo {
                        path: path.clone(),
                        first: RecordId(*first),
                        records: 0,
                        bytes: SEGMENT_HEADER_BYTES,
                    });
                    break;
                }
                HeaderRead::Torn => {
                    return Err(LogError::Corrupt {
                        path: path.clone(),
                        offset: 0,
                        detail: format!("segment header cut short ({file_len} bytes) in a segment that is not the last"),
                    }
                    .into())
                }
            }
            let mut offset = SEGMENT_HEADER_BYTES;
            let mut records = 0u64;
            while offset < file_len {
                match read_record(&mut file, path, offset, file_len, next_id, &mut payload)? {
                    RecordRead::Good { next_offset } => {
                        visit(RecordId(next_id), &payload)?;
                        next_id += 1;
                        records += 1;
                        offset = next_offset;
                    }
                    RecordRead::Bad { detail } => {
                        if !is_last {
                            return Err(LogError::Corrupt {
                                path: path.clone(),
                                offset,
                                detail,
                            }
                            .into());
                        }
                        let after = intact_records_after(&mut file, path, offset, file_len)?;
                        if let Some(proof) = after.iter().find(|r| r.durable_before > next_id) {
                            return Err(LogError::Corrupt {
                                path: path.clone(),
                                offset,
                                detail: format!(
                                    "{detail} (record {next_id}); the intact record {} at offset {} \
                                     after it was written when the first {} records were on disk",
                                    proof.id, proof.offset, proof.durable_before
                                ),
                            }
                            .into());
                        }
                        recovery.truncated_bytes = file_len - offset;
                        recovery.truncated_at = Some((path.clone(), offset));
                        recovery.intact_records_cut = after.len() as u64;
                        break;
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

        if let Some(path) = &rewrite_header {
            let mut file = OpenOptions::new()
                .write(true)
                .open(path)
                .map_err(io_at(path))?;
            file.set_len(0).map_err(io_at(path))?;
            file.write_all(&segment_header(RecordId(next_id)))
                .map_err(io_at(path))?;
            file.sync_all().map_err(io_at(path))?;
        } else if let Some((path, offset)) = &recovery.truncated_at {
            let file = OpenOptions::new()
                .write(true)
                .open(path)
                .map_err(io_at(path))?;
            file.set_len(*offset).map_err(io_at(path))?;
            file.sync_all().map_err(io_at(path))?;
        }
        let active = match segments.back() {
            Some(last) => {
                let file = open_for_append(&last.path)?;
                // What was read back counts as durable from here on: make it so.
                file.sync_data().map_err(io_at(&last.path))?;
                file
            }
            None => {
                let info = new_segment_info(dir, RecordId(next_id));
                let file = create_segment(dir, &info.path, info.first)?;
                segments.push_back(info);
                file
            }
        };
        let synced_bytes = segments.back().map_or(SEGMENT_HEADER_BYTES, |s| s.bytes);
        let log = SegmentLog {
            dir: dir.to_path_buf(),
            options,
            segments,
            active,
            next_id: RecordId(next_id),
            synced: RecordId(next_id),
            synced_bytes,
            unsynced: 0,
            fsyncs: 0,
            fsync_failures: 0,
            sync_in_flight: false,
            poisoned: None,
            #[cfg(test)]
            fail_next_sync: false,
            _lock: lock,
        };
        Ok((log, recovery))
    }

    /// Appends one record; returns once it is written to the file (and, under
    /// `LossyEveryN`, fsync'd when it is the n-th). Under `Lossy*` policies this is the point
    /// where a chunk counts as acknowledged; under `BeforeAck` the caller acknowledges after
    /// [`SegmentLog::sync_through`] covers the returned id.
    ///
    /// On a failed write the partial record is cut off again, so the file never keeps a torn
    /// record in its middle; if even that fails, the log refuses further appends.
    pub fn append(&mut self, payload: &[u8]) -> Result<RecordId, LogError> {
        self.check_poisoned()?;
        let len = u32::try_from(payload.len()).ok().filter(|&l| l > 0).ok_or(
            LogError::BadRecordSize {
                bytes: payload.len(),
            },
        )?;
        let record_bytes = RECORD_HEADER_BYTES + payload.len() as u64;
        if self.would_roll(payload.len()) {
            self.roll()?;
        }

        let header = record_header(len, self.next_id, self.synced, crc32c::crc32c(payload));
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
        if let FsyncPolicy::LossyEveryN(n) = self.options.fsync {
            if self.unsynced >= n.max(1) {
                self.sync_or_cut(Some(start))?;
            }
        }
        Ok(id)
    }

    /// Makes every record before `upto` durable, fsyncing unless an earlier fsync already
    /// covered them; one fsync covers everything written so far (group commit).
    pub fn sync_through(&mut self, upto: RecordId) -> Result<(), LogError> {
        self.check_poisoned()?;
        if self.synced >= upto {
            return Ok(());
        }
        self.sync_or_cut(None)
    }

    /// Starts a group-commit fsync of everything written so far, to be run with
    /// [`SyncTicket::run`] *without* holding the lock this log is kept under (so that other
    /// inserts write meanwhile and are covered by the next one), then handed back to
    /// [`SegmentLog::finish_sync`]. `None` when everything is synced already or another
    /// ticket is out (wait for its `finish_sync`).
    pub fn begin_sync(&mut self) -> Result<Option<SyncTicket>, LogError> {
        self.check_poisoned()?;
        if self.synced == self.next_id || self.sync_in_flight {
            return Ok(None);
        }
        let segment = self
            .segments
            .back()
            .expect("a log always has an active segment");
        let file = self.active.try_clone().map_err(io_at(&segment.path))?;
        self.sync_in_flight = true;
        Ok(Some(SyncTicket {
            file,
            path: segment.path.clone(),
            upto: self.next_id,
            segment_first: segment.first,
            bytes: segment.bytes,
            synced_before: self.synced,
            synced_bytes_before: self.synced_bytes,
            #[cfg(test)]
            fail: std::mem::take(&mut self.fail_next_sync),
        }))
    }

    /// Whether a [`SyncTicket`] is out.
    pub fn sync_in_flight(&self) -> bool {
        self.sync_in_flight
    }

    /// Takes back a ticket and the result of its fsync. On success the records it covered
    /// are durable. On failure the log is poisoned and every record written since the last
    /// good fsync before the ticket is cut off the files (segments started since are
    /// deleted): none of them was acknowledged, and after a failed fsync the kernel may have
    /// dropped their pages, so no later fsync can be trusted to have written them.
    pub fn finish_sync(
        &mut self,
        ticket: SyncTicket,
        result: io::Result<()>,
    ) -> Result<(), LogError> {
        self.sync_in_flight = false;
        self.fsyncs += 1;
        let source = match result {
            Ok(()) if self.poisoned.is_some() => return self.check_poisoned(),
            Ok(()) => {
                if ticket.upto > self.synced {
                    self.synced = ticket.upto;
                    self.unsynced = self.next_id.0 - self.synced.0;
                }
                let active = self
                    .segments
                    .back()
                    .expect("a log always has an active segment");
                if active.first == ticket.segment_first {
                    self.synced_bytes = self.synced_bytes.max(ticket.bytes);
                }
                return Ok(());
            }
            Err(source) => source,
        };
        Err(self.fail_sync(
            ticket.path,
            source,
            Some((
                ticket.segment_first,
                ticket.synced_before,
                ticket.synced_bytes_before,
            )),
        ))
    }

    /// Forces everything appended so far to stable storage (graceful shutdown).
    pub fn sync(&mut self) -> Result<(), LogError> {
        self.sync_through(self.next_id)
    }

    /// Records before this id are on stable storage.
    pub fn synced(&self) -> RecordId {
        self.synced
    }

    /// fsyncs of appended records so far (group commit makes this smaller than the records),
    /// and how many of them failed.
    pub fn fsyncs(&self) -> (u64, u64) {
        (self.fsyncs, self.fsync_failures)
    }

    /// Why the log refuses appends, when it does.
    pub fn poisoned(&self) -> Option<&str> {
        self.poisoned.as_deref()
    }

    /// fsyncs the active segment. On failure the log is poisoned and records are cut off
    /// the file: under `BeforeAck` everything written since the last good fsync (none of it
    /// was acknowledged), under the lossy policies only the record that started at
    /// `current` (the one whose append is failing; the others were acknowledged already).
    fn sync_or_cut(&mut self, current: Option<u64>) -> Result<(), LogError> {
        let segment = self
            .segments
            .back_mut()
            .expect("a log always has an active segment");
        let path = segment.path.clone();
        #[cfg(test)]
        let result = if self.fail_next_sync {
            self.fail_next_sync = false;
            Err(io::Error::other("injected fsync failure (test)"))
        } else {
            self.active.sync_data()
        };
        #[cfg(not(test))]
        let result = self.active.sync_data();
        self.fsyncs += 1;
        match result {
            Ok(()) => {
                self.synced = self.next_id;
                self.synced_bytes = segment.bytes;
                self.unsynced = 0;
                Ok(())
            }
            Err(source) => {
                // What to cut: under BeforeAck everything since the last good fsync (none of
                // it was acknowledged); under a lossy policy only the record being appended
                // (the others were acknowledged already), or nothing.
                let first = segment.first;
                let keep = match (self.options.fsync, current) {
                    (FsyncPolicy::BeforeAck, _) => Some((first, self.synced, self.synced_bytes)),
                    (_, Some(start)) => Some((first, RecordId(self.next_id.0 - 1), start)),
                    (_, None) => None,
                };
                Err(self.fail_sync(path, source, keep))
            }
        }
    }

    /// After a failed fsync: poisons the log and, when `keep` = (segment, records, bytes)
    /// is given, cuts every later record off the files (see [`SegmentLog::cut_back`]).
    /// Returns the error to report.
    fn fail_sync(
        &mut self,
        path: PathBuf,
        source: io::Error,
        keep: Option<(RecordId, RecordId, u64)>,
    ) -> LogError {
        self.fsync_failures += 1;
        let mut detail = format!("fsync of {} failed: {source}", path.display());
        if let Some((segment, records, bytes)) = keep {
            match self.cut_back(segment, records, bytes) {
                Ok(cut) => {
                    detail += &format!(
                        "; the {cut} record(s) it left unacknowledged were cut off the file"
                    )
                }
                Err(e) => detail += &format!("; cutting the unsynced records off failed too: {e}"),
            }
        }
        self.poisoned = Some(detail);
        LogError::Io { path, source }
    }

    /// Keeps the records before `keep` and nothing after: the segment that starts at
    /// `segment` is cut to `keep_bytes`, every newer segment is deleted. Returns how many
    /// records went.
    fn cut_back(&mut self, segment: RecordId, keep: RecordId, keep_bytes: u64) -> io::Result<u64> {
        let mut cut = 0;
        while self.segments.back().is_some_and(|s| s.first > segment) {
            let newer = self.segments.pop_back().expect("checked");
            fs::remove_file(&newer.path)?;
            cut += newer.records;
        }
        let kept = self.segments.back_mut().expect("the cut segment is kept");
        let file = OpenOptions::new().append(true).open(&kept.path)?;
        file.set_len(keep_bytes)?;
        file.sync_all()?;
        File::open(&self.dir)?.sync_all()?;
        let in_segment = self.next_id.0 - keep.0 - cut;
        kept.records -= in_segment;
        kept.bytes = keep_bytes;
        self.active = file;
        self.next_id = keep;
        self.synced = self.synced.min(keep);
        self.synced_bytes = self.synced_bytes.min(keep_bytes);
        self.unsynced = self.next_id.0 - self.synced.0;
        Ok(cut + in_segment)
    }

    fn check_poisoned(&self) -> Result<(), LogError> {
        match &self.poisoned {
            Some(detail) => Err(LogError::Poisoned {
                dir: self.dir.clone(),
                detail: detail.clone(),
            }),
            None => Ok(()),
        }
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

    pub fn options(&self) -> LogOptions {
        self.options
    }

    /// Whether appending a payload of this size closes the active segment first (which
    /// fsyncs it, so it must wait while a [`SyncTicket`] is out).
    pub fn would_roll(&self, payload_len: usize) -> bool {
        let active_bytes = self.segments.back().map_or(0, |s| s.bytes);
        active_bytes > SEGMENT_HEADER_BYTES
            && active_bytes + RECORD_HEADER_BYTES + payload_len as u64 > self.options.segment_bytes
    }

    /// Closes the active segment (fsync'd unless the policy is `LossyOsWriteback`) and
    /// starts the next. Refused while a [`SyncTicket`] is out: only its `finish_sync` may
    /// move the durable mark then, or a record could be acknowledged on this fsync's word
    /// after the ticket's fsync failed and the kernel dropped its pages.
    fn roll(&mut self) -> Result<(), LogError> {
        if self.sync_in_flight {
            return Err(LogError::SyncInFlight {
                dir: self.dir.clone(),
            });
        }
        if self.options.fsync != FsyncPolicy::LossyOsWriteback {
            self.sync_or_cut(None)?;
        }
        let info = new_segment_info(&self.dir, self.next_id);
        self.active = create_segment(&self.dir, &info.path, info.first)?;
        self.segments.push_back(info);
        self.synced_bytes = SEGMENT_HEADER_BYTES;
        Ok(())
    }
}

fn segment_header(first: RecordId) -> [u8; SEGMENT_HEADER_BYTES as usize] {
    let mut header = [0u8; SEGMENT_HEADER_BYTES as usize];
    header[..8].copy_from_slice(SEGMENT_MAGIC);
    header[8..].copy_from_slice(&first.0.to_le_bytes());
    header
}

fn record_header(
    len: u32,
    id: RecordId,
    durable_before: RecordId,
    payload_crc: u32,
) -> [u8; RECORD_HEADER_BYTES as usize] {
    let mut header = [0u8; RECORD_HEADER_BYTES as usize];
    header[..4].copy_from_slice(RECORD_MAGIC);
    header[4..8].copy_from_slice(&len.to_le_bytes());
    header[8..16].copy_from_slice(&id.0.to_le_bytes());
    header[16..24].copy_from_slice(&durable_before.0.to_le_bytes());
    header[24..28].copy_from_slice(&payload_crc.to_le_bytes());
    let crc = crc32c::crc32c(&header[..28]);
    header[28..].copy_from_slice(&crc.to_le_bytes());
    header
}

/// A record header that passed its own CRC.
struct Header {
    len: u64,
    id: u64,
    durable_before: u64,
    payload_crc: u32,
}

fn parse_header(bytes: &[u8]) -> Result<Header, String> {
    if &bytes[..4] != RECORD_MAGIC {
        return Err(format!("no record magic (found {:02x?})", &bytes[..4]));
    }
    let u32_at = |at: usize| u32::from_le_bytes(bytes[at..at + 4].try_into().expect("4 bytes"));
    let u64_at = |at: usize| u64::from_le_bytes(bytes[at..at + 8].try_into().expect("8 bytes"));
    let crc = crc32c::crc32c(&bytes[..28]);
    if crc != u32_at(28) {
        return Err(format!(
            "record header CRC32C mismatch: header says {:#010x}, its bytes give {crc:#010x}",
            u32_at(28)
        ));
    }
    Ok(Header {
        len: u32_at(4) as u64,
        id: u64_at(8),
        durable_before: u64_at(16),
        payload_crc: u32_at(24),
    })
}

enum HeaderRead {
    Good,
    /// Shorter than a header, or nothing but zeros: a crash right after creating the file.
    Torn,
}

fn read_segment_header(
    file: &mut File,
    path: &Path,
    file_len: u64,
    first: u64,
) -> Result<HeaderRead, LogError> {
    let mut header = [0u8; SEGMENT_HEADER_BYTES as usize];
    let n = (file_len.min(SEGMENT_HEADER_BYTES)) as usize;
    file.read_exact(&mut header[..n]).map_err(io_at(path))?;
    if n < SEGMENT_HEADER_BYTES as usize || header.iter().all(|&b| b == 0) {
        let all_zero =
            header[..n].iter().all(|&b| b == 0) && rest_is_zero(file, path, n as u64, file_len)?;
        if all_zero || SEGMENT_MAGIC.starts_with(&header[..n.min(8)]) {
            return Ok(HeaderRead::Torn);
        }
    }
    if &header[..8] != SEGMENT_MAGIC {
        return Err(LogError::BadSegmentHeader {
            path: path.to_path_buf(),
            detail: format!("it starts with {:02x?}, not \"HRLLOG02\"", &header[..8]),
        });
    }
    let stated = u64::from_le_bytes(header[8..].try_into().expect("8 bytes"));
    if stated != first {
        return Err(LogError::BadSegmentHeader {
            path: path.to_path_buf(),
            detail: format!("its header says it starts at record {stated}, its name says {first}"),
        });
    }
    Ok(HeaderRead::Good)
}

enum RecordRead {
    Good { next_offset: u64 },
    Bad { detail: String },
}

/// Reads the record at `offset`, which must be record `expected`, into `payload`.
fn read_record(
    file: &mut File,
    path: &Path,
    offset: u64,
    file_len: u64,
    expected: u64,
    payload: &mut Vec<u8>,
) -> Result<RecordRead, LogError> {
    let remaining = file_len - offset;
    if remaining < RECORD_HEADER_BYTES {
        return Ok(RecordRead::Bad {
            detail: format!("{remaining} bytes left, less than a record header"),
        });
    }
    file.seek(SeekFrom::Start(offset)).map_err(io_at(path))?;
    let mut bytes = [0u8; RECORD_HEADER_BYTES as usize];
    file.read_exact(&mut bytes).map_err(io_at(path))?;
    let header = match parse_header(&bytes) {
        Ok(h) => h,
        Err(detail) => return Ok(RecordRead::Bad { detail }),
    };
    if header.id != expected {
        return Ok(RecordRead::Bad {
            detail: format!("record id {} where record {expected} belongs", header.id),
        });
    }
    if header.len == 0 || header.len > remaining - RECORD_HEADER_BYTES {
        return Ok(RecordRead::Bad {
            detail: format!(
                "record length {} is 0 or runs past the end of the file ({remaining} bytes left)",
                header.len
            ),
        });
    }
    payload.resize(header.len as usize, 0);
    file.read_exact(payload).map_err(io_at(path))?;
    let actual = crc32c::crc32c(payload);
    if actual != header.payload_crc {
        return Ok(RecordRead::Bad {
            detail: format!(
                "payload CRC32C mismatch: header says {:#010x}, payload gives {actual:#010x}",
                header.payload_crc
            ),
        });
    }
    Ok(RecordRead::Good {
        next_offset: offset + RECORD_HEADER_BYTES + header.len,
    })
}

/// An intact record found after damage.
struct Intact {
    id: u64,
    offset: u64,
    durable_before: u64,
}

/// Every intact record (magic, header CRC, length and payload CRC all good) that starts
/// after `offset`, found by scanning for the record magic.
fn intact_records_after(
    file: &mut File,
    path: &Path,
    offset: u64,
    file_len: u64,
) -> Result<Vec<Intact>, LogError> {
    file.seek(SeekFrom::Start(offset)).map_err(io_at(path))?;
    let mut rest = vec![0u8; (file_len - offset) as usize];
    file.read_exact(&mut rest).map_err(io_at(path))?;
    let header = RECORD_HEADER_BYTES as usize;
    let mut found = Vec::new();
    let mut at = 1;
    while at + header <= rest.len() {
        let Some(hit) = rest[at..]
            .windows(4)
            .position(|w| w == RECORD_MAGIC)
            .map(|p| at + p)
        else {
            break;
        };
        if hit + header > rest.len() {
            break;
        }
        let intact = parse_header(&rest[hit..hit + header]).ok().filter(|h| {
            let end = hit + header + h.len as usize;
            h.len > 0
                && end <= rest.len()
                && crc32c::crc32c(&rest[hit + header..end]) == h.payload_crc
        });
        match intact {
            Some(h) => {
                found.push(Intact {
                    id: h.id,
                    offset: offset + hit as u64,
                    durable_before: h.durable_before,
                });
                at = hit + header + h.len as usize;
            }
            None => at = hit + 1,
        }
    }
    Ok(found)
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
        bytes: SEGMENT_HEADER_BYTES,
    }
}

fn create_segment(dir: &Path, path: &Path, first: RecordId) -> Result<File, LogError> {
    let mut file = OpenOptions::new()
        .create_new(true)
        .append(true)
        .open(path)
        .map_err(io_at(path))?;
    file.write_all(&segment_header(first))
        .and_then(|()| file.sync_data())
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
        fsync: FsyncPolicy::LossyOsWriteback,
    };
    const DURABLE: LogOptions = LogOptions {
        segment_bytes: 1 << 20,
        fsync: FsyncPolicy::BeforeAck,
    };

    /// Appends and syncs each record on its own, as a replay with one sender does.
    fn append_synced(log: &mut SegmentLog, payload: &[u8]) -> RecordId {
        let id = log.append(payload).unwrap();
        log.sync_through(RecordId(id.0 + 1)).unwrap();
        id
    }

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
        // A 16-byte segment header and 3 records of 1032 bytes fit in 4096; the 4th rolls.
        let r = RECORD_HEADER_BYTES + 1000;
        let full = SEGMENT_HEADER_BYTES + 3 * r;
        let segs: Vec<_> = log
            .segments()
            .map(|s| (s.first.0, s.records, s.bytes))
            .collect();
        assert_eq!(segs, vec![(0, 3, full), (3, 3, full), (6, 3, full)]);
        let names: Vec<_> = log
            .segments()
            .map(|s| s.path.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names[1], "seg-00000000000000000003.log");
        // Each file starts with its header, which repeats the first record id.
        let bytes = fs::read(&log.segments().nth(1).unwrap().path).unwrap();
        assert_eq!(&bytes[..8], b"HRLLOG02");
        assert_eq!(u64::from_le_bytes(bytes[8..16].try_into().unwrap()), 3);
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
        let (mut log, _, _) = read_all(dir.path(), DURABLE).unwrap();
        for i in 0..5 {
            append_synced(&mut log, &record(i));
        }
        drop(log);
        let seg = last_segment(dir.path());
        let mut bytes = fs::read(&seg).unwrap();
        let second = (SEGMENT_HEADER_BYTES + RECORD_HEADER_BYTES) as usize + record(0).len();
        bytes[second + 20] ^= 0x01; // inside the payload of record 1
        fs::write(&seg, &bytes).unwrap();
        let before = bytes.len() as u64;
        match read_all(dir.path(), DURABLE) {
            Err(LogError::Corrupt {
                path,
                offset,
                detail,
            }) => {
                assert_eq!(path, seg);
                assert_eq!(offset, second as u64);
                assert!(detail.contains("CRC32C mismatch"), "{detail}");
                assert!(
                    detail.contains("the first 2 records were on disk"),
                    "{detail}"
                );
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
    fn a_corrupt_length_in_the_middle_of_the_last_segment_is_refused_not_cut_as_a_tail() {
        // Before format 2 a length running past the end of the file was always taken for a
        // torn tail, so one flipped bit dropped every acknowledged record after it.
        let dir = tempfile::tempdir().unwrap();
        let (mut log, _, _) = read_all(dir.path(), DURABLE).unwrap();
        for i in 0..8 {
            append_synced(&mut log, &record(i));
        }
        drop(log);
        let seg = last_segment(dir.path());
        let mut bytes = fs::read(&seg).unwrap();
        let third = (SEGMENT_HEADER_BYTES + 2 * RECORD_HEADER_BYTES) as usize
            + record(0).len()
            + record(1).len();
        bytes[third + 7] = 0x7f; // the length's high byte: now about 2 GiB
        fs::write(&seg, &bytes).unwrap();
        match read_all(dir.path(), DURABLE) {
            Err(LogError::Corrupt {
                path,
                offset,
                detail,
            }) => {
                assert_eq!((path, offset), (seg.clone(), third as u64));
                assert!(detail.contains("header CRC32C mismatch"), "{detail}");
            }
            other => panic!("expected Corrupt, got {:?}", other.map(|(_, r, _)| r)),
        }
        assert_eq!(fs::read(&seg).unwrap(), bytes, "nothing cut");
    }

    #[test]
    fn damage_inside_the_last_unsynced_group_is_a_torn_tail_and_its_intact_records_go_with_it() {
        // A crash during a group's fsync may leave any of the group's pages unwritten, the
        // first record damaged and later ones intact; none of them was acknowledged.
        let dir = tempfile::tempdir().unwrap();
        let (mut log, _, _) = read_all(dir.path(), DURABLE).unwrap();
        for i in 0..4 {
            append_synced(&mut log, &record(i));
        }
        let group_start = log.segments().last().unwrap().bytes;
        for i in 4..7 {
            log.append(&record(i)).unwrap(); // written, the fsync never ran
        }
        drop(log);
        let seg = last_segment(dir.path());
        let mut bytes = fs::read(&seg).unwrap();
        let at = (group_start + RECORD_HEADER_BYTES) as usize + 10;
        bytes[at..at + 50].fill(0); // a page of record 4 never reached the disk
        fs::write(&seg, &bytes).unwrap();
        let (mut log, recovery, seen) = read_all(dir.path(), DURABLE).unwrap();
        assert_eq!(seen.len(), 4);
        assert_eq!(recovery.truncated_at, Some((seg.clone(), group_start)));
        assert_eq!(recovery.intact_records_cut, 2);
        assert_eq!(fs::metadata(&seg).unwrap().len(), group_start);
        assert_eq!(append_synced(&mut log, &record(4)), RecordId(4));
    }

    #[test]
    fn one_fsync_covers_every_record_written_before_it() {
        let dir = tempfile::tempdir().unwrap();
        let (mut log, _, _) = read_all(dir.path(), DURABLE).unwrap();
        let ids: Vec<_> = (0..5).map(|i| log.append(&record(i)).unwrap()).collect();
        assert_eq!((log.synced(), log.fsyncs()), (RecordId(0), (0, 0)));
        log.sync_through(RecordId(ids[0].0 + 1)).unwrap();
        assert_eq!((log.synced(), log.fsyncs()), (RecordId(5), (1, 0)));
        for id in &ids {
            log.sync_through(RecordId(id.0 + 1)).unwrap();
        }
        assert_eq!(log.fsyncs(), (1, 0), "the other four were covered already");
        // Records carry how much was durable when they were written.
        log.append(&record(5)).unwrap();
        drop(log);
        let bytes = fs::read(last_segment(dir.path())).unwrap();
        let header = |k: usize| {
            let at = SEGMENT_HEADER_BYTES as usize
                + (0..k)
                    .map(|i| RECORD_HEADER_BYTES as usize + record(i as u64).len())
                    .sum::<usize>();
            parse_header(&bytes[at..at + RECORD_HEADER_BYTES as usize]).unwrap()
        };
        assert_eq!((header(0).id, header(0).durable_before), (0, 0));
        assert_eq!((header(4).id, header(4).durable_before), (4, 0));
        assert_eq!((header(5).id, header(5).durable_before), (5, 5));
    }

    #[test]
    fn a_failed_fsync_cuts_what_was_not_acknowledged_and_poisons_the_log() {
        // before_ack: everything since the last good fsync goes (none of it was acknowledged).
        let dir = tempfile::tempdir().unwrap();
        let (mut log, _, _) = read_all(dir.path(), DURABLE).unwrap();
        append_synced(&mut log, &record(0));
        log.append(&record(1)).unwrap();
        log.append(&record(2)).unwrap();
        log.fail_next_sync = true;
        assert!(matches!(
            log.sync_through(RecordId(3)),
            Err(LogError::Io { .. })
        ));
        assert_eq!(
            (log.records(), log.next_record_id(), log.fsyncs().1),
            (1, RecordId(1), 1)
        );
        assert!(matches!(
            log.append(&record(1)),
            Err(LogError::Poisoned { .. })
        ));
        assert!(matches!(log.sync(), Err(LogError::Poisoned { .. })));
        drop(log);
        let (mut log, recovery, seen) = read_all(dir.path(), DURABLE).unwrap();
        assert_eq!((seen.len(), recovery.truncated_bytes), (1, 0));
        assert_eq!(append_synced(&mut log, &record(1)), RecordId(1));

        // lossy_every_n: only the record whose append failed goes; the earlier ones were
        // acknowledged when written.
        let dir = tempfile::tempdir().unwrap();
        let lossy = LogOptions {
            fsync: FsyncPolicy::LossyEveryN(3),
            ..DURABLE
        };
        let (mut log, _, _) = read_all(dir.path(), lossy).unwrap();
        log.append(&record(0)).unwrap();
        log.append(&record(1)).unwrap();
        log.fail_next_sync = true;
        assert!(log.append(&record(2)).is_err());
        assert_eq!(log.records(), 2);
        drop(log);
        let (_, _, seen) = read_all(dir.path(), lossy).unwrap();
        assert_eq!(seen.len(), 2);
    }

    #[test]
    fn a_group_fsync_run_outside_the_lock_covers_what_it_saw_and_its_failure_cuts_across_a_roll() {
        let dir = tempfile::tempdir().unwrap();
        let opts = LogOptions {
            segment_bytes: 4096,
            fsync: FsyncPolicy::BeforeAck,
        };
        let (mut log, _, _) = read_all(dir.path(), opts).unwrap();
        append_synced(&mut log, &record(0));
        log.append(&record(1)).unwrap();
        let ticket = log.begin_sync().unwrap().unwrap();
        assert!(log.begin_sync().unwrap().is_none(), "one ticket at a time");
        log.append(&record(2)).unwrap(); // written while the fsync runs: not covered by it
        let result = ticket.run();
        log.finish_sync(ticket, result).unwrap();
        assert_eq!(
            (log.synced(), log.next_record_id()),
            (RecordId(2), RecordId(3))
        );

        // A record that would close the segment waits for the ticket (replay waits on it).
        let ticket = log.begin_sync().unwrap().unwrap();
        let mut i = 3;
        while !log.would_roll(record(i).len()) {
            log.append(&record(i)).unwrap();
            i += 1;
        }
        assert!(matches!(
            log.append(&record(i)),
            Err(LogError::SyncInFlight { .. })
        ));
        let result = ticket.run();
        log.finish_sync(ticket, result).unwrap();
        log.append(&record(i)).unwrap();
        assert_eq!(log.segments().len(), 2);
        let kept = log.next_record_id().0 - 1; // the last record is unsynced

        // A failing ticket: everything written since the last good fsync before it is cut,
        // what was written while it ran included, and nothing is acknowledged.
        log.fail_next_sync = true;
        let ticket = log.begin_sync().unwrap().unwrap();
        log.append(&record(50)).unwrap();
        let result = ticket.run();
        assert!(log.finish_sync(ticket, result).is_err());
        assert_eq!(log.next_record_id(), RecordId(kept));
        assert!(matches!(
            log.append(&record(2)),
            Err(LogError::Poisoned { .. })
        ));
        drop(log);
        let (_, recovery, seen) = read_all(dir.path(), opts).unwrap();
        assert_eq!((seen.len() as u64, recovery.truncated_bytes), (kept, 0));
    }

    #[test]
    fn format_1_segments_are_refused_by_name_and_a_cut_short_new_segment_is_rewritten() {
        let dir = tempfile::tempdir().unwrap();
        let old = dir.path().join("seg-00000000000000000000.log");
        let payload = record(0);
        let mut v1 = (payload.len() as u32).to_le_bytes().to_vec();
        v1.extend_from_slice(&crc32c::crc32c(&payload).to_le_bytes());
        v1.extend_from_slice(&payload);
        fs::write(&old, &v1).unwrap();
        let err = read_all(dir.path(), OPTIONS).unwrap_err();
        assert!(
            matches!(&err, LogError::BadSegmentHeader { path, .. } if *path == old),
            "{err}"
        );
        assert!(err.to_string().contains("format 1"), "{err}");
        assert_eq!(fs::read(&old).unwrap(), v1, "left as it was");

        // A crash right after a roll created the next segment: its header is cut short.
        let dir = tempfile::tempdir().unwrap();
        let (mut log, _, _) = read_all(dir.path(), OPTIONS).unwrap();
        for i in 0..30 {
            log.append(&record(i)).unwrap();
        }
        let next = log.next_record_id();
        drop(log);
        let path = dir.path().join(format!("seg-{:020}.log", next.0));
        fs::write(&path, &segment_header(next)[..5]).unwrap();
        let (mut log, recovery, seen) = read_all(dir.path(), OPTIONS).unwrap();
        assert_eq!(seen.len(), 30);
        assert_eq!(recovery.truncated_at, Some((path.clone(), 0)));
        assert_eq!(log.append(&record(30)).unwrap(), RecordId(30));
        drop(log);
        assert_eq!(read_all(dir.path(), OPTIONS).unwrap().2.len(), 31);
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
        assert_eq!((dropped.first, dropped.records), (RecordId(0), 3));
        assert!(!dropped.path.exists());
        assert_eq!(log.records(), 6);
        assert_eq!(
            log.drop_oldest_segment().unwrap().unwrap().first,
            RecordId(3)
        );
        assert_eq!(
            log.drop_oldest_segment().unwrap(),
            None,
            "the active segment stays"
        );
        drop(log);
        let (log, recovery, seen) = read_all(dir.path(), OPTIONS).unwrap();
        assert_eq!(recovery.records, 3);
        assert_eq!(
            seen[0].0,
            RecordId(6),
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
            FsyncPolicy::BeforeAck,
            FsyncPolicy::LossyEveryN(3),
            FsyncPolicy::LossyOsWriteback,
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
            fsync: FsyncPolicy::LossyOsWriteback,
        };
        assert!(matches!(
            read_all(dir.path(), tiny),
            Err(LogError::BadOptions { .. })
        ));
    }
}
