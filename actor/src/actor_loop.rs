//! The actor process's loop: step the envs with the policy, cut chunks, send them to replay,
//! swap in newer parameters between steps, report every finished episode.
//!
//! One iteration: poll params (never waits) -> policy on the current observations -> append
//! each env's step to its chunk (sending full chunks) -> step the envs. Episodes go to
//! `<run_dir>/episodes.jsonl` (`kind = "episode"`: return, length, policy version, task
//! parameters and the task's own metrics) and to the log.
//!
//! Identity: a configured `actor_id` (the local launcher numbers its actors and mints each
//! one a token bound to its id) or, with `actor_id = 0`, an id replay assigns at first
//! contact (Register, with the job's shared actor token: what the pods of a Kubernetes
//! Deployment get). Env i is seeded `seed + i + 1000 x actor_id`.
//!
//! On start the actor asks replay for the last sequence number it holds from this
//! `actor_id`, so a restarted actor continues after it and nothing is sent twice. On
//! shutdown (or `max_env_steps`) it flushes: waits up to `flush_timeout_secs` until replay
//! acknowledged every buffered chunk; the partial chunks of the episodes in progress are
//! dropped, never half-sent. When replay holds inserts back (its rate limiter waits for the
//! learner) the actor waits in `send`, and a shutdown then drops the chunk it could not
//! buffer; the summary counts only buffered chunks (`next_sequence = first_sequence +
//! chunks`) and how many of them replay acknowledged.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use hrl_agent::{build, AgentError, Obs, PolicyMode};
use hrl_learner::{
    ConfigError, GrpcParamsSource, MetricsLog, ParamsError, ParamsSource, ShmParamsSource,
    Transport,
};
use hrl_proto::credential::{Credential, Role, TOKEN_ENV};
use hrl_replay::chunk::Task;
use hrl_replay::{
    register_actor, ChunkSink, GrpcChunkSink, ShmChunkSink, Shutdown, SinkError, SinkOptions,
    SinkStats,
};
use thiserror::Error;
use tracing::{info, info_span, warn};

use crate::chunker::{ChunkWriter, StepRecord};
use crate::config::ActorConfig;
use crate::{EnvError, EnvSpec, EnvVec, IMAGE_BYTES};

#[derive(Debug, Error)]
pub enum ActorError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error(transparent)]
    Agent(#[from] AgentError),
    #[error("replay: {0}")]
    Replay(#[from] SinkError),
    #[error("params: {0}")]
    Params(#[from] ParamsError),
    #[error(
        "[agent] {field} = {configured} but task '{task}' has {actual}; set \
         \"{field}={actual}\" in [agent] overrides (the learner's too)"
    )]
    Shape {
        field: &'static str,
        configured: usize,
        actual: usize,
        task: String,
    },
    #[error("interrupted by a shutdown signal before the evaluation finished (nothing written)")]
    Interrupted,
    #[error(
        "replay holds sequence number u64::MAX from actor {actor_id} in table '{table}': \
         nothing can follow it; give this actor another actor_id"
    )]
    SequenceExhausted { actor_id: u64, table: String },
    #[error("credentials: {0}")]
    Credentials(String),
    #[error("{what} {path}: {source}")]
    Io {
        what: &'static str,
        path: std::path::PathBuf,
        source: std::io::Error,
    },
}

/// What one run of the loop did.
#[derive(Clone, Debug)]
pub struct ActorSummary {
    /// Configured, or assigned by replay (`actor_id = 0`).
    pub actor_id: u64,
    pub env_steps: u64,
    pub chunks: u64,
    pub episodes: u64,
    pub first_sequence: u64,
    pub next_sequence: u64,
    pub params_version: u64,
    /// From the first env step to the end of the final flush.
    pub seconds: f64,
    pub sink: SinkStats,
}

/// Per-env running episode totals.
#[derive(Clone, Default)]
struct Episode {
    score: f64,
    length: u64,
}

/// Runs the actor until `shutdown` or `max_env_steps`.
pub fn run(config: &ActorConfig, shutdown: &Shutdown) -> Result<ActorSummary, ActorError> {
    // Who this actor is, and the credential it sends to replay and the learner: its
    // configured id with that id's token, or (actor_id = 0) an id replay assigns.
    let (actor_id, credential) = identity(config, shutdown)?;
    let _span = info_span!("actor", actor_id, task = %config.envs.task).entered();
    let io = |what, path: &std::path::Path| {
        let path = path.to_path_buf();
        move |source| ActorError::Io { what, path, source }
    };
    std::fs::create_dir_all(&config.run_dir).map_err(io("creating", &config.run_dir))?;
    let episodes_path = config.run_dir.join("episodes.jsonl");
    let mut episodes_log =
        MetricsLog::open(&episodes_path).map_err(io("opening", &episodes_path))?;

    let spec = EnvSpec {
        name: config.envs.task.clone(),
        mode: config.envs.mode.clone(),
        seed: config
            .envs
            .seed
            .wrapping_add(1000u64.wrapping_mul(actor_id)),
        action_repeat: config.envs.action_repeat,
        params: config.envs.params.clone(),
        layout: config.envs.layout.clone(),
    };
    tch::set_num_threads(config.torch_threads as i32);
    let mut envs = EnvVec::new(&spec, config.envs.count)?;
    let mut agent_section = config.agent.clone();
    // Acting runs on the CPU whatever device the learner trains on.
    agent_section.overrides.push("device=cpu".into());
    let agent_config = agent_section.agent_config()?;
    for (field, configured, actual) in [
        ("action_size", agent_config.action_size, envs.action_size()),
        (
            "proprio_size",
            agent_config.proprio_size,
            envs.proprio_size(),
        ),
    ] {
        if configured != actual {
            return Err(ActorError::Shape {
                field,
                configured,
                actual,
                task: spec.name.clone(),
            });
        }
    }
    let mut agent = build(agent_config)?;

    let options = SinkOptions {
        // `send` gives up after this long with a full buffer and the loop asks again, so
        // that a shutdown is seen while replay holds inserts back (the train ratio).
        full_timeout: Duration::from_secs(1),
        credential: credential.clone(),
        tls: config.replay.tls.clone(),
        ..SinkOptions::default()
    };
    let replay = &config.replay;
    let mut sink: Box<dyn ChunkSink> = match replay.transport {
        Transport::Shm => Box::new(ShmChunkSink::new(&replay.shm_prefix, options)?),
        Transport::Grpc => Box::new(GrpcChunkSink::connect(&replay.address, options)?),
    };
    let first_sequence = resume_sequence(sink.as_mut(), &replay.table, actor_id, shutdown)?;
    let mut params: Box<dyn ParamsSource> = match config.params.transport {
        Transport::Shm => Box::new(ShmParamsSource::new(&config.params.shm_service)?),
        Transport::Grpc => Box::new(GrpcParamsSource::connect(
            &config.params.address,
            credential,
            config.params.tls.as_ref(),
        )?),
    };
    let (n, a, p) = (envs.num_envs(), envs.action_size(), envs.proprio_size());
    let mut writer = ChunkWriter::new(actor_id, n, config.chunk_steps, p, a, first_sequence);
    info!(
        actor_id,
        task = %spec.name,
        envs = n,
        first_sequence,
        "acting"
    );

    let mut state = agent.initial_state(n);
    let mut previous_actions = vec![0.0f32; n * a];
    let mut version = 0u64;
    let mut totals = vec![Episode::default(); n];
    let (mut env_steps, mut chunks, mut finished) = (0u64, 0u64, 0u64);
    let started = Instant::now();
    let mut buffers = envs.reset()?.clone();
    let mut unsent = false;
    loop {
        if unsent {
            break;
        }
        if shutdown.is_triggered() {
            info!("shutdown requested");
            break;
        }
        if config.max_env_steps > 0 && env_steps >= config.max_env_steps {
            info!(env_steps, "max_env_steps reached");
            break;
        }
        if let Some(update) = params.poll()? {
            agent.load_params(&update.blob)?;
            info!(
                version = update.version,
                learner_step = update.learner_step,
                "params swapped in"
            );
            version = update.version;
        }
        let obs = Obs {
            n,
            image: buffers.image.clone(),
            proprio: buffers.proprio.clone(),
            reward: buffers.reward.clone(),
            is_first: buffers.is_first.clone(),
        };
        let actions = agent.policy(&obs, &mut state, PolicyMode::Sample)?;
        for i in 0..n {
            let task = Task {
                name: spec.name.clone(),
                params: buffers.task_params[i].clone(),
            };
            let is_first = buffers.is_first[i] == 1;
            let is_last = buffers.is_last[i] == 1;
            let record = StepRecord {
                image: &buffers.image[i * IMAGE_BYTES..(i + 1) * IMAGE_BYTES],
                proprio: &buffers.proprio[i * p..(i + 1) * p],
                action: &previous_actions[i * a..(i + 1) * a],
                reward: buffers.reward[i],
                is_first,
                is_last,
                is_terminal: buffers.is_terminal[i] == 1,
                task: &task,
                policy_version: version,
            };
            if let Some(chunk) = writer.push(i, &record) {
                if !send(sink.as_mut(), &replay.table, chunk.encode(), shutdown)? {
                    // Shutdown while replay held inserts back: the chunk was never buffered
                    // (so never acknowledged); it and the steps after it are dropped.
                    unsent = true;
                    break;
                }
                chunks += 1;
            }
            let total = &mut totals[i];
            if is_first {
                *total = Episode::default();
            } else {
                total.score += f64::from(buffers.reward[i]);
                total.length += 1;
            }
            if is_last {
                finished += 1;
                report_episode(
                    &mut episodes_log,
                    env_steps,
                    i,
                    total,
                    version,
                    &task,
                    &buffers.metrics[i],
                );
            }
        }
        for rejection in sink.take_rejections() {
            warn!(sequence = rejection.sequence, reason = %rejection.reason, "replay rejected a chunk");
        }
        previous_actions.copy_from_slice(&actions);
        buffers.clone_from(envs.step(&actions)?);
        env_steps += n as u64;
        if env_steps % (100 * n as u64) == 0 {
            let rate = env_steps as f64 / started.elapsed().as_secs_f64().max(1e-9);
            let sink_stats = sink.stats();
            // Every chunk below `acknowledged_below` has been answered by replay (the fault
            // suite reads this from an actor it then kills with SIGKILL).
            let acknowledged_below = sink_stats.oldest_unacked.unwrap_or(first_sequence + chunks);
            info!(
                env_steps,
                chunks,
                acknowledged = sink_stats.acknowledged(),
                acknowledged_below,
                episodes = finished,
                steps_per_second = rate,
                params_version = version,
                "progress"
            );
        }
    }
    let timeout = Duration::from_secs_f64(config.flush_timeout_secs);
    if let Err(e) = sink.flush(timeout) {
        warn!(error = %e, "not every chunk was acknowledged before exit");
    }
    Ok(ActorSummary {
        actor_id,
        env_steps,
        chunks,
        episodes: finished,
        first_sequence,
        next_sequence: first_sequence + chunks,
        params_version: version,
        seconds: started.elapsed().as_secs_f64(),
        sink: sink.stats(),
    })
}

/// Buffers `chunk` in the sink, waiting while replay holds inserts back (its rate limiter
/// waits for the learner). Returns false if shutdown came first and the chunk was dropped.
fn send(
    sink: &mut dyn ChunkSink,
    table: &str,
    chunk: Vec<u8>,
    shutdown: &Shutdown,
) -> Result<bool, ActorError> {
    let mut warned = false;
    loop {
        match sink.send(table, chunk.clone()) {
            Ok(()) => return Ok(true),
            Err(SinkError::Backlog { .. }) if shutdown.is_triggered() => return Ok(false),
            Err(SinkError::Backlog {
                unacked,
                last_error,
                ..
            }) => {
                if !warned {
                    info!(unacked, %last_error, "waiting for replay to take chunks (train ratio)");
                    warned = true;
                }
            }
            Err(e) => return Err(e.into()),
        }
    }
}

/// This actor's id and credential. A configured `actor_id` comes with that id's token
/// (`HRL_JOB_TOKEN` as the launcher minted it, or derived from `HRL_JOB_KEY` by hand); with
/// `actor_id = 0` replay assigns one (Register over gRPC, with the job's shared actor token),
/// waiting for replay to come up until shutdown.
fn identity(config: &ActorConfig, shutdown: &Shutdown) -> Result<(u64, Credential), ActorError> {
    if config.actor_id != 0 {
        let credential =
            Credential::for_actor_from_env(config.actor_id).map_err(ActorError::Credentials)?;
        if let Some(other) = credential
            .claimed_actor_id()
            .filter(|&other| other != config.actor_id)
        {
            return Err(ActorError::Credentials(format!(
                "actor_id = {} but the token in {TOKEN_ENV} is actor {other}'s; give each actor \
                 its own token, or set actor_id = 0 for an id assigned by replay",
                config.actor_id
            )));
        }
        return Ok((config.actor_id, credential));
    }
    if config.replay.transport != Transport::Grpc {
        return Err(ActorError::Credentials(
            "actor_id = 0 asks replay for an actor id, which takes the gRPC transport \
             ([replay] transport = \"grpc\"); over shared memory, set actor_id (1, 2, ...)"
                .into(),
        ));
    }
    let shared = Credential::from_env(Role::Actor).map_err(ActorError::Credentials)?;
    let mut warned = false;
    loop {
        let tls = config.replay.tls.as_ref();
        match register_actor(&config.replay.address, &shared, tls, Duration::from_secs(2)) {
            Ok((id, credential)) => {
                info!(actor_id = id, "replay assigned this actor its id");
                return Ok((id, credential));
            }
            Err(SinkError::Timeout { last_error, .. }) if !shutdown.is_triggered() => {
                if !warned {
                    warn!(%last_error, "waiting for replay to answer Register");
                    warned = true;
                }
            }
            Err(e) => return Err(e.into()),
        }
    }
}

/// The sequence number to start at: after the last one replay holds from this actor. Waits
/// for replay (it may start after the actor) until shutdown.
fn resume_sequence(
    sink: &mut dyn ChunkSink,
    table: &str,
    actor_id: u64,
    shutdown: &Shutdown,
) -> Result<u64, ActorError> {
    let mut warned = false;
    loop {
        match sink.last_sequence(table, actor_id, Duration::from_secs(2)) {
            Ok(None) => return Ok(0),
            Ok(Some(last)) => {
                return last
                    .checked_add(1)
                    .ok_or_else(|| ActorError::SequenceExhausted {
                        actor_id,
                        table: table.to_string(),
                    })
            }
            Err(SinkError::Timeout { last_error, .. }) if !shutdown.is_triggered() => {
                if !warned {
                    warn!(%last_error, "waiting for replay to answer LastSequence");
                    warned = true;
                }
            }
            Err(e) => return Err(e.into()),
        }
    }
}

fn report_episode(
    log: &mut MetricsLog,
    env_steps: u64,
    env: usize,
    total: &Episode,
    version: u64,
    task: &Task,
    metrics: &BTreeMap<String, f64>,
) {
    info!(
        env,
        score = total.score,
        length = total.length,
        version,
        "episode"
    );
    let mut values: Vec<(String, f64)> = vec![
        ("env".into(), env as f64),
        ("score".into(), total.score),
        ("length".into(), total.length as f64),
        ("policy_version".into(), version as f64),
    ];
    values.extend(task.params.iter().map(|(k, v)| (format!("task/{k}"), *v)));
    values.extend(metrics.iter().map(|(k, v)| (format!("metric/{k}"), *v)));
    if let Err(e) = log.write(
        "episode",
        env_steps,
        values.iter().map(|(k, v)| (k.as_str(), *v)),
    ) {
        warn!(error = %e, "cannot write episodes.jsonl");
    }
}
