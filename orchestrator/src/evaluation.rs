//! An Evaluate job's results file, `evaluation.jsonl`, written by `hrl-eval`: one line per
//! finished episode,
//!
//! ```text
//! {"task":"walker_speed","mode":"eval","params":{"v_target":2.0},"episode":0,
//!  "metrics":{"return":312.5,"mean_reward":0.62,"mean_abs_speed_error":0.41,"length":500}}
//! ```
//!
//! Each metric of a line becomes one evaluation row `(job, task, task params, episode,
//! metric, value)`. A navigation episode's line also carries `"top_down"` (the torso's path,
//! the targets and the walls: `hrl_actor::TopDown`), which becomes one [`pb::TopDownView`].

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
    #[serde(default)]
    top_down: Option<TopDownLine>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TopDownLine {
    path: Vec<[f32; 2]>,
    targets: Vec<[f32; 2]>,
    walls: Vec<[f32; 4]>,
}

/// An evaluation's rows and, for navigation tasks, its episodes seen from above.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Evaluation {
    pub rows: Vec<pb::EvaluationRow>,
    pub top_down: Vec<pb::TopDownView>,
}

impl Evaluation {
    /// The `results` event of a recorded evaluation: "N evaluation rows [and M top-down
    /// views] recorded".
    pub fn recorded(&self) -> String {
        let views = match self.top_down.len() {
            0 => String::new(),
            n => format!(" and {n} top-down views"),
        };
        format!("{} evaluation rows{views} recorded", self.rows.len())
    }
}

/// The evaluation in `path`: rows in file order (metrics of one episode by name), top-down
/// views in episode order. A malformed line is an error naming its number; nothing is
/// half-read.
pub fn read(path: &Path, job: &str) -> Result<Evaluation, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    parse(&text, job).map_err(|e| format!("{}: {e}", path.display()))
}

pub fn parse(text: &str, job: &str) -> Result<Evaluation, String> {
    let mut rows = Vec::new();
    let mut top_down = Vec::new();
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
        if let Some(view) = line.top_down {
            top_down.push(pb::TopDownView {
                task: Some(task.clone()),
                episode: line.episode,
                path: view.path.into_iter().flatten().collect(),
                targets: view.targets.into_iter().flatten().collect(),
                walls: view.walls.into_iter().flatten().collect(),
            });
        }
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
    Ok(Evaluation { rows, top_down })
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
        let evaluation = parse(text, "job-4").unwrap();
        assert!(
            evaluation.top_down.is_empty(),
            "walker_speed has no top-down view"
        );
        let rows = evaluation.rows;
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
        let e = parse(text, "job-1").unwrap_err();
        assert!(e.starts_with("line 2:"), "{e}");
        assert_eq!(parse("", "job-1").unwrap_err(), "no finished episode");
    }

    #[test]
    fn a_navigation_line_with_its_top_down_view_gives_the_metric_rows() {
        let text = r#"{"task":"ant_box5","mode":"eval","params":{"target_x":1.0,"target_y":2.0},"episode":3,"metrics":{"return":-8.0,"success":0.0},"top_down":{"path":[[0.0,0.0],[0.1,0.0]],"targets":[[1.0,2.0]],"walls":[[0.0,5.0,5.0,0.5]]}}"#;
        let evaluation = parse(text, "job-2").unwrap();
        let metrics: Vec<(&str, f64, i32)> = evaluation
            .rows
            .iter()
            .map(|r| (r.metric.as_str(), r.value, r.episode))
            .collect();
        assert_eq!(metrics, [("return", -8.0, 3), ("success", 0.0, 3)]);
        let [view] = evaluation.top_down.as_slice() else {
            panic!("one view: {:?}", evaluation.top_down);
        };
        assert_eq!(view.episode, 3);
        assert_eq!(view.task.as_ref().unwrap().params["target_y"], 2.0);
        assert_eq!(view.path, [0.0, 0.0, 0.1, 0.0]);
        assert_eq!(view.targets, [1.0, 2.0]);
        assert_eq!(view.walls, [0.0, 5.0, 5.0, 0.5]);
        assert_eq!(
            evaluation.recorded(),
            "2 evaluation rows and 1 top-down views recorded"
        );
        for (from, to) in [(r#""top_down""#, r#""top_dawn""#), ("[0.1,0.0]", "[0.1]")] {
            let bad = text.replace(from, to);
            let e = parse(&bad, "job-2").unwrap_err();
            assert!(e.starts_with("line 1:"), "{e}");
        }
    }
}
