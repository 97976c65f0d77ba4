//! The local launcher: a job's processes on this host, one supervisor thread per job.
//!
//! A Train or FineTune job runs replay, a learner and actors; the supervisor starts them in
//! order (replay, then the learner once replay says it is listening, then the actors once the
//! learner is), restarts one that exits before its job is done after a backoff that doubles
//! with each restart, and fails the job when one process has used up `restart_limit`
//! restarts. The job succeeds when the learner exits 0 after printing its `done` line; then
//! the actors and replay are stopped with SIGTERM. ScaleJob starts actors with fresh ids or
//! stops the newest ones gracefully.
//!
//! An Evaluate job runs one `hrl-eval` process; when it exits 0 after its `done` line, its
//! `evaluation.jsonl` becomes the job's evaluation rows and the job succeeds.
//!
//! Children get SIGTERM when their supervisor thread ends (`PR_SET_PDEATHSIG`), so an
//! orchestrator that dies leaves no process of a job behind: they stop gracefully (replay
//! drains and syncs its log, the learner writes a checkpoint). A new orchestrator on the
//! data directory resumes such a job ([`Launcher::resume`]): once the old processes have
//! exited, it starts them again with the job's configs, so training goes on from the
//! newest checkpoint with replay's log as it was. Actors that ScaleJob had added are not
//! started again: a resumed job has the actor count of its spec.

use std::collections::HashMap;
use std::io::{BufRead, BufReader, Write};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use hrl_proto::credential::{JobKey, KEY_ENV, TOKEN_ENV};
use hrl_proto::v1 as pb;
use tracing::{info, warn};

use super::metrics_tail::MetricsTail;
use super::{record, record_metrics, LaunchError, Launcher, Outcome};
use crate::config::{LocalConfig, RunShape};
use crate::job_configs::{self, JobLayout};
use crate::store::Store;
use crate::validate::{EvalPlan, JobPlan, TrainPlan};

/// How often the supervisor looks at its processes and the metrics file.
const POLL: Duration = Duration::from_millis(200);

const LEARNER_DONE: &str = "hrl-learner done at step";
const EVAL_DONE: &str = "hrl-eval done:";

/// Why a supervisor is asked to stop.
#[derive(Clone, Debug)]
enum StopRequest {
    Cancel,
    Shutdown(String),
}

struct JobHandle {
    stop: Arc<Mutex<Option<StopRequest>>>,
    /// The actor count ScaleJob asked for, until the supervisor takes it.
    scale: Option<Arc<Mutex<Option<u32>>>>,
    thread: JoinHandle<()>,
}

pub struct LocalLauncher {
    store: Arc<Store>,
    config: LocalConfig,
    shape: RunShape,
    bin_dir: PathBuf,
    jobs: Mutex<HashMap<String, JobHandle>>,
    shutting_down: AtomicBool,
}

impl LocalLauncher {
    /// `bin_dir` empty: the directory of the running executable.
    pub fn new(store: Arc<Store>, config: LocalConfig, shape: RunShape) -> LocalLauncher {
        let bin_dir = if config.bin_dir.as_os_str().is_empty() {
            std::env::current_exe()
                .ok()
                .and_then(|exe| exe.parent().map(Path::to_path_buf))
                .unwrap_or_default()
        } else {
            config.bin_dir.clone()
        };
        LocalLauncher {
            store,
            config,
            shape,
            bin_dir,
            jobs: Mutex::new(HashMap::new()),
            shutting_down: AtomicBool::new(false),
        }
    }

    /// Starts a supervisor for `job`; it first waits for the processes `previous` (pids of
    /// an earlier orchestrator run's processes of this job) to exit.
    fn start_job(&self, job: &str, plan: JobPlan, previous: Vec<i64>) -> Result<(), LaunchError> {
        let record = self.store.get_job(job)?;
        let dir = record
            .map(|j| PathBuf::from(j.work_dir))
            .unwrap_or_default();
        let layout = JobLayout::new(&dir, job);
        self.prepare(&layout)?;
        let stop = Arc::new(Mutex::new(None));
        // This job's data-plane credentials (hrl_proto::credential): the key for replay and
        // the learner, the actor token for the others; they live as long as the job.
        let key = JobKey::generate();
        let (specs, kind, scale) = match &plan {
            JobPlan::Train(train) => {
                let scale = Arc::new(Mutex::new(None));
                let kind = JobKind::Train {
                    plan: train.clone(),
                    shape: self.shape.clone(),
                    bin_dir: self.bin_dir.clone(),
                    scale: scale.clone(),
                    next_actor: train.actors + 1,
                    key: key.clone(),
                };
                (self.train_specs(&layout, train, &key)?, kind, Some(scale))
            }
            JobPlan::Evaluate(eval) => {
                let kind = JobKind::Evaluate {
                    output: layout.evaluation(),
                };
                (self.eval_specs(&layout, eval)?, kind, None)
            }
        };
        let supervisor = Supervisor {
            job: job.to_string(),
            store: self.store.clone(),
            config: self.config.clone(),
            layout,
            processes: specs.into_iter().map(Managed::new).collect(),
            stop: stop.clone(),
            metrics: None,
            kind,
            step: 0,
            episodes: HashMap::new(),
            solved: false,
            previous,
        };
        let thread = std::thread::Builder::new()
            .name(format!("supervise {job}"))
            .spawn(move || supervisor.run())
            .map_err(|source| LaunchError::Io {
                path: dir.clone(),
                source,
            })?;
        let mut jobs = self.jobs.lock().unwrap_or_else(|e| e.into_inner());
        jobs.retain(|_, handle| !handle.thread.is_finished());
        jobs.insert(
            job.to_string(),
            JobHandle {
                stop,
                scale,
                thread,
            },
        );
        Ok(())
    }

    fn prepare(&self, layout: &JobLayout) -> Result<(), LaunchError> {
        for dir in [layout.configs(), layout.logs(), layout.learner_run_dir()] {
            std::fs::create_dir_all(&dir).map_err(io_error(&dir))?;
        }
        Ok(())
    }

    fn train_specs(
        &self,
        layout: &JobLayout,
        plan: &TrainPlan,
        key: &JobKey,
    ) -> Result<Vec<Spec>, LaunchError> {
        let server_env = Some((KEY_ENV, key.to_hex()));
        let mut specs = vec![
            Spec {
                name: "replay".into(),
                binary: self.bin_dir.join("hrl-replay"),
                config: write_config(
                    layout,
                    "replay.toml",
                    job_configs::replay_toml(layout, &self.shape, plan),
                )?,
                ready: "hrl-replay listening on ".into(),
                after: None,
                credential: server_env.clone(),
            },
            Spec {
                name: "learner".into(),
                binary: self.bin_dir.join("hrl-learner"),
                config: write_config(
                    layout,
                    "learner.toml",
                    job_configs::learner_toml(layout, &self.shape, plan),
                )?,
                ready: "hrl-learner listening on ".into(),
                after: Some("replay"),
                credential: server_env,
            },
        ];
        for id in 1..=plan.actors {
            specs.push(actor_spec(
                &self.bin_dir,
                layout,
                &self.shape,
                plan,
                id,
                key,
            )?);
        }
        Ok(specs)
    }

    fn eval_specs(&self, layout: &JobLayout, plan: &EvalPlan) -> Result<Vec<Spec>, LaunchError> {
        Ok(vec![Spec {
            name: "evaluator".into(),
            binary: self.bin_dir.join("hrl-eval"),
            config: write_config(
                layout,
                "eval.toml",
                job_configs::eval_toml(layout, &self.shape, plan),
            )?,
            ready: "hrl-eval evaluating ".into(),
            after: None,
            // The evaluator reads its checkpoint and runs its own envs: no data-plane calls.
            credential: None,
        }])
    }
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> LaunchError {
    let path = path.to_path_buf();
    move |source| LaunchError::Io { path, source }
}

fn write_config(layout: &JobLayout, name: &str, text: String) -> Result<PathBuf, LaunchError> {
    let path = layout.configs().join(name);
    std::fs::write(&path, text).map_err(io_error(&path))?;
    Ok(path)
}

/// Once replay is listening at `address` (its config asked for port 0): its config is
/// pinned to that address, so a restarted replay comes back where the learner looks for it,
/// and the learner's `[replay] address` is set to it. The learner reads batches over shared
/// memory but asks replay's gRPC Stats and Episodes for each metrics record (the ratio, the
/// env steps and the actors' real episode returns).
fn pin_replay_address(layout: &JobLayout, address: &str) -> Result<(), String> {
    let edit = |name: &str, section: &str, key: &str| -> Result<(), String> {
        let path = layout.configs().join(name);
        let text =
            std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        let mut table: toml::Table = text
            .parse()
            .map_err(|e| format!("{}: {e}", path.display()))?;
        let Some(toml::Value::Table(section)) = table.get_mut(section) else {
            return Err(format!("{}: no [{section}] section", path.display()));
        };
        section.insert(key.into(), toml::Value::String(address.into()));
        let text = toml::to_string(&table).map_err(|e| format!("{}: {e}", path.display()))?;
        std::fs::write(&path, text).map_err(|e| format!("{}: {e}", path.display()))
    };
    edit("replay.toml", "server", "grpc_listen")?;
    edit("learner.toml", "replay", "address")
}

/// Actor `id` of a training job (its config written).
fn actor_spec(
    bin_dir: &Path,
    layout: &JobLayout,
    shape: &RunShape,
    plan: &TrainPlan,
    id: u32,
    key: &JobKey,
) -> Result<Spec, LaunchError> {
    let name = format!("actor-{id}");
    Ok(Spec {
        binary: bin_dir.join("hrl-actor"),
        config: write_config(
            layout,
            &format!("{name}.toml"),
            job_configs::actor_toml(layout, shape, plan, id),
        )?,
        name,
        ready: "hrl-actor listening on ".into(),
        after: Some("learner"),
        // A token bound to this actor's id: replay takes chunks from it for that id only.
        credential: Some((TOKEN_ENV, key.actor_token(u64::from(id)))),
    })
}

impl Launcher for LocalLauncher {
    fn launch(&self, job: &str, plan: JobPlan) -> Result<(), LaunchError> {
        self.start_job(job, plan, Vec::new())
    }

    /// The previous run's processes of the job (the pids the store last recorded as
    /// running) got SIGTERM when it died and may still be draining; the supervisor waits
    /// for them to exit before it starts the job's processes again (see [`wait_for_exit`]).
    fn resume(&self, job: &str, plan: JobPlan) -> Result<(), LaunchError> {
        let previous = self
            .store
            .get_job(job)?
            .map(|j| {
                j.processes
                    .iter()
                    .filter(|p| p.running && p.pid > 0)
                    .map(|p| p.pid)
                    .collect()
            })
            .unwrap_or_default();
        self.start_job(job, plan, previous)
    }

    fn cancel(&self, job: &str) -> bool {
        let jobs = self.jobs.lock().unwrap_or_else(|e| e.into_inner());
        match jobs.get(job) {
            Some(handle) if !handle.thread.is_finished() => {
                let mut stop = handle.stop.lock().unwrap_or_else(|e| e.into_inner());
                stop.get_or_insert(StopRequest::Cancel);
                true
            }
            _ => false,
        }
    }

    fn scale(&self, job: &str, actors: u32) -> Result<(), LaunchError> {
        let jobs = self.jobs.lock().unwrap_or_else(|e| e.into_inner());
        match jobs.get(job) {
            Some(handle) if !handle.thread.is_finished() => {
                let scale = handle
                    .scale
                    .as_ref()
                    .ok_or_else(|| LaunchError::NotScalable(job.to_string()))?;
                *scale.lock().unwrap_or_else(|e| e.into_inner()) = Some(actors);
                Ok(())
            }
            _ => Err(LaunchError::NotRunning(job.to_string())),
        }
    }

    fn shutdown(&self, reason: &str) {
        self.shutting_down.store(true, Ordering::SeqCst);
        let handles: Vec<JobHandle> = {
            let mut jobs = self.jobs.lock().unwrap_or_else(|e| e.into_inner());
            jobs.drain().map(|(_, handle)| handle).collect()
        };
        for handle in &handles {
            let mut stop = handle.stop.lock().unwrap_or_else(|e| e.into_inner());
            stop.get_or_insert(StopRequest::Shutdown(reason.to_string()));
        }
        for handle in handles {
            let _ = handle.thread.join();
        }
    }
}

/// What to start for one process of a job.
struct Spec {
    name: String,
    binary: PathBuf,
    config: PathBuf,
    /// The stdout line prefix that says the process is ready.
    ready: String,
    /// The process that must be ready before this one starts.
    after: Option<&'static str>,
    /// The job's credential for this process: (`HRL_JOB_KEY`, key) for replay and the
    /// learner, (`HRL_JOB_TOKEN`, actor token) for actors, none for the evaluator.
    credential: Option<(&'static str, String)>,
}

/// A started process: its child and its stdout lines.
struct Running {
    child: Child,
    lines: mpsc::Receiver<String>,
    started: Instant,
    ready: bool,
    done: bool,
}

struct Managed {
    spec: Spec,
    running: Option<Running>,
    restarts: u32,
    /// When it may (re)start; None after it finished for good.
    start_at: Option<Instant>,
    /// Scaled away: asked to stop, and not restarted when it exits.
    retiring: bool,
}

impl Managed {
    fn new(spec: Spec) -> Managed {
        Managed {
            spec,
            running: None,
            restarts: 0,
            start_at: Some(Instant::now()),
            retiring: false,
        }
    }

    fn is_ready(&self) -> bool {
        self.running.as_ref().is_some_and(|r| r.ready)
    }
}

struct Supervisor {
    job: String,
    store: Arc<Store>,
    config: LocalConfig,
    layout: JobLayout,
    processes: Vec<Managed>,
    stop: Arc<Mutex<Option<StopRequest>>>,
    metrics: Option<MetricsTail>,
    kind: JobKind,
    /// The newest learner step seen in the metrics.
    step: i64,
    /// FineTune with a solve criterion: each actor's `episodes.jsonl`, until it is met.
    episodes: HashMap<String, MetricsTail>,
    solved: bool,
    /// Resumed: pids of the previous orchestrator run's processes of this job, to wait for.
    previous: Vec<i64>,
}

/// What kind of job a supervisor runs, and what it needs for that.
enum JobKind {
    Train {
        plan: TrainPlan,
        shape: RunShape,
        bin_dir: PathBuf,
        /// ScaleJob's latest request.
        scale: Arc<Mutex<Option<u32>>>,
        /// The id of the next actor ScaleJob starts.
        next_actor: u32,
        /// The job's credential key (an actor added by ScaleJob gets a token bound to its id).
        key: JobKey,
    },
    Evaluate {
        output: PathBuf,
    },
}

impl JobKind {
    /// The process whose exit 0 after `done` ends the job.
    fn finisher(&self) -> (&'static str, &'static str) {
        match self {
            JobKind::Train { .. } => ("learner", LEARNER_DONE),
            JobKind::Evaluate { .. } => ("evaluator", EVAL_DONE),
        }
    }
}

impl Supervisor {
    fn run(mut self) {
        let _span = tracing::info_span!("job", job = %self.job).entered();
        if !self.previous.is_empty() {
            let limit = Duration::from_secs_f64(self.config.stop_timeout_secs * 2.0 + 10.0);
            let left = wait_for_exit(&self.previous, &self.layout.dir, limit);
            let message = match left.as_slice() {
                [] => format!("the previous run's processes {:?} have exited", self.previous),
                left => format!(
                    "processes {left:?} of the previous run still run after {limit:?}; starting anyway"
                ),
            };
            info!(%message, "resuming");
            self.record(|store, job| store.add_event(job, "resumed", &message));
        }
        self.metrics = Some(MetricsTail::new(self.layout.metrics()));
        let outcome = self.supervise();
        self.stop_all();
        self.tail_metrics();
        outcome.finish(&self.store, &self.job);
    }

    /// Runs the job until it succeeds, fails, or is asked to stop.
    fn supervise(&mut self) -> Outcome {
        let mut running_recorded = false;
        loop {
            if let Some(request) = self.stop.lock().unwrap_or_else(|e| e.into_inner()).clone() {
                return match request {
                    StopRequest::Cancel => Outcome::Cancelled,
                    StopRequest::Shutdown(reason) => Outcome::Interrupted(reason),
                };
            }
            if let Err(reason) = self.apply_scale() {
                return Outcome::Failed(reason);
            }
            let mut index = 0;
            while index < self.processes.len() {
                if let Some(outcome) = self.step_process(index) {
                    return outcome;
                }
                if self.processes[index].start_at.is_none() && self.processes[index].retiring {
                    self.processes.remove(index);
                } else {
                    index += 1;
                }
            }
            if !running_recorded && self.processes.iter().any(|p| p.running.is_some()) {
                self.record(|store, job| store.set_state(job, pb::JobState::Running, "").map(drop));
                running_recorded = true;
            }
            self.tail_metrics();
            self.watch_solve();
            std::thread::sleep(POLL);
        }
    }

    /// Starts, watches or restarts process `index`; Some when the job is over.
    fn step_process(&mut self, index: usize) -> Option<Outcome> {
        let dependency_ready = self.processes[index].spec.after.is_none_or(|after| {
            self.processes
                .iter()
                .any(|p| p.spec.name == after && p.is_ready())
        });
        let (finisher, done_line) = self.kind.finisher();
        let process = &mut self.processes[index];
        let Some(running) = process.running.as_mut() else {
            let due = process.start_at.is_some_and(|at| Instant::now() >= at);
            if due && dependency_ready {
                if let Err(reason) = self.start(index) {
                    return Some(Outcome::Failed(reason));
                }
            }
            return None;
        };
        let mut replay_address = None;
        while let Ok(line) = running.lines.try_recv() {
            if !running.ready && line.starts_with(&process.spec.ready) {
                running.ready = true;
                if process.spec.name == "replay" {
                    replay_address = Some(line[process.spec.ready.len()..].trim().to_string());
                }
            }
            if line.starts_with(done_line) {
                running.done = true;
            }
        }
        if let Some(address) = replay_address {
            // Before the learner starts (it waits for replay to be ready).
            if let Err(e) = pin_replay_address(&self.layout, &address) {
                warn!(error = %e, "cannot give the learner replay's gRPC address");
            }
            return None;
        }
        let exit = match running.child.try_wait() {
            Ok(Some(status)) => Some((status.to_string(), status.success())),
            Ok(None) => None,
            Err(e) => Some((format!("an unknown status ({e})"), false)),
        };
        let start_timeout = Duration::from_secs_f64(self.config.start_timeout_secs);
        let exit = exit.or_else(|| {
            (!running.ready && running.started.elapsed() > start_timeout).then(|| {
                let _ = running.child.kill();
                let _ = running.child.wait();
                let reason = format!(
                    "no '{}' line within {start_timeout:?} (killed)",
                    process.spec.ready.trim()
                );
                (reason, false)
            })
        });
        let (exit, success) = exit?;
        let finished = process.running.take().expect("checked above");
        // Drain what it printed last (the done line can race with the exit).
        let done = finished.done || finished.lines.try_iter().any(|l| l.starts_with(done_line));
        let name = process.spec.name.clone();
        self.record_process(index, 0, false);
        if name == finisher && success && done {
            self.record(|store, job| {
                store.add_event(job, "process_exited", &format!("{name} finished (exit 0)"))
            });
            self.processes[index].start_at = None;
            return Some(match self.collect_results() {
                Ok(()) => Outcome::Succeeded,
                Err(reason) => Outcome::Failed(reason),
            });
        }
        let log = self.log_path(&name);
        self.record(|store, job| {
            store.add_event(job, "process_exited", &format!("{name} exited with {exit}"))
        });
        let process = &mut self.processes[index];
        if process.retiring {
            process.start_at = None;
            return None;
        }
        if process.restarts >= self.config.restart_limit {
            return Some(Outcome::Failed(format!(
                "{name} exited with {exit} after {} restarts (restart limit {}); see {}",
                process.restarts,
                self.config.restart_limit,
                log.display()
            )));
        }
        process.restarts += 1;
        let backoff = Duration::from_secs_f64(
            self.config.restart_backoff_secs * 2f64.powi(process.restarts as i32 - 1),
        );
        process.start_at = Some(Instant::now() + backoff);
        let message = format!(
            "{name}: restart {} of {} in {backoff:?}",
            process.restarts, self.config.restart_limit
        );
        warn!("{message}");
        self.record(|store, job| store.add_event(job, "process_restarting", &message));
        None
    }

    /// Starts or retires actors to match ScaleJob's latest request.
    fn apply_scale(&mut self) -> Result<(), String> {
        let JobKind::Train {
            plan,
            shape,
            bin_dir,
            scale,
            next_actor,
            key,
        } = &mut self.kind
        else {
            return Ok(());
        };
        let Some(target) = scale.lock().unwrap_or_else(|e| e.into_inner()).take() else {
            return Ok(());
        };
        let active: Vec<usize> = (0..self.processes.len())
            .filter(|&i| {
                let p = &self.processes[i];
                p.spec.name.starts_with("actor-") && !p.retiring && p.start_at.is_some()
            })
            .collect();
        let current = active.len() as u32;
        let message = format!("scaling actors from {current} to {target}");
        info!("{message}");
        if target > current {
            for _ in current..target {
                let spec = actor_spec(bin_dir, &self.layout, shape, plan, *next_actor, key)
                    .map_err(|e| format!("cannot add an actor: {e}"))?;
                *next_actor += 1;
                self.processes.push(Managed::new(spec));
            }
        } else {
            // The newest actors go first.
            for &i in active.iter().rev().take((current - target) as usize) {
                let process = &mut self.processes[i];
                process.retiring = true;
                match process.running.as_ref() {
                    // SAFETY: kill(2) on our own child's pid has no memory-safety preconditions.
                    Some(running) => unsafe {
                        libc::kill(running.child.id() as i32, libc::SIGTERM);
                    },
                    None => process.start_at = None,
                }
            }
        }
        self.record(|store, job| store.add_event(job, "scaled", &message));
        Ok(())
    }

    /// What a finished job leaves behind besides its metrics: an Evaluate job's rows.
    fn collect_results(&self) -> Result<(), String> {
        let JobKind::Evaluate { output } = &self.kind else {
            return Ok(());
        };
        let evaluation = crate::evaluation::read(output, &self.job)
            .map_err(|e| format!("cannot read the evaluation results: {e}"))?;
        self.store
            .add_evaluations(&self.job, &evaluation.rows, &evaluation.top_down)
            .map_err(|e| format!("cannot record the evaluation rows: {e}"))?;
        let recorded = evaluation.recorded();
        self.record(|store, job| store.add_event(job, "results", &recorded));
        Ok(())
    }

    /// Spawns process `index`, its stderr appended to `logs/<name>.log`.
    fn start(&mut self, index: usize) -> Result<(), String> {
        let spec = &self.processes[index].spec;
        let name = spec.name.clone();
        let log = self.log_path(&name);
        let stdout_log = self.layout.logs().join(format!("{name}.stdout.log"));
        let open = |path: &Path| {
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(path)
                .map_err(|e| format!("cannot open {}: {e}", path.display()))
        };
        let stderr = open(&log)?;
        let mut stdout_file = open(&stdout_log)?;
        let mut command = Command::new(&spec.binary);
        command
            .arg("--config")
            .arg(&spec.config)
            .current_dir(&self.layout.dir)
            // The user's bearer token is the orchestrator's, not the job's; each process gets
            // only its own job credential.
            .env_remove(crate::config::TOKEN_ENV)
            .env_remove(KEY_ENV)
            .env_remove(TOKEN_ENV)
            .envs(spec.credential.iter().map(|(name, value)| (name, value)))
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(stderr);
        // SAFETY: prctl(PR_SET_PDEATHSIG) is async-signal-safe and touches no memory of the
        // parent; it is the only call made between fork and exec.
        unsafe {
            command.pre_exec(|| {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
        let mut child = command
            .spawn()
            .map_err(|e| format!("cannot start {}: {e}", spec.binary.display()))?;
        let stdout = child.stdout.take().expect("piped stdout");
        let (sender, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                let _ = writeln!(stdout_file, "{line}");
                if sender.send(line).is_err() {
                    return;
                }
            }
        });
        let pid = child.id();
        info!(process = %name, pid, "started");
        self.processes[index].running = Some(Running {
            child,
            lines,
            started: Instant::now(),
            ready: false,
            done: false,
        });
        self.record_process(index, pid as i64, true);
        self.record(|store, job| {
            store.add_event(
                job,
                "process_started",
                &format!("{name} started (pid {pid})"),
            )
        });
        Ok(())
    }

    /// SIGTERM to every running process (replay last, so that actors can flush to it), then
    /// SIGKILL to any still running after `stop_timeout_secs`.
    fn stop_all(&mut self) {
        let timeout = Duration::from_secs_f64(self.config.stop_timeout_secs);
        let replay_last = [false, true];
        for replay_round in replay_last {
            let indices: Vec<usize> = (0..self.processes.len())
                .filter(|&i| (self.processes[i].spec.name == "replay") == replay_round)
                .filter(|&i| self.processes[i].running.is_some())
                .collect();
            for &i in &indices {
                let running = self.processes[i].running.as_ref().expect("filtered");
                // SAFETY: kill(2) on our own child's pid has no memory-safety preconditions.
                unsafe {
                    libc::kill(running.child.id() as i32, libc::SIGTERM);
                }
            }
            let deadline = Instant::now() + timeout;
            for &i in &indices {
                let mut running = self.processes[i].running.take().expect("filtered");
                let status = loop {
                    match running.child.try_wait() {
                        Ok(Some(status)) => break status.to_string(),
                        Ok(None) if Instant::now() < deadline => std::thread::sleep(POLL / 4),
                        _ => {
                            let _ = running.child.kill();
                            let _ = running.child.wait();
                            break format!("SIGKILL after {timeout:?}");
                        }
                    }
                };
                let name = self.processes[i].spec.name.clone();
                self.record_process(i, 0, false);
                self.record(|store, job| {
                    store.add_event(job, "process_stopped", &format!("{name} stopped: {status}"))
                });
            }
        }
    }

    fn tail_metrics(&mut self) {
        if let Some(step) = record_metrics(&self.store, &self.job, self.metrics.as_mut()) {
            self.step = self.step.max(step);
        }
    }

    /// FineTune: the first actor episode whose return beats the solve criterion records the
    /// newest learner step as the job's solved step (once).
    fn watch_solve(&mut self) {
        let JobKind::Train { plan, .. } = &self.kind else {
            return;
        };
        let Some(bar) = plan.solve_return else {
            return;
        };
        if self.solved {
            return;
        }
        for process in &self.processes {
            let name = &process.spec.name;
            if name.starts_with("actor-") && !self.episodes.contains_key(name) {
                let path = self.layout.dir.join(name).join("episodes.jsonl");
                self.episodes
                    .insert(name.clone(), MetricsTail::of_kind(path, "episode"));
            }
        }
        let mut first: Option<(String, f64)> = None;
        for (actor, tail) in self.episodes.iter_mut() {
            for record in tail.poll() {
                let score = record
                    .values
                    .get("score")
                    .copied()
                    .unwrap_or(f64::NEG_INFINITY);
                if score > bar && first.is_none() {
                    first = Some((actor.clone(), score));
                }
            }
        }
        let Some((actor, score)) = first else {
            return;
        };
        self.solved = true;
        let step = self.step;
        let message = format!(
            "solved: {actor} episode return {score:.1} > {bar} first seen at learner step {step}"
        );
        info!("{message}");
        self.record(|store, job| {
            store.set_solved(job, step)?;
            store.add_event(job, "solved", &message)
        });
    }

    fn log_path(&self, name: &str) -> PathBuf {
        self.layout.logs().join(format!("{name}.log"))
    }

    fn record_process(&self, index: usize, pid: i64, running: bool) {
        let process = &self.processes[index];
        let row = pb::JobProcess {
            name: process.spec.name.clone(),
            pid,
            restarts: process.restarts,
            running,
        };
        self.record(|store, job| store.set_process(job, &row));
    }

    fn record(&self, write: impl FnOnce(&Store, &str) -> Result<(), crate::store::StoreError>) {
        record(&self.store, &self.job, write);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hrl_proto::credential::Role;

    fn finetune_plan(solve_return: Option<f64>) -> TrainPlan {
        let spec = pb::JobSpec {
            kind: Some(pb::job_spec::Kind::Train(pb::TrainJob {
                agent: "dreamerv3".into(),
                task: "walker_speed".into(),
                preset: "tiny".into(),
                steps: 10,
                actors: 1,
                ..Default::default()
            })),
        };
        let JobPlan::Train(mut plan) = crate::validate::validate(Some(&spec)).unwrap() else {
            unreachable!()
        };
        plan.solve_return = solve_return;
        plan
    }

    /// Issue 15: each process of a job gets only its own job credential (the servers the
    /// key, each actor a token that key verifies as bound to that actor's id), and no process
    /// gets the user's.
    #[test]
    fn each_process_gets_only_its_own_job_credential() {
        let dir = tempfile::tempdir().unwrap();
        let store = Arc::new(Store::in_memory().unwrap());
        let launcher = LocalLauncher::new(store, LocalConfig::default(), RunShape::default());
        let layout = JobLayout::new(dir.path(), "job-1");
        launcher.prepare(&layout).unwrap();
        let mut plan = finetune_plan(None);
        plan.actors = 2;
        let key = JobKey::generate();
        let specs = launcher.train_specs(&layout, &plan, &key).unwrap();
        let names: Vec<_> = specs.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["replay", "learner", "actor-1", "actor-2"]);
        for spec in &specs {
            let (name, value) = spec.credential.as_ref().unwrap();
            match spec.name.as_str() {
                "replay" | "learner" => {
                    assert_eq!(*name, KEY_ENV);
                    assert_eq!(JobKey::from_hex(value).unwrap(), key);
                }
                actor => {
                    assert_eq!(*name, TOKEN_ENV);
                    let id: u64 = actor.strip_prefix("actor-").unwrap().parse().unwrap();
                    // Each actor's token is bound to its own id.
                    assert_eq!(
                        key.verify(value),
                        Ok(hrl_proto::credential::Identity {
                            role: Role::Actor,
                            actor_id: Some(id)
                        }),
                        "{}",
                        spec.name
                    );
                }
            }
        }
        let eval = launcher
            .eval_specs(
                &layout,
                &EvalPlan {
                    agent: hrl_agent::AgentKind::Dreamerv3,
                    checkpoint: dir.path().join("step-1.ckpt"),
                    task: crate::catalog::task("walker_speed").unwrap(),
                    episodes: 1,
                    seed: 3,
                    policy: "sample",
                    layout: None,
                    action_repeat: 2,
                },
            )
            .unwrap();
        assert_eq!(
            eval[0].credential, None,
            "the evaluator makes no data-plane calls"
        );
    }

    fn supervisor(dir: &Path, plan: TrainPlan) -> (Supervisor, Arc<Store>, String) {
        let store = Arc::new(Store::in_memory().unwrap());
        let spec = pb::JobSpec {
            kind: Some(pb::job_spec::Kind::Train(pb::TrainJob::default())),
        };
        let job = store
            .insert_job(&spec, |_| dir.display().to_string())
            .unwrap();
        let layout = JobLayout::new(dir, &job);
        std::fs::create_dir_all(layout.configs()).unwrap();
        let key = JobKey::generate();
        let actor = actor_spec(
            Path::new("/bin"),
            &layout,
            &RunShape::default(),
            &plan,
            1,
            &key,
        )
        .unwrap();
        let supervisor = Supervisor {
            job: job.clone(),
            store: store.clone(),
            config: LocalConfig::default(),
            layout,
            processes: vec![Managed::new(actor)],
            stop: Arc::new(Mutex::new(None)),
            metrics: None,
            kind: JobKind::Train {
                plan,
                shape: RunShape::default(),
                bin_dir: PathBuf::from("/bin"),
                scale: Arc::new(Mutex::new(None)),
                next_actor: 2,
                key,
            },
            step: 0,
            episodes: HashMap::new(),
            solved: false,
            previous: Vec::new(),
        };
        (supervisor, store, job)
    }

    fn append(path: &Path, line: &str) {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        let mut file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .unwrap();
        writeln!(file, "{line}").unwrap();
    }

    #[test]
    fn the_first_episode_above_the_solve_return_records_the_learner_step_once() {
        let dir = tempfile::tempdir().unwrap();
        let (mut supervisor, store, job) = supervisor(dir.path(), finetune_plan(Some(-100.0)));
        let episodes = dir.path().join("actor-1/episodes.jsonl");
        supervisor.step = 12;
        append(
            &episodes,
            r#"{"time":1.0,"kind":"episode","step":1000,"score":-250.0}"#,
        );
        supervisor.watch_solve();
        assert_eq!(
            store.get_job(&job).unwrap().unwrap().solved_step,
            0,
            "-250 is below -100"
        );
        supervisor.step = 30;
        append(
            &episodes,
            r#"{"time":2.0,"kind":"episode","step":2000,"score":-40.0}"#,
        );
        supervisor.watch_solve();
        supervisor.step = 55;
        append(
            &episodes,
            r#"{"time":3.0,"kind":"episode","step":3000,"score":-10.0}"#,
        );
        supervisor.watch_solve();
        let record = store.get_job(&job).unwrap().unwrap();
        assert_eq!(record.solved_step, 30);
        let events = store.events_after(&job, 0).unwrap();
        let solved: Vec<&str> = events
            .iter()
            .filter(|e| e.kind == "solved")
            .map(|e| e.message.as_str())
            .collect();
        assert_eq!(
            solved,
            ["solved: actor-1 episode return -40.0 > -100 first seen at learner step 30"]
        );
    }

    #[test]
    fn without_a_solve_return_no_step_is_recorded() {
        let dir = tempfile::tempdir().unwrap();
        let (mut supervisor, store, job) = supervisor(dir.path(), finetune_plan(None));
        append(
            &dir.path().join("actor-1/episodes.jsonl"),
            r#"{"time":1.0,"kind":"episode","step":1000,"score":1e9}"#,
        );
        supervisor.step = 5;
        supervisor.watch_solve();
        assert_eq!(store.get_job(&job).unwrap().unwrap().solved_step, 0);
    }
}

/// Waits until none of `pids` is a live process working in `dir` (a pid reused by another
/// program, or a zombie, does not count), at most `limit`; returns those still running.
fn wait_for_exit(pids: &[i64], dir: &Path, limit: Duration) -> Vec<i64> {
    let deadline = Instant::now() + limit;
    let dir = dir.canonicalize().unwrap_or_else(|_| dir.to_path_buf());
    loop {
        let left: Vec<i64> = pids
            .iter()
            .copied()
            .filter(|pid| {
                // A zombie's cwd cannot be read; an exited pid has no /proc entry.
                std::fs::read_link(format!("/proc/{pid}/cwd")).is_ok_and(|cwd| cwd == dir)
            })
            .collect();
        if left.is_empty() || Instant::now() >= deadline {
            return left;
        }
        std::thread::sleep(POLL);
    }
}
