//! The run's metrics sink: one JSON object per line in `<run_dir>/metrics.jsonl`.
//!
//! Why JSONL: later tools (the orchestrator, `hrl plot`) read it while the run goes on, a
//! crash loses at most the line being written, and every record is self-describing:
//! `{"time": <unix seconds>, "kind": "train", "step": <update>, "<metric>": <value>, ...}`.
//!
//! Every record also goes to a TensorBoard event file in the same directory
//! ([`crate::tensorboard`]), its scalars tagged `<kind>/<metric>`, so that
//! `tensorboard --logdir hrl-data` shows every process of every job.

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use serde_json::{Map, Number, Value};

use crate::tensorboard::EventWriter;

pub struct MetricsLog {
    path: PathBuf,
    file: BufWriter<File>,
    events: EventWriter,
}

impl MetricsLog {
    /// Opens `path` for appending (a resumed run continues the same file).
    pub fn open(path: &Path) -> std::io::Result<MetricsLog> {
        let file = OpenOptions::new().create(true).append(true).open(path)?;
        let dir = path.parent().filter(|d| !d.as_os_str().is_empty());
        let events = EventWriter::create(dir.unwrap_or(Path::new(".")))?;
        Ok(MetricsLog {
            path: path.to_path_buf(),
            file: BufWriter::new(file),
            events,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The TensorBoard event file this log also writes.
    pub fn events_path(&self) -> &Path {
        self.events.path()
    }

    /// Appends one record and flushes it (and its TensorBoard event). Non-finite values are
    /// written as null (and left out of the event).
    pub fn write<'a>(
        &mut self,
        kind: &str,
        step: u64,
        values: impl IntoIterator<Item = (&'a str, f64)>,
    ) -> std::io::Result<()> {
        let time = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64());
        let mut record = Map::new();
        record.insert("time".into(), number(time));
        record.insert("kind".into(), Value::String(kind.into()));
        record.insert("step".into(), Value::Number(step.into()));
        let values: Vec<(&str, f64)> = values.into_iter().collect();
        for &(name, value) in &values {
            record.insert(name.into(), number(value));
        }
        serde_json::to_writer(&mut self.file, &Value::Object(record))?;
        self.file.write_all(b"\n")?;
        self.file.flush()?;
        self.events.scalars(kind, step, values)
    }
}

fn number(value: f64) -> Value {
    Number::from_f64(value).map_or(Value::Null, Value::Number)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_are_one_json_object_per_line_and_appends_survive_reopening() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("metrics.jsonl");
        let mut log = MetricsLog::open(&path).unwrap();
        log.write("train", 10, [("loss", 1.5), ("bad", f64::NAN)])
            .unwrap();
        drop(log);
        MetricsLog::open(&path)
            .unwrap()
            .write("train", 20, [("loss", 0.5)])
            .unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<Value> = text
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len(), 2);
        assert_eq!(lines[0]["step"], 10);
        assert_eq!(lines[0]["loss"], 1.5);
        assert_eq!(lines[0]["bad"], Value::Null);
        assert_eq!(lines[1]["kind"], "train");
        assert_eq!(lines[1]["loss"], 0.5);
        // Each opening started its own TensorBoard file beside it, with its record.
        let events: Vec<_> = std::fs::read_dir(tmp.path())
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| {
                p.file_name()
                    .unwrap()
                    .to_string_lossy()
                    .starts_with("events.out.tfevents.")
            })
            .collect();
        assert_eq!(events.len(), 2, "{events:?}");
        for path in events {
            let records = crate::tensorboard::tests::records(&path);
            assert_eq!(records.len(), 2, "{}", path.display());
            assert!(records[1].windows(10).any(|w| w == b"train/loss"));
        }
    }
}
