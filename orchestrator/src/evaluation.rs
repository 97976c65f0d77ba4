//! An Evaluate job's results file, `evaluation.jsonl`, written by `hrl-eval`: one line per
//! finished episode,
//!
//! ```text
//! {"task":"walker_speed","mode":"eval","params":{"v_target":2.0},"episode":0,
//!  "metrics":{"return":312.5,"mean_reward":0.62,"mean_abs_speed_error":0.41,"length":500}}
//! ```
//!
//! Each metric of a line becomes one evaluation row `(job, task, task params, episode,
//! metric, value)`.

use std::collections::BTreeMap;
use std::path::Path;

use hrl_proto::v1 as pb;
use serde::Deserialize;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Line {
    task: String,
    mode: String,
    params: BTreeMap<String, f64>,
    episode: i32,
    metrics: BTreeMap<String, f64>,
}

/// The rows of `path`, in file order (metrics of one episode by name). A malformed line is
/// an error naming its number; nothing is half-read.
pub fn read_rows(path: &Path, job: &str) -> Result<Vec<pb::EvaluationRow>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    parse_rows(&text, job).map_err(|e| format!("{}: {e}", path.display()))
}

pub fn parse_rows(text: &str, job: &str) -> Result<Vec<pb::EvaluationRow>, String> {
    let mut rows = Vec::new();
    for (number, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let line: Line =
            serde_json::from_str(line).map_err(|e| format!("line {}: {e}", number + 1))?;
        let task = pb::TaskSpec {
            name: line.task,
            mode: line.mode,
            params: line.params.into_iter().collect(),
        };
        for (metric, value) in line.metrics {
            rows.push(pb::EvaluationRow {
                job_id: job.to_string(),
                task: Some(task.clone()),
                episode: line.episode,
                metric,
                value,
            });
        }
    }
    if rows.is_empty() {
        return Err("no finished episode".into());
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_metric_of_an_episode_is_one_row() {
        let text = concat!(
            r#"{"task":"walker_speed","mode":"eval","params":{"v_target":2.0},"episode":0,"metrics":{"return":3.5,"length":500}}"#,
            "\n",
            r#"{"task":"walker_speed","mode":"eval","params":{"v_target":3.0},"episode":1,"metrics":{"return":1.0}}"#,
            "\n"
        );
        let rows = parse_rows(text, "job-4").unwrap();
        let flat: Vec<(f64, i32, &str, f64)> = rows
            .iter()
            .map(|r| {
                let task = r.task.as_ref().unwrap();
                (
                    task.params["v_target"],
                    r.episode,
                    r.metric.as_str(),
                    r.value,
                )
            })
            .collect();
        assert_eq!(
            flat,
            [
                (2.0, 0, "length", 500.0),
                (2.0, 0, "return", 3.5),
                (3.0, 1, "return", 1.0)
            ]
        );
        assert!(rows.iter().all(|r| r.job_id == "job-4"));
    }

    #[test]
    fn a_malformed_or_empty_file_is_an_error_naming_the_line() {
        let text = "{\"task\":\"walker_speed\",\"mode\":\"eval\",\"params\":{},\"episode\":0,\"metrics\":{}}\n{oops\n";
        let e = parse_rows(text, "job-1").unwrap_err();
        assert!(e.starts_with("line 2:"), "{e}");
        assert_eq!(parse_rows("", "job-1").unwrap_err(), "no finished episode");
    }
}
