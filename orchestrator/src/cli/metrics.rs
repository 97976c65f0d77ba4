//! The study's metrics as DESIGN.md section 7 defines them, computed on the client from what
//! the JobService returns (evaluation rows, learner metric rows):
//!
//! - a navigation episode's `steps_to_first_reach` counts only when the episode reached the
//!   target (`hrl_envs` writes -1 otherwise), so its mean is over the successful episodes;
//! - a spread is the mean and the sample standard deviation of some values (over the
//!   episodes of a suite entry, or over the seeds' own means: callers say which);
//! - the solve point of a training run (Train or FineTune alike) is the number of
//!   environment steps (agent steps x action repeat) until the moving mean of the real
//!   training episode return over the last `window` episodes first exceeds the task's
//!   threshold.

use hrl_proto::v1 as pb;

/// Training episodes in the moving mean of the solve point, unless a caller says otherwise.
pub const DEFAULT_SOLVE_WINDOW: usize = 10;

pub const RETURN: &str = "return";
pub const SUCCESS: &str = "success";
pub const TARGETS_REACHED: &str = "targets_reached";
pub const STEPS_TO_FIRST_REACH: &str = "steps_to_first_reach";
pub const MEAN_ABS_SPEED_ERROR: &str = "mean_abs_speed_error";

/// Learner metrics a solve point is read from: the mean return of the actors' episodes
/// that finished since the previous record, how many there were, and the agent steps all
/// actors had taken (as replay received them).
const EPISODE_RETURN: &str = "episode_return";
const EPISODES_IN_RECORD: &str = "episodes_in_record";
const ENV_STEPS: &str = "env_steps";

/// Whether an episode's `value` of `metric` enters the metric's mean: every value does,
/// except a `steps_to_first_reach` of an episode that never reached the target (negative).
pub fn counts(metric: &str, value: f64) -> bool {
    metric != STEPS_TO_FIRST_REACH || value >= 0.0
}

/// Mean, sample standard deviation (none below two values) and count of some values.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Spread {
    pub mean: f64,
    pub sd: Option<f64>,
    pub n: usize,
}

/// The spread of `values`; `None` when there are none.
pub fn spread(values: impl IntoIterator<Item = f64>) -> Option<Spread> {
    let values: Vec<f64> = values.into_iter().collect();
    let n = values.len();
    if n == 0 {
        return None;
    }
    let mean = values.iter().sum::<f64>() / n as f64;
    let sd = (n >= 2).then(|| {
        let square: f64 = values.iter().map(|v| (v - mean).powi(2)).sum();
        (square / (n - 1) as f64).sqrt()
    });
    Some(Spread { mean, sd, n })
}

/// What a training run's metric rows say about its real episodes and its solve point.
#[derive(Clone, Debug, PartialEq)]
pub struct SolveSummary {
    /// Training episodes seen in the metric rows.
    pub episodes: usize,
    /// Environment steps (agent steps x action repeat) at the newest record.
    pub env_steps: Option<f64>,
    /// The mean return of the last `window` episodes (fewer while there are fewer).
    pub moving_mean: Option<f64>,
    /// Environment steps at the record where the moving mean over a full window first
    /// exceeded the threshold; `None` if it never did (or there is no threshold).
    pub solved_env_steps: Option<f64>,
}

/// The solve point of a run from its learner metric rows (in any order; sorted by learner
/// step here). A record carries the mean return and the count of the episodes that
/// finished since the previous one, so each of those episodes enters the moving mean with
/// its record's mean and its record's env steps (with `log_every = 1` a record seldom holds
/// more than one). The moving mean needs `window` episodes before it can cross.
pub fn solve_summary(
    rows: &[pb::MetricRow],
    action_repeat: u32,
    window: usize,
    threshold: Option<f64>,
) -> SolveSummary {
    let window = window.max(1);
    let mut rows: Vec<&pb::MetricRow> = rows.iter().collect();
    rows.sort_by_key(|r| r.step);
    let mut recent: std::collections::VecDeque<f64> = std::collections::VecDeque::new();
    let mut summary = SolveSummary {
        episodes: 0,
        env_steps: None,
        moving_mean: None,
        solved_env_steps: None,
    };
    for row in rows {
        let env_steps = row
            .values
            .get(ENV_STEPS)
            .map(|agent_steps| agent_steps * f64::from(action_repeat));
        if env_steps.is_some() {
            summary.env_steps = env_steps;
        }
        let Some(&mean) = row.values.get(EPISODE_RETURN) else {
            continue;
        };
        let finished = row
            .values
            .get(EPISODES_IN_RECORD)
            .map_or(1, |n| n.max(1.0) as usize);
        for _ in 0..finished {
            recent.push_back(mean);
            if recent.len() > window {
                recent.pop_front();
            }
        }
        summary.episodes += finished;
        let moving = recent.iter().sum::<f64>() / recent.len() as f64;
        summary.moving_mean = Some(moving);
        if let (None, Some(threshold), Some(steps)) =
            (summary.solved_env_steps, threshold, env_steps)
        {
            if recent.len() == window && moving > threshold {
                summary.solved_env_steps = Some(steps);
            }
        }
    }
    summary
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A learner record at `step`: `agent_steps` taken so far and, when `episodes` > 0,
    /// that many episodes of mean return `mean` finished since the previous record.
    pub(crate) fn record(step: i64, agent_steps: f64, episodes: u32, mean: f64) -> pb::MetricRow {
        let mut values = std::collections::HashMap::from([(ENV_STEPS.to_string(), agent_steps)]);
        if episodes > 0 {
            values.insert(EPISODE_RETURN.into(), mean);
            values.insert(EPISODES_IN_RECORD.into(), f64::from(episodes));
        }
        pb::MetricRow {
            step,
            values,
            ..Default::default()
        }
    }

    #[test]
    fn steps_to_first_reach_counts_only_episodes_that_reached_the_target() {
        let values = [812.0, -1.0, 400.0, -1.0];
        let counted: Vec<f64> = values
            .into_iter()
            .filter(|v| counts(STEPS_TO_FIRST_REACH, *v))
            .collect();
        assert_eq!(counted, [812.0, 400.0]);
        let s = spread(counted).unwrap();
        assert_eq!((s.mean, s.n), (606.0, 2));
        assert!(counts(RETURN, -1.0), "a return of -1 is a return");
    }

    #[test]
    fn a_spread_is_the_mean_and_the_sample_standard_deviation() {
        let s = spread([1.0, 2.0, 3.0, 6.0]).unwrap();
        assert_eq!(s.mean, 3.0);
        assert!((s.sd.unwrap() - (14.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(spread([5.0]).unwrap().sd, None);
        assert_eq!(spread(std::iter::empty()), None);
    }

    #[test]
    fn the_solve_point_is_where_the_moving_mean_first_crosses_in_env_steps() {
        // Window 3, threshold -100, action repeat 2. Returns per episode:
        // -300, -200 (rec 2: two episodes, mean -250 each), -50, -40, -30, -20.
        let rows = vec![
            record(1, 1000.0, 0, 0.0),
            record(2, 3000.0, 2, -250.0),
            record(3, 3500.0, 1, -50.0),  // window -250 -250 -50: -183.3
            record(4, 4000.0, 1, -40.0),  // -250 -50 -40: -113.3
            record(5, 4500.0, 1, -30.0),  // -50 -40 -30: -40 > -100: crossed
            record(6, 5000.0, 1, -500.0), // it falls again; the first crossing stays
        ];
        let mut shuffled = rows.clone();
        shuffled.reverse();
        let summary = solve_summary(&shuffled, 2, 3, Some(-100.0));
        assert_eq!(summary.solved_env_steps, Some(9000.0));
        assert_eq!(summary.episodes, 6);
        assert_eq!(summary.env_steps, Some(10000.0));
        assert_eq!(summary.moving_mean, Some((-40.0 - 30.0 - 500.0) / 3.0));
        // Director's action repeat of 1 halves the same run's env steps.
        assert_eq!(
            solve_summary(&rows, 1, 3, Some(-100.0)).solved_env_steps,
            Some(4500.0)
        );
        // One lucky episode cannot cross before the window is full.
        let early = vec![record(1, 100.0, 1, 0.0), record(2, 200.0, 1, -900.0)];
        assert_eq!(
            solve_summary(&early, 1, 3, Some(-100.0)).solved_env_steps,
            None
        );
        // No threshold: the summary, no solve point.
        let none = solve_summary(&rows, 2, 3, None);
        assert_eq!((none.episodes, none.solved_env_steps), (6, None));
    }
}
