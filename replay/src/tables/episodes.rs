//! The episodes the actors finished, as read from the steps a table receives.
//!
//! Why this exists: a learning curve a researcher trusts is the actors' real episode return
//! against environment steps, not the learner's imagined return against updates. Every step of
//! every actor passes through its table, so the table is the one place that sees all of them,
//! in order per environment, whichever launcher started the actors and however many there are.
//! [`EpisodeLog`] follows each (actor, env) stream, sums the rewards of each episode and keeps
//! the last [`EpisodeLog::CAPACITY`] finished ones, numbered in finishing order; the learner
//! asks for the ones after the last it saw and logs them with its metrics.
//!
//! Conventions, those of the actor's own `episodes.jsonl`: an episode starts at an `is_first`
//! step, whose reward is not counted; its return is the sum of the rewards of the later steps,
//! its length their number; it ends at an `is_last` step. A stream that skips steps (a chunk
//! that never arrived: its `first_env_step` is not where the stream left off) or that starts
//! mid-episode drops the episode in progress instead of reporting a wrong return.
//!
//! `env_steps` counts every step the table received since this process started, live inserts
//! and chunks recovered from the log alike (a restarted replay re-reads its log through the same
//! path, so the count and the finished episodes come back as far as the log reaches).

use std::collections::{BTreeMap, HashMap, VecDeque};

use crate::chunk::{Chunk, Task};

/// One finished episode.
#[derive(Clone, Debug, PartialEq)]
pub struct FinishedEpisode {
    /// 1 for the first episode this table saw finish, then +1 per episode.
    pub index: u64,
    pub actor_id: u64,
    pub env_index: u32,
    /// The sum of the episode's rewards after its first step.
    pub score: f64,
    /// Its steps after the first.
    pub length: u64,
    /// Steps the table had received when the episode ended (its last step included).
    pub env_steps: u64,
    /// The task of the chunk holding its first step.
    pub task: Task,
}

impl From<FinishedEpisode> for hrl_proto::v1::FinishedEpisode {
    fn from(e: FinishedEpisode) -> Self {
        hrl_proto::v1::FinishedEpisode {
            index: e.index,
            actor_id: e.actor_id,
            env_index: e.env_index,
            score: e.score,
            length: e.length,
            env_steps: e.env_steps,
            task: e.task.name,
            params: e.task.params.into_iter().collect(),
        }
    }
}

impl From<hrl_proto::v1::FinishedEpisode> for FinishedEpisode {
    fn from(e: hrl_proto::v1::FinishedEpisode) -> Self {
        FinishedEpisode {
            index: e.index,
            actor_id: e.actor_id,
            env_index: e.env_index,
            score: e.score,
            length: e.length,
            env_steps: e.env_steps,
            task: Task {
                name: e.task,
                params: e.params.into_iter().collect(),
            },
        }
    }
}

/// What [`EpisodeLog::after`] returns.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EpisodesSince {
    /// Held episodes with an index above the one asked for, oldest first, at most the limit.
    pub episodes: Vec<FinishedEpisode>,
    /// Episodes finished so far (the index of the newest).
    pub finished: u64,
    /// Steps received so far.
    pub env_steps: u64,
    /// Episodes after the one asked for that are no longer held (the log keeps the newest
    /// [`EpisodeLog::CAPACITY`]).
    pub dropped: u64,
}

#[derive(Debug)]
struct Running {
    score: f64,
    length: u64,
    task: Task,
}

#[derive(Debug, Default)]
struct Stream {
    /// The `first_env_step` the next chunk of this stream must have to continue it.
    next_step: Option<u64>,
    running: Option<Running>,
}

/// Follows every (actor, env) stream of a table (see the module doc).
#[derive(Debug, Default)]
pub struct EpisodeLog {
    streams: HashMap<(u64, u32), Stream>,
    finished: VecDeque<FinishedEpisode>,
    count: u64,
    env_steps: u64,
}

impl EpisodeLog {
    /// Finished episodes held; older ones are dropped.
    pub const CAPACITY: usize = 4096;

    /// Reads the steps of `chunk`, the next chunk the table stores.
    pub fn observe(&mut self, chunk: &Chunk) {
        let stream = self
            .streams
            .entry((chunk.actor_id, chunk.env_index))
            .or_default();
        if stream.next_step != Some(chunk.first_env_step) {
            stream.running = None;
        }
        stream.next_step = Some(chunk.first_env_step + chunk.steps() as u64);
        for i in 0..chunk.steps() {
            self.env_steps += 1;
            if chunk.is_first[i] == 1 {
                stream.running = Some(Running {
                    score: 0.0,
                    length: 0,
                    task: chunk.task.clone(),
                });
            } else if let Some(running) = stream.running.as_mut() {
                running.score += f64::from(chunk.reward[i]);
                running.length += 1;
            }
            if chunk.is_last[i] == 1 {
                if let Some(done) = stream.running.take() {
                    self.count += 1;
                    if self.finished.len() == Self::CAPACITY {
                        self.finished.pop_front();
                    }
                    self.finished.push_back(FinishedEpisode {
                        index: self.count,
                        actor_id: chunk.actor_id,
                        env_index: chunk.env_index,
                        score: done.score,
                        length: done.length,
                        env_steps: self.env_steps,
                        task: done.task,
                    });
                }
            }
        }
    }

    /// The held episodes with an index above `after`, oldest first, at most `limit`.
    pub fn after(&self, after: u64, limit: usize) -> EpisodesSince {
        let oldest_held = self.finished.front().map_or(self.count + 1, |e| e.index);
        let episodes: Vec<FinishedEpisode> = self
            .finished
            .iter()
            .filter(|e| e.index > after)
            .take(limit)
            .cloned()
            .collect();
        EpisodesSince {
            episodes,
            finished: self.count,
            env_steps: self.env_steps,
            dropped: oldest_held.saturating_sub(after.saturating_add(1)),
        }
    }
}

/// The mean and population std of `values` (`None` when empty).
pub fn mean_std(values: impl IntoIterator<Item = f64>) -> Option<(f64, f64)> {
    let (mut n, mut sum, mut sum_sq) = (0u64, 0.0, 0.0);
    for v in values {
        n += 1;
        sum += v;
        sum_sq += v * v;
    }
    if n == 0 {
        return None;
    }
    let mean = sum / n as f64;
    Some((mean, (sum_sq / n as f64 - mean * mean).max(0.0).sqrt()))
}

/// The metrics a learner record carries about `new` episodes (those finished since its last
/// record): `episode_return` (mean), `episode_return_std`, `episode_length` (mean) and
/// `episodes_in_record`; and, when `param_bin > 0`, `episode_return/<key>=<bin>` per task
/// parameter, the mean return of the episodes whose parameter rounds to `bin` on a grid of
/// width `param_bin` (a walker's `v_target` 1.3 is in bin 1.5 at width 0.5). Nothing for no
/// episodes.
pub fn episode_metrics(new: &[FinishedEpisode], param_bin: f64) -> Vec<(String, f64)> {
    let Some((mean, std)) = mean_std(new.iter().map(|e| e.score)) else {
        return Vec::new();
    };
    let length = new.iter().map(|e| e.length as f64).sum::<f64>() / new.len() as f64;
    let mut out = vec![
        ("episode_return".to_string(), mean),
        ("episode_return_std".to_string(), std),
        ("episode_length".to_string(), length),
        ("episodes_in_record".to_string(), new.len() as f64),
    ];
    if param_bin > 0.0 {
        let mut bins: BTreeMap<String, Vec<f64>> = BTreeMap::new();
        for e in new {
            for (key, value) in &e.task.params {
                if !value.is_finite() {
                    continue;
                }
                let bin = (value / param_bin).round() * param_bin;
                // `+ 0.0` turns a -0 bin into 0.
                let bin = format_bin(bin + 0.0);
                bins.entry(format!("episode_return/{key}={bin}"))
                    .or_default()
                    .push(e.score);
            }
        }
        for (name, scores) in bins {
            let mean = scores.iter().sum::<f64>() / scores.len() as f64;
            out.push((name, mean));
        }
    }
    out
}

/// A bin value as written in a metric name: shortest form, at most 6 decimals.
fn format_bin(bin: f64) -> String {
    let text = format!("{bin:.6}");
    let text = text.trim_end_matches('0').trim_end_matches('.');
    if text == "-0" {
        "0".into()
    } else {
        text.into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::chunk::tests::test_chunk;

    /// A chunk of `rewards.len()` steps of (actor 1, env `env`) starting at `first_env_step`,
    /// with `is_first` / `is_last` at the given steps and task parameter `v_target = v`.
    fn chunk(
        env: u32,
        first_env_step: u64,
        rewards: &[f32],
        firsts: &[usize],
        lasts: &[usize],
        v: f64,
    ) -> Chunk {
        let mut c = test_chunk(1, first_env_step + 1, rewards.len(), 0, 1);
        c.env_index = env;
        c.first_env_step = first_env_step;
        c.reward = rewards.to_vec();
        c.is_first = vec![0; rewards.len()];
        c.is_last = vec![0; rewards.len()];
        for &i in firsts {
            c.is_first[i] = 1;
        }
        for &i in lasts {
            c.is_last[i] = 1;
        }
        c.task = Task {
            name: "walker_speed".into(),
            params: [("v_target".to_string(), v)].into(),
        };
        c
    }

    #[test]
    fn an_episode_across_chunks_sums_the_rewards_after_its_first_step() {
        let mut log = EpisodeLog::default();
        log.observe(&chunk(0, 0, &[9.0, 1.0, 2.0], &[0], &[], 1.3));
        assert!(log.after(0, 10).episodes.is_empty());
        log.observe(&chunk(0, 3, &[3.0, 4.0, 5.0], &[2], &[1], 1.3));
        let got = log.after(0, 10);
        assert_eq!(got.finished, 1);
        assert_eq!(got.env_steps, 6);
        let e = &got.episodes[0];
        assert_eq!((e.index, e.score, e.length, e.env_steps), (1, 10.0, 4, 5));
        assert_eq!(e.task.params["v_target"], 1.3);
    }

    #[test]
    fn streams_of_different_envs_do_not_mix_and_a_gap_drops_the_episode_in_progress() {
        let mut log = EpisodeLog::default();
        log.observe(&chunk(0, 0, &[0.0, 1.0], &[0], &[], 0.5));
        log.observe(&chunk(1, 0, &[0.0, 10.0], &[0], &[], 2.0));
        log.observe(&chunk(1, 2, &[10.0], &[], &[0], 2.0));
        // env 0 skips steps 2..4: its episode is dropped, not reported with a wrong return.
        log.observe(&chunk(0, 4, &[1.0, 1.0], &[], &[1], 0.5));
        let got = log.after(0, 10);
        assert_eq!(got.finished, 1);
        assert_eq!(got.episodes[0].env_index, 1);
        assert_eq!(got.episodes[0].score, 20.0);
        // A stream that starts mid-episode reports nothing until its next first step.
        log.observe(&chunk(2, 7, &[5.0, 5.0, 0.0, 1.0], &[2], &[1, 3], 1.0));
        let got = log.after(1, 10);
        assert_eq!(got.episodes.len(), 1);
        assert_eq!((got.episodes[0].score, got.episodes[0].length), (1.0, 1));
    }

    #[test]
    fn after_returns_only_newer_episodes_and_counts_those_no_longer_held() {
        let mut log = EpisodeLog::default();
        let total = EpisodeLog::CAPACITY as u64 + 10;
        for k in 0..total {
            log.observe(&chunk(0, 2 * k, &[0.0, k as f32], &[0], &[1], 1.0));
        }
        let all = log.after(0, usize::MAX);
        assert_eq!(all.finished, total);
        assert_eq!(all.episodes.len(), EpisodeLog::CAPACITY);
        assert_eq!(all.dropped, 10);
        assert_eq!(all.episodes[0].index, 11);
        let newest = log.after(total - 2, usize::MAX);
        assert_eq!(newest.dropped, 0);
        let scores: Vec<f64> = newest.episodes.iter().map(|e| e.score).collect();
        assert_eq!(scores, [(total - 2) as f64, (total - 1) as f64]);
        assert_eq!(log.after(total - 10, 3).episodes.len(), 3);
        assert!(log.after(total, 10).episodes.is_empty());
    }

    #[test]
    fn episode_metrics_give_the_mean_std_and_the_mean_per_parameter_bin() {
        let episode = |score: f64, v: f64| FinishedEpisode {
            index: 0,
            actor_id: 1,
            env_index: 0,
            score,
            length: 10,
            env_steps: 0,
            task: Task {
                name: "walker_speed".into(),
                params: [("v_target".to_string(), v)].into(),
            },
        };
        let new = [episode(1.0, 1.3), episode(3.0, 1.6), episode(8.0, -0.1)];
        let metrics: BTreeMap<String, f64> = episode_metrics(&new, 0.5).into_iter().collect();
        assert_eq!(metrics["episode_return"], 4.0);
        assert!((metrics["episode_return_std"] - (26.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(metrics["episode_length"], 10.0);
        assert_eq!(metrics["episodes_in_record"], 3.0);
        assert_eq!(metrics["episode_return/v_target=1.5"], 2.0);
        assert_eq!(metrics["episode_return/v_target=0"], 8.0);
        assert_eq!(metrics.len(), 6);
        assert!(!episode_metrics(&new, 0.0)
            .iter()
            .any(|(k, _)| k.contains('/')));
        assert!(episode_metrics(&[], 0.5).is_empty());
    }
}
