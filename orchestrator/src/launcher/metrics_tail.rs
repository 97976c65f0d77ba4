//! Follows a JSONL metrics log while it grows (the learner's `metrics.jsonl`, an actor's
//! `episodes.jsonl`) and turns each complete record of one kind into a [`MetricRecord`]:
//! `{"time": s, "kind": "train", "step": n, "<name>": value, ...}`.

use std::collections::BTreeMap;
use std::io::{Read, Seek, SeekFrom};
use std::path::PathBuf;

/// One `train` record: its step, time and finite numeric values.
#[derive(Clone, Debug, PartialEq)]
pub struct MetricRecord {
    pub step: i64,
    pub time_ms: i64,
    pub values: BTreeMap<String, f64>,
}

pub struct MetricsTail {
    path: PathBuf,
    kind: &'static str,
    offset: u64,
    partial: String,
}

impl MetricsTail {
    /// The learner's `train` records.
    pub fn new(path: PathBuf) -> MetricsTail {
        MetricsTail::of_kind(path, "train")
    }

    /// Records whose `kind` is `kind` (an actor's episodes: `"episode"`).
    pub fn of_kind(path: PathBuf, kind: &'static str) -> MetricsTail {
        MetricsTail {
            path,
            kind,
            offset: 0,
            partial: String::new(),
        }
    }

    /// The records completed since the last call (none if the file does not exist yet).
    pub fn poll(&mut self) -> Vec<MetricRecord> {
        let Ok(mut file) = std::fs::File::open(&self.path) else {
            return Vec::new();
        };
        if file.seek(SeekFrom::Start(self.offset)).is_err() {
            return Vec::new();
        }
        let mut bytes = Vec::new();
        let Ok(read) = file.read_to_end(&mut bytes) else {
            return Vec::new();
        };
        self.offset += read as u64;
        self.partial.push_str(&String::from_utf8_lossy(&bytes));
        let Some(end) = self.partial.rfind('\n') else {
            return Vec::new();
        };
        let complete: String = self.partial.drain(..=end).collect();
        complete
            .lines()
            .filter_map(|line| parse_record(line, self.kind))
            .collect()
    }
}

fn parse_record(line: &str, kind: &str) -> Option<MetricRecord> {
    let value: serde_json::Value = serde_json::from_str(line).ok()?;
    let object = value.as_object()?;
    if object.get("kind")?.as_str()? != kind {
        return None;
    }
    let step = object.get("step")?.as_i64()?;
    let time_ms = (object.get("time").and_then(|t| t.as_f64()).unwrap_or(0.0) * 1000.0) as i64;
    let values = object
        .iter()
        .filter(|(name, _)| !["time", "kind", "step"].contains(&name.as_str()))
        .filter_map(|(name, v)| Some((name.clone(), v.as_f64().filter(|x| x.is_finite())?)))
        .collect();
    Some(MetricRecord {
        step,
        time_ms,
        values,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    #[test]
    fn only_complete_train_lines_become_records() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("metrics.jsonl");
        let mut tail = MetricsTail::new(path.clone());
        assert!(tail.poll().is_empty(), "no file yet");
        let mut file = std::fs::File::create(&path).unwrap();
        write!(
            file,
            "{{\"time\":1.5,\"kind\":\"train\",\"step\":1,\"model_loss\":2.0,\"bad\":null}}\n\
             {{\"time\":2.0,\"kind\":\"other\",\"step\":2}}\n{{\"time\":3.0,\"kind\":\"train\",\"st"
        )
        .unwrap();
        let records = tail.poll();
        assert_eq!(records.len(), 1);
        assert_eq!(records[0].step, 1);
        assert_eq!(records[0].time_ms, 1500);
        assert_eq!(
            records[0].values,
            BTreeMap::from([("model_loss".to_string(), 2.0)])
        );
        write!(file, "ep\":3,\"model_loss\":1.0}}\n").unwrap();
        let records = tail.poll();
        assert_eq!(records.iter().map(|r| r.step).collect::<Vec<_>>(), [3]);
        assert!(tail.poll().is_empty());
    }
}
