//! Cuts each env's stream of steps into fixed-length chunks (DESIGN.md section 4).
//!
//! Why this exists: replay stitches sequences across chunk boundaries only when a chunk's
//! `first_env_step` continues its predecessor's in the same (actor, env) stream, and drops a
//! resent chunk by its (actor id, sequence). Both numbers are decided here, in one place:
//! - `sequence`: per actor, strictly increasing over all its envs, starting at
//!   `first_sequence` (a restarted actor passes replay's `LastSequence + 1`).
//! - `first_env_step` and `episode_id` count up from `(first_sequence + 1) x steps`, which is
//!   larger than any value in a chunk the actor stored before a restart (an episode has at
//!   least one step, and the steps an env stored before are at most `steps` per sequence
//!   number used), so a restarted actor never links to or merges with its old streams.
//!
//! A step is stored with the action that led to it (zeros on `is_first`), the convention of
//! `hrl_agent::Batch`.

use hrl_replay::chunk::{Chunk, Task};

/// One env's step as the actor observed it.
pub struct StepRecord<'a> {
    pub image: &'a [u8],
    pub proprio: &'a [f32],
    /// The action that led here (ignored, stored as zeros, on `is_first`).
    pub action: &'a [f32],
    pub reward: f32,
    pub is_first: bool,
    pub is_last: bool,
    pub is_terminal: bool,
    pub task: &'a Task,
    pub policy_version: u64,
}

struct Stream {
    chunk: Chunk,
    next_env_step: u64,
    episode_id: u64,
}

/// Per-env chunk buffers of one actor.
pub struct ChunkWriter {
    actor_id: u64,
    steps: usize,
    next_sequence: u64,
    streams: Vec<Stream>,
}

impl ChunkWriter {
    /// `steps` per chunk (C), `num_envs` streams; sequences start at `first_sequence`.
    pub fn new(
        actor_id: u64,
        num_envs: usize,
        steps: usize,
        proprio_size: usize,
        action_size: usize,
        first_sequence: u64,
    ) -> ChunkWriter {
        let base = first_sequence
            .saturating_add(1)
            .saturating_mul(steps as u64);
        let streams = (0..num_envs)
            .map(|env| Stream {
                chunk: empty_chunk(actor_id, env as u32, proprio_size, action_size, steps),
                next_env_step: base,
                episode_id: base,
            })
            .collect();
        ChunkWriter {
            actor_id,
            steps,
            next_sequence: first_sequence,
            streams,
        }
    }

    pub fn actor_id(&self) -> u64 {
        self.actor_id
    }

    /// The sequence number the next finished chunk gets.
    pub fn next_sequence(&self) -> u64 {
        self.next_sequence
    }

    /// Appends one step of env `env`; returns the chunk it completed, if any.
    pub fn push(&mut self, env: usize, step: &StepRecord) -> Option<Chunk> {
        let stream = &mut self.streams[env];
        let chunk = &mut stream.chunk;
        if chunk.reward.is_empty() {
            chunk.first_env_step = stream.next_env_step;
            chunk.task = step.task.clone();
        }
        if step.is_first {
            stream.episode_id += 1;
        }
        stream.next_env_step += 1;
        chunk.image.extend_from_slice(step.image);
        chunk.proprio.extend_from_slice(step.proprio);
        if step.is_first {
            chunk
                .action
                .extend(std::iter::repeat_n(0.0, chunk.action_size));
        } else {
            chunk.action.extend_from_slice(step.action);
        }
        chunk.reward.push(step.reward);
        chunk.is_first.push(step.is_first as u8);
        chunk.is_last.push(step.is_last as u8);
        chunk.is_terminal.push(step.is_terminal as u8);
        chunk.episode_id.push(stream.episode_id);
        chunk.policy_version.push(step.policy_version);
        if chunk.reward.len() < self.steps {
            return None;
        }
        let fresh = empty_chunk(
            self.actor_id,
            env as u32,
            chunk.proprio_size,
            chunk.action_size,
            self.steps,
        );
        let mut full = std::mem::replace(chunk, fresh);
        full.sequence = self.next_sequence;
        self.next_sequence += 1;
        Some(full)
    }
}

fn empty_chunk(
    actor_id: u64,
    env_index: u32,
    proprio_size: usize,
    action_size: usize,
    steps: usize,
) -> Chunk {
    Chunk {
        actor_id,
        env_index,
        sequence: 0,
        first_env_step: 0,
        task: Task::default(),
        proprio_size,
        action_size,
        image: Vec::with_capacity(steps * hrl_replay::chunk::IMAGE_BYTES),
        proprio: Vec::with_capacity(steps * proprio_size),
        action: Vec::with_capacity(steps * action_size),
        reward: Vec::with_capacity(steps),
        is_first: Vec::with_capacity(steps),
        is_last: Vec::with_capacity(steps),
        is_terminal: Vec::with_capacity(steps),
        episode_id: Vec::with_capacity(steps),
        policy_version: Vec::with_capacity(steps),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn feed(
        writer: &mut ChunkWriter,
        env: usize,
        t: u64,
        first: bool,
        last: bool,
    ) -> Option<Chunk> {
        let image = vec![t as u8; hrl_replay::chunk::IMAGE_BYTES];
        let task = Task {
            name: "walker_speed".into(),
            params: [("v_target".to_string(), 2.0)].into(),
        };
        writer.push(
            env,
            &StepRecord {
                image: &image,
                proprio: &[],
                action: &[0.5, -0.5],
                reward: t as f32,
                is_first: first,
                is_last: last,
                is_terminal: false,
                task: &task,
                policy_version: 7,
            },
        )
    }

    #[test]
    fn chunks_are_numbered_per_actor_and_continue_their_env_stream() {
        let mut writer = ChunkWriter::new(3, 2, 4, 0, 2, 10);
        let mut done = Vec::new();
        for t in 0..8u64 {
            for env in 0..2 {
                let first = t == 0 || t == 5;
                let last = t == 4;
                done.extend(feed(&mut writer, env, t, first, last));
            }
        }
        // 2 envs x 8 steps = 4 chunks of 4, in completion order env 0, env 1, env 0, env 1.
        let ids: Vec<(u32, u64, u64)> = done
            .iter()
            .map(|c| (c.env_index, c.sequence, c.first_env_step))
            .collect();
        assert_eq!(
            ids,
            vec![(0, 10, 44), (1, 11, 44), (0, 12, 48), (1, 13, 48)]
        );
        let c = &done[2];
        c.validate().unwrap();
        assert_eq!(c.reward, vec![4.0, 5.0, 6.0, 7.0]);
        assert_eq!(c.is_first, vec![0, 1, 0, 0]);
        assert_eq!(c.is_last, vec![1, 0, 0, 0]);
        // The episode that began at t=5 has a new id; t=4 belongs to the first episode.
        assert_eq!(c.episode_id[0], done[0].episode_id[0]);
        assert_eq!(c.episode_id[1], c.episode_id[0] + 1);
        // Actions on is_first are zeros; others are the action that led to the step.
        assert_eq!(&c.action[2..4], &[0.0, 0.0]);
        assert_eq!(&c.action[0..2], &[0.5, -0.5]);
        assert_eq!(c.policy_version, vec![7; 4]);
        assert_eq!(c.task.params["v_target"], 2.0);
        assert_eq!(writer.next_sequence(), 14);
    }

    #[test]
    fn a_restarted_actor_starts_past_every_old_step_and_episode() {
        let mut before = ChunkWriter::new(1, 1, 2, 0, 2, 0);
        let mut old = Vec::new();
        for t in 0..6u64 {
            old.extend(feed(&mut before, 0, t, true, true)); // one-step episodes
        }
        let resume_at = before.next_sequence();
        let mut after = ChunkWriter::new(1, 1, 2, 0, 2, resume_at);
        let new = feed(&mut after, 0, 0, true, false)
            .or_else(|| feed(&mut after, 0, 1, false, false))
            .unwrap();
        let old_last_step = old.iter().map(|c| c.first_env_step + 2).max().unwrap();
        let old_last_episode = old.iter().flat_map(|c| c.episode_id.clone()).max().unwrap();
        assert!(new.first_env_step >= old_last_step);
        assert!(new.episode_id[0] > old_last_episode);
        assert_eq!(new.sequence, resume_at);
    }
}
