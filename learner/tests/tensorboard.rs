//! The event files the learner and actors write (through `MetricsLog`) are what the
//! `tensorboard` package reads: its own event reader, in the tensorboard venv that
//! `make setup` builds, gets back every scalar with its step, from every file of a run
//! directory (a resumed run adds a file).

use std::process::Command;

use hrl_learner::MetricsLog;

#[test]
fn tensorboards_event_reader_reads_back_every_scalar_of_every_file() {
    let python = std::env::var("HRL_TENSORBOARD_PYTHON").unwrap_or_else(|_| {
        panic!("HRL_TENSORBOARD_PYTHON is unset: run `make setup` (it writes .cargo/config.toml)")
    });
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("jobs/job-1/learner");
    std::fs::create_dir_all(&run).unwrap();
    let path = run.join("metrics.jsonl");
    {
        let mut log = MetricsLog::open(&path).unwrap();
        for step in [10u64, 20, 30] {
            log.write(
                "train",
                step,
                [("image_loss", 100.0 / step as f64), ("skipped", f64::NAN)],
            )
            .unwrap();
        }
    }
    // A resumed run: a second file in the same directory.
    MetricsLog::open(&path)
        .unwrap()
        .write(
            "train",
            40,
            [("image_loss", 2.0), ("episode_return", -512.5)],
        )
        .unwrap();
    let script = r#"
import json, sys
from tensorboard.backend.event_processing import event_accumulator
acc = event_accumulator.EventAccumulator(sys.argv[1], size_guidance={"scalars": 0})
acc.Reload()
out = {tag: [[e.step, e.value] for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}
print(json.dumps(out, sort_keys=True))
"#;
    let output = Command::new(&python)
        .args(["-c", script])
        .arg(&run)
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let scalars: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    let tags: Vec<&String> = scalars.as_object().unwrap().keys().collect();
    assert_eq!(
        tags,
        ["train/episode_return", "train/image_loss"],
        "NaN left out"
    );
    let series = |tag: &str| -> Vec<(u64, f64)> {
        scalars[tag]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| (p[0].as_u64().unwrap(), p[1].as_f64().unwrap()))
            .collect()
    };
    let loss = series("train/image_loss");
    let steps: Vec<u64> = loss.iter().map(|p| p.0).collect();
    assert_eq!(steps, [10, 20, 30, 40]);
    for ((_, got), want) in loss.iter().zip([10.0, 5.0, 100.0 / 30.0, 2.0]) {
        assert!((got - want).abs() < 1e-5, "{loss:?}");
    }
    assert_eq!(series("train/episode_return"), [(40, -512.5)]);
}
