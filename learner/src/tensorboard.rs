//! TensorBoard event files beside a run's JSONL metrics, so that
//! `tensorboard --logdir hrl-data` shows every job's learner and actors.
//!
//! The format (TensorFlow's `tf.summary` writer, read by the `tensorboard` package): a
//! file `events.out.tfevents.<unix seconds>.<host>.<pid>.<n>` of TFRecords, each
//! `u64 length (LE), u32 masked crc32c(length), data, u32 masked crc32c(data)`, whose data
//! is an `Event` protobuf: the first carries `file_version = "brain.Event:2"`, every other
//! one `wall_time`, `step` and a `Summary` of `simple_value` scalars. The two messages are
//! encoded here by hand (five fields); each opened writer starts a new file, so a resumed
//! run adds a file to the same directory and TensorBoard joins them.

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{SystemTime, UNIX_EPOCH};

/// Files opened by this process (the file name's last part: two writers in one process,
/// in one second, never share a file).
static OPENED: AtomicU64 = AtomicU64::new(0);

pub struct EventWriter {
    path: PathBuf,
    file: BufWriter<File>,
}

fn now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

fn varint(out: &mut Vec<u8>, mut value: u64) {
    while value >= 0x80 {
        out.push((value as u8) | 0x80);
        value >>= 7;
    }
    out.push(value as u8);
}

/// A length-delimited field (wire type 2).
fn bytes_field(out: &mut Vec<u8>, field: u64, data: &[u8]) {
    varint(out, field << 3 | 2);
    varint(out, data.len() as u64);
    out.extend_from_slice(data);
}

/// `Event { wall_time = 1 (double), step = 2 (int64), file_version = 3 | summary = 5 }`.
fn event(wall_time: f64, step: i64, body: impl FnOnce(&mut Vec<u8>)) -> Vec<u8> {
    let mut out = Vec::new();
    varint(&mut out, 1 << 3 | 1);
    out.extend_from_slice(&wall_time.to_le_bytes());
    if step != 0 {
        varint(&mut out, 2 << 3);
        varint(&mut out, step as u64);
    }
    body(&mut out);
    out
}

/// `Summary { repeated Value value = 1 }`, `Value { tag = 1, simple_value = 2 (float) }`.
fn summary<'a>(values: impl IntoIterator<Item = (&'a str, f32)>) -> Vec<u8> {
    let mut out = Vec::new();
    for (tag, value) in values {
        let mut item = Vec::new();
        bytes_field(&mut item, 1, tag.as_bytes());
        varint(&mut item, 2 << 3 | 5);
        item.extend_from_slice(&value.to_le_bytes());
        bytes_field(&mut out, 1, &item);
    }
    out
}

fn masked_crc(data: &[u8]) -> u32 {
    let crc = crc32c::crc32c(data);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

impl EventWriter {
    /// A new event file in `dir` (created if missing).
    pub fn create(dir: &Path) -> std::io::Result<EventWriter> {
        std::fs::create_dir_all(dir)?;
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
            .map(|h| h.trim().to_string())
            .ok()
            .filter(|h| !h.is_empty() && !h.contains('/'))
            .unwrap_or_else(|| "localhost".into());
        let path = dir.join(format!(
            "events.out.tfevents.{}.{host}.{}.{}",
            now() as u64,
            std::process::id(),
            OPENED.fetch_add(1, Ordering::Relaxed)
        ));
        let file = OpenOptions::new()
            .create_new(true)
            .write(true)
            .open(&path)?;
        let mut writer = EventWriter {
            path,
            file: BufWriter::new(file),
        };
        let first = event(now(), 0, |out| bytes_field(out, 3, b"brain.Event:2"));
        writer.record(&first)?;
        writer.file.flush()?;
        Ok(writer)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn record(&mut self, data: &[u8]) -> std::io::Result<()> {
        let length = (data.len() as u64).to_le_bytes();
        self.file.write_all(&length)?;
        self.file.write_all(&masked_crc(&length).to_le_bytes())?;
        self.file.write_all(data)?;
        self.file.write_all(&masked_crc(data).to_le_bytes())
    }

    /// One event of scalars at `step`, each tagged `<prefix>/<name>`; non-finite values
    /// are left out. Flushed, like the JSONL line beside it.
    pub fn scalars<'a>(
        &mut self,
        prefix: &str,
        step: u64,
        values: impl IntoIterator<Item = (&'a str, f64)>,
    ) -> std::io::Result<()> {
        let tags: Vec<(String, f32)> = values
            .into_iter()
            .filter(|(_, v)| v.is_finite())
            .map(|(name, v)| (format!("{prefix}/{name}"), v as f32))
            .collect();
        if tags.is_empty() {
            return Ok(());
        }
        let body = summary(tags.iter().map(|(t, v)| (t.as_str(), *v)));
        let data = event(now(), step as i64, |out| bytes_field(out, 5, &body));
        self.record(&data)?;
        self.file.flush()
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// Reads back the records of an event file, checking both checksums of each.
    pub(crate) fn records(path: &Path) -> Vec<Vec<u8>> {
        let bytes = std::fs::read(path).unwrap();
        let mut out = Vec::new();
        let mut at = 0;
        while at < bytes.len() {
            let length = &bytes[at..at + 8];
            let crc = u32::from_le_bytes(bytes[at + 8..at + 12].try_into().unwrap());
            assert_eq!(crc, masked_crc(length));
            let n = u64::from_le_bytes(length.try_into().unwrap()) as usize;
            let data = &bytes[at + 12..at + 12 + n];
            let crc = u32::from_le_bytes(bytes[at + 12 + n..at + 16 + n].try_into().unwrap());
            assert_eq!(crc, masked_crc(data));
            out.push(data.to_vec());
            at += 16 + n;
        }
        out
    }

    #[test]
    fn the_crc_is_tensorflows_masked_crc32c() {
        // crc32c("123456789") = 0xe3069283, TFRecord's mask rotates right by 15 and adds
        // 0xa282ead8.
        assert_eq!(crc32c::crc32c(b"123456789"), 0xe306_9283);
        assert_eq!(
            masked_crc(b"123456789"),
            0xe306_9283u32.rotate_right(15).wrapping_add(0xa282_ead8)
        );
    }

    #[test]
    fn an_event_file_holds_the_version_then_one_summary_per_call() {
        let tmp = tempfile::tempdir().unwrap();
        let mut writer = EventWriter::create(tmp.path()).unwrap();
        writer
            .scalars("train", 7, [("loss", 1.5), ("bad", f64::NAN)])
            .unwrap();
        writer
            .scalars("train", 8, [("bad", f64::INFINITY)])
            .unwrap();
        let records = records(writer.path());
        assert_eq!(records.len(), 2, "the all-non-finite call writes nothing");
        assert!(records[0].ends_with(b"brain.Event:2"));
        let tag = b"train/loss";
        let at = records[1]
            .windows(tag.len())
            .position(|w| w == tag)
            .expect("the tag");
        // tag, then field 2 (float, wire type 5) = 1.5.
        let value = &records[1][at + tag.len()..at + tag.len() + 5];
        assert_eq!(value[0], 2 << 3 | 5);
        assert_eq!(f32::from_le_bytes(value[1..5].try_into().unwrap()), 1.5);
        assert!(!records[1].windows(9).any(|w| w == b"train/bad"));
        // step = 7 (field 2, varint) right after the wall time.
        assert_eq!(&records[1][9..11], &[2 << 3, 7]);
        // A second writer in the same process and second gets its own file.
        let other = EventWriter::create(tmp.path()).unwrap();
        assert_ne!(other.path(), writer.path());
    }
}
