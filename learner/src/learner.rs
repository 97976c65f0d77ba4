//! The training loop: batches from replay -> `Agent::train` -> versioned params to actors,
//! metrics to `metrics.jsonl`, checkpoints every few minutes and on shutdown.
//!
//! Resume: on start the newest checkpoint in `<run_dir>/checkpoints/` is loaded (weights,
//! optimiser state, update counter, RNG), so a restarted learner continues at the update it
//! had saved. Parameter versions keep increasing across restarts (the last one is kept in
//! `<run_dir>/params.version`), so actors never mistake a restarted learner's first version
//! for an old one.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use hrl_agent::{build, Agent, AgentError};
use hrl_proto::credential::{Credential, Gate, JobKey, Role, KEY_ENV};
use hrl_proto::v1 as pb;
use hrl_replay::grpc_server::HealthGrpc;
use hrl_replay::{
    BatchSource, GrpcBatchSource, ShmBatchSource, Shutdown, SourceError, SourceOptions,
};
use thiserror::Error;
use tokio_stream::wrappers::TcpListenerStream;
use tracing::{info, info_span, warn};

use crate::checkpoints::{CheckpointDir, CheckpointDirError};
use crate::config::{ConfigError, LearnerConfig, ParamsSection, Transport};
use crate::metrics_log::MetricsLog;
use crate::params_bus::{ParamsError, ParamsPublisher, ParamsUpdate, MAX_PARAMS_BYTES};
use crate::prefetch::{Batches, Inline, Prefetcher};

#[derive(Debug, Error)]
pub enum LearnerError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Agent(#[from] AgentError),
    #[error("loading checkpoint {path}: {source}")]
    Resume { path: PathBuf, source: AgentError },
    #[error(transparent)]
    Checkpoints(#[from] CheckpointDirError),
    #[error(transparent)]
    Params(#[from] ParamsError),
    #[error("replay: {0}")]
    Replay(#[from] SourceError),
    #[error("{what} {path}: {source}")]
    Io {
        what: &'static str,
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("gRPC server on {address}: {detail}")]
    Server { address: String, detail: String },
    #[error("{0}")]
    Credentials(String),
}

/// How a run ended.
#[derive(Clone, Debug, PartialEq)]
pub struct LearnerSummary {
    /// The agent's update counter at the end (including updates before a resume).
    pub step: u64,
    /// The step the run resumed from (0: fresh start).
    pub resumed_from: u64,
    pub updates_this_run: u64,
    pub last_checkpoint: Option<PathBuf>,
    pub params_version: u64,
}

/// A learner with its gRPC server (Params + Health) already listening.
pub struct Learner {
    config: LearnerConfig,
    agent: Box<dyn Agent>,
    resumed_from: u64,
    checkpoints: CheckpointDir,
    metrics: MetricsLog,
    publisher: ParamsPublisher,
    params_version: u64,
    runtime: tokio::runtime::Runtime,
    grpc_address: SocketAddr,
    shutdown: Shutdown,
    server: Option<tokio::task::JoinHandle<Result<(), tonic::transport::Error>>>,
    /// The learner's job token for its calls to replay (Sample, Stats, Episodes).
    credential: Credential,
}

/// The learner's two sides of the job's credentials: the check of its WatchParams callers
/// and the token of its own calls to replay (see `ParamsSection::authenticate`).
fn credentials(params: &ParamsSection) -> Result<(Gate, Credential), LearnerError> {
    let key = match &params.job_key {
        Some(key) => Some(key.clone()),
        None => JobKey::from_env().map_err(LearnerError::Credentials)?,
    };
    let credential = match &key {
        Some(key) => Credential::token(&key.token(Role::Learner)),
        None => Credential::from_env(Role::Learner).map_err(LearnerError::Credentials)?,
    };
    if !params.authenticate {
        warn!("[params] authenticate = false: WatchParams serves the weights to every caller");
        return Ok((Gate::new(None, "learner"), credential));
    }
    let key = key.ok_or_else(|| {
        LearnerError::Credentials(format!(
            "[params] authenticate = true but {KEY_ENV} is not set: start the learner with the \
             job's key in {KEY_ENV} (the orchestrator does; `hrl credentials` makes one for a \
             hand-started run), or set [params] authenticate = false on a private machine"
        ))
    })?;
    Ok((Gate::new(Some(key), "learner"), credential))
}

impl Learner {
    /// Builds the agent, resumes from the newest checkpoint (else `init_checkpoint`), applies
    /// the freeze mask and starts serving parameters.
    pub fn start(config: LearnerConfig, shutdown: Shutdown) -> Result<Learner, LearnerError> {
        let io = |what, path: &Path| {
            let path = path.to_path_buf();
            move |source| LearnerError::Io { what, path, source }
        };
        let (gate, credential) = credentials(&config.params)?;
        // A TLS file that cannot be used stops the learner before it creates anything.
        let tls = config
            .params
            .tls
            .as_ref()
            .map(|tls| tls.config())
            .transpose()
            .map_err(|detail| LearnerError::Server {
                address: config.params.grpc_listen.clone(),
                detail: format!("[params.tls]: {detail}"),
            })?;
        std::fs::create_dir_all(&config.run_dir).map_err(io("creating", &config.run_dir))?;
        if config.torch_threads > 0 {
            tch::set_num_threads(config.torch_threads as i32);
        }
        let mut agent_config = config.agent.agent_config()?;
        // A metrics record is written every `log_every` updates: the agent reads its scalars
        // from the device that often (on a GPU the updates between wait for nothing), and
        // the record holds their means over those updates, as before.
        agent_config.metrics_every = config.log_every;
        let mut agent = build(agent_config)?;
        let checkpoints =
            CheckpointDir::open(&config.run_dir.join("checkpoints"), config.checkpoint.keep)?;
        let resume_from = match checkpoints.latest()? {
            Some((_, path)) => Some(path),
            None => config.init_checkpoint.clone(),
        };
        if let Some(path) = &resume_from {
            agent.load(path).map_err(|source| LearnerError::Resume {
                path: path.clone(),
                source,
            })?;
            info!(path = %path.display(), step = agent.step(), "resumed from checkpoint");
        }
        let resumed_from = agent.step();
        agent.set_freeze_mask(&config.freeze.iter().map(String::as_str).collect::<Vec<_>>())?;
        let metrics_path = config.run_dir.join("metrics.jsonl");
        let metrics = MetricsLog::open(&metrics_path).map_err(io("opening", &metrics_path))?;
        let blob = agent.params()?;
        let publisher = ParamsPublisher::new(&config.params.shm_service, blob.len())?;
        let params_version = read_version(&config.run_dir.join("params.version"));

        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .map_err(|e| LearnerError::Server {
                address: config.params.grpc_listen.clone(),
                detail: e.to_string(),
            })?;
        let listen = config.params.grpc_listen.clone();
        let listener = runtime
            .block_on(tokio::net::TcpListener::bind(&listen))
            .map_err(|e| LearnerError::Server {
                address: listen.clone(),
                detail: format!("cannot listen: {e}"),
            })?;
        let grpc_address = listener.local_addr().map_err(|e| LearnerError::Server {
            address: listen.clone(),
            detail: e.to_string(),
        })?;
        let params_service =
            pb::params_server::ParamsServer::new(publisher.grpc_service(shutdown.clone(), gate))
                .max_encoding_message_size(MAX_PARAMS_BYTES);
        let health_service = pb::health_server::HealthServer::new(HealthGrpc::for_component(
            "learner",
            shutdown.clone(),
        ));
        let stopping = shutdown.clone();
        let mut builder = tonic::transport::Server::builder();
        if let Some(tls) = tls {
            builder = builder.tls_config(tls).map_err(|e| LearnerError::Server {
                address: listen.clone(),
                detail: format!("[params.tls]: {e}"),
            })?;
        }
        let server = runtime.spawn(
            builder
                .trace_fn(|request| info_span!("grpc", method = %request.uri().path()))
                .add_service(params_service)
                .add_service(health_service)
                .serve_with_incoming_shutdown(TcpListenerStream::new(listener), async move {
                    stopping.wait().await
                }),
        );
        let mut learner = Learner {
            config,
            agent,
            resumed_from,
            checkpoints,
            metrics,
            publisher,
            params_version,
            runtime,
            grpc_address,
            shutdown,
            server: Some(server),
            credential,
        };
        learner.publish()?;
        Ok(learner)
    }

    /// Where Params and Health are served.
    pub fn grpc_address(&self) -> SocketAddr {
        self.grpc_address
    }

    pub fn agent(&self) -> &dyn Agent {
        self.agent.as_ref()
    }

    fn publish(&mut self) -> Result<(), LearnerError> {
        let version = self.params_version + 1;
        let blob = self.agent.params()?;
        self.publisher.publish(ParamsUpdate {
            version,
            learner_step: self.agent.step(),
            blob: Arc::new(blob),
        })?;
        self.params_version = version;
        let path = self.config.run_dir.join("params.version");
        if let Err(e) = write_version(&path, version) {
            warn!(path = %path.display(), error = %e, "cannot record the params version");
        }
        Ok(())
    }

    fn checkpoint(&mut self) -> Result<PathBuf, LearnerError> {
        let path = self.checkpoints.path_for(self.agent.step());
        self.agent.save(&path)?;
        self.checkpoints.prune()?;
        info!(path = %path.display(), step = self.agent.step(), "checkpoint written");
        Ok(path)
    }

    /// Trains until `max_updates` or shutdown, then writes a final checkpoint and stops the
    /// gRPC server.
    pub fn run(mut self) -> Result<LearnerSummary, LearnerError> {
        let _span = info_span!("learner", run_dir = %self.config.run_dir.display()).entered();
        let replay = &self.config.replay;
        let options = SourceOptions {
            credential: self.credential.clone(),
            tls: replay.tls.clone(),
            ..SourceOptions::new(replay.table.clone()).shape(replay.batch_size, replay.seq_len)
        };
        let source: Box<dyn BatchSource> = match replay.transport {
            Transport::Shm => Box::new(ShmBatchSource::new(&replay.shm_prefix, options)?),
            Transport::Grpc => Box::new(GrpcBatchSource::connect(&replay.address, options)?),
        };
        let mut batches: Box<dyn Batches> = if self.config.prefetch {
            Box::new(Prefetcher::start(source, 2))
        } else {
            Box::new(Inline::new(source))
        };
        let stats_address = replay.address.clone();
        let table = replay.table.clone();
        let mut last_checkpoint = None;
        let mut checkpointed_step = self.agent.step();
        let mut checkpoint_due = Instant::now() + self.checkpoint_interval();
        let mut window = Window::new(self.agent.step());
        let mut train_errors = 0u64;
        // The newest episode already in a record: a resumed learner starts after the episodes
        // replay finished before it came back (they are in its earlier records).
        let mut episodes_seen = 0u64;
        if self.agent.step() > 0 {
            if let Some(since) = self.query_episodes(&stats_address, &table, u64::MAX) {
                episodes_seen = since.finished;
            }
        }
        let started = Instant::now();
        info!(step = self.agent.step(), grpc = %self.grpc_address, "training");
        loop {
            self.publisher.update_connections();
            if self.shutdown.is_triggered() {
                info!("shutdown requested");
                break;
            }
            let max = self.config.max_updates;
            if max > 0 && self.agent.step() >= max {
                info!(step = self.agent.step(), "max_updates reached");
                break;
            }
            let waiting = Instant::now();
            let batch = match batches.next(Duration::from_millis(500)) {
                Ok(batch) => batch,
                Err(SourceError::Timeout { .. }) => {
                    self.maybe_checkpoint(
                        &mut checkpoint_due,
                        &mut checkpointed_step,
                        &mut last_checkpoint,
                    )?;
                    continue;
                }
                Err(e) => return Err(e.into()),
            };
            let waited_ms = waiting.elapsed().as_secs_f64() * 1e3;
            let trained = self.agent.train(&batch);
            let steps = batch.b * batch.t;
            batches.recycle(batch);
            let mut metrics = match trained {
                Ok(metrics) => metrics,
                Err(e) => {
                    // The agent is unchanged (see the Agent contract); skip this batch.
                    train_errors += 1;
                    warn!(error = %e, train_errors, "update skipped");
                    continue;
                }
            };
            let step = self.agent.step();
            // The last update writes a record too, with the agent's scalars since its last
            // read: a run of fewer than `log_every` updates (or one that ends between two
            // records) still reports its final step and losses.
            let last = max > 0 && step >= max;
            if last && step % self.config.log_every != 0 {
                metrics.extend(self.agent.close_metric_window());
            }
            // Time the loop stood waiting for this batch (the last wait of an idle spell).
            metrics.insert("time_batch_wait_ms".into(), waited_ms);
            window.add(&metrics, steps);
            if step % self.config.params.publish_every == 0 {
                self.publish()?;
            }
            if step % self.config.log_every == 0 || last {
                let mut record = window.take(step);
                record.push(("params_version".into(), self.params_version as f64));
                record.push(("train_errors".into(), train_errors as f64));
                record.push(("elapsed_seconds".into(), started.elapsed().as_secs_f64()));
                if let Some(ratio) = self.replay_ratio(&stats_address, &table) {
                    record.push(("replay_samples_per_insert".into(), ratio.0));
                    record.push(("replay_steps".into(), ratio.1));
                    record.push(("replay_inserted_steps".into(), ratio.2));
                }
                record.extend(self.episodes(&stats_address, &table, &mut episodes_seen));
                info!(
                    step,
                    loss = record
                        .iter()
                        .find(|(n, _)| n == "model_loss")
                        .map(|(_, v)| *v),
                    "update"
                );
                let values = record.iter().map(|(n, v)| (n.as_str(), *v));
                self.metrics
                    .write("train", step, values)
                    .map_err(|source| LearnerError::Io {
                        what: "writing",
                        path: self.metrics.path().to_path_buf(),
                        source,
                    })?;
            }
            self.maybe_checkpoint(
                &mut checkpoint_due,
                &mut checkpointed_step,
                &mut last_checkpoint,
            )?;
        }
        if self.agent.step() != checkpointed_step || last_checkpoint.is_none() {
            last_checkpoint = Some(self.checkpoint()?);
        }
        self.publish()?;
        self.shutdown.trigger();
        if let Some(server) = self.server.take() {
            // Streams end on shutdown; the bound is for a client that never reads.
            let drained = self
                .runtime
                .block_on(async { tokio::time::timeout(Duration::from_secs(10), server).await });
            if drained.is_err() {
                warn!("gRPC server did not drain within 10 s; exiting anyway");
            }
        }
        Ok(LearnerSummary {
            step: self.agent.step(),
            resumed_from: self.resumed_from,
            updates_this_run: self.agent.step() - self.resumed_from,
            last_checkpoint,
            params_version: self.params_version,
        })
    }

    fn checkpoint_interval(&self) -> Duration {
        Duration::from_secs_f64(self.config.checkpoint.every_minutes * 60.0)
    }

    fn maybe_checkpoint(
        &mut self,
        due: &mut Instant,
        checkpointed_step: &mut u64,
        last: &mut Option<PathBuf>,
    ) -> Result<(), LearnerError> {
        if Instant::now() >= *due && self.agent.step() != *checkpointed_step {
            *last = Some(self.checkpoint()?);
            *checkpointed_step = self.agent.step();
            *due = Instant::now() + self.checkpoint_interval();
        }
        Ok(())
    }

    /// What a metrics record says about the actors' episodes: `env_steps` (steps replay's
    /// table received), `episodes` (finished so far) and, for the episodes finished since
    /// `seen` (which it advances), their return, length and return per task parameter
    /// ([`hrl_replay::episodes::episode_metrics`]). Empty if replay does not answer.
    fn episodes(&self, address: &str, table: &str, seen: &mut u64) -> Vec<(String, f64)> {
        let Some(since) = self.query_episodes(address, table, *seen) else {
            return Vec::new();
        };
        let new: Vec<hrl_replay::FinishedEpisode> =
            since.episodes.into_iter().map(Into::into).collect();
        if let Some(last) = new.last() {
            *seen = last.index;
        }
        let mut out = vec![
            ("env_steps".to_string(), since.env_steps as f64),
            ("episodes".to_string(), since.finished as f64),
        ];
        out.extend(hrl_replay::episodes::episode_metrics(
            &new,
            self.config.episode_param_bin,
        ));
        out
    }

    /// Replay's answer to Episodes(`table`, after `after`); `None` if it does not answer
    /// within a second.
    fn query_episodes(
        &self,
        address: &str,
        table: &str,
        after: u64,
    ) -> Option<pb::EpisodesResponse> {
        let uri = format!("http://{address}");
        self.runtime.block_on(async {
            let call = async {
                let mut client = pb::replay_client::ReplayClient::connect(uri).await.ok()?;
                let request = pb::EpisodesRequest {
                    table: table.to_string(),
                    after,
                    limit: 0,
                };
                let request = self.credential.request(request);
                Some(client.episodes(request).await.ok()?.into_inner())
            };
            tokio::time::timeout(Duration::from_secs(1), call)
                .await
                .ok()
                .flatten()
        })
    }

    /// (samples per insert, stored steps, inserted steps) of the table, from replay's Stats
    /// over gRPC; `None` if replay does not answer within a second.
    fn replay_ratio(&self, address: &str, table: &str) -> Option<(f64, f64, f64)> {
        let uri = format!("http://{address}");
        self.runtime.block_on(async {
            let call = async {
                let mut client = pb::replay_client::ReplayClient::connect(uri).await.ok()?;
                let stats = client
                    .stats(self.credential.request(pb::StatsRequest::default()))
                    .await
                    .ok()?
                    .into_inner();
                let t = stats.tables.into_iter().find(|t| t.name == table)?;
                Some((
                    t.samples_per_insert,
                    t.steps as f64,
                    t.inserted_steps as f64,
                ))
            };
            tokio::time::timeout(Duration::from_secs(1), call)
                .await
                .ok()
                .flatten()
        })
    }
}

/// Means of the metrics since the last record, plus throughput.
struct Window {
    sums: std::collections::BTreeMap<String, (f64, u64)>,
    steps_trained: usize,
    since: Instant,
    first_step: u64,
}

impl Window {
    fn new(step: u64) -> Window {
        Window {
            sums: Default::default(),
            steps_trained: 0,
            since: Instant::now(),
            first_step: step,
        }
    }

    fn add(&mut self, metrics: &hrl_agent::Metrics, steps: usize) {
        for (name, value) in metrics {
            let slot = self.sums.entry(name.clone()).or_insert((0.0, 0));
            slot.0 += value;
            slot.1 += 1;
        }
        self.steps_trained += steps;
    }

    fn take(&mut self, step: u64) -> Vec<(String, f64)> {
        let seconds = self.since.elapsed().as_secs_f64().max(1e-9);
        let mut record: Vec<(String, f64)> = std::mem::take(&mut self.sums)
            .into_iter()
            .map(|(name, (sum, n))| (name, sum / n as f64))
            .collect();
        record.push((
            "updates_per_second".into(),
            (step - self.first_step) as f64 / seconds,
        ));
        record.push((
            "trained_steps_per_second".into(),
            self.steps_trained as f64 / seconds,
        ));
        *self = Window::new(step);
        record
    }
}

fn read_version(path: &Path) -> u64 {
    std::fs::read_to_string(path)
        .ok()
        .and_then(|text| text.trim().parse().ok())
        .unwrap_or(0)
}

fn write_version(path: &Path, version: u64) -> std::io::Result<()> {
    let tmp = path.with_extension("version.tmp");
    std::fs::write(&tmp, format!("{version}\n"))?;
    std::fs::rename(&tmp, path)
}
