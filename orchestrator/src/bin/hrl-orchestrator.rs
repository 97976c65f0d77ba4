//! `hrl-orchestrator`: the control-plane process. Thin on purpose: flags, logging, signals
//! and wiring here; the service, store and launcher are in the library.
//!
//! On start it locks its data directory (a second orchestrator on it exits with an error
//! naming the first one's pid) and resolves it to an absolute path, then resumes the jobs
//! that a previous run left PENDING or RUNNING (`resume.rs`: started again from their
//! checkpoints and replay logs, or adopted on Kubernetes; FAILED with the reason where their
//! spec no longer passes admission), then prints `hrl-orchestrator listening on <address>`
//! (the real port when the config says port 0). SIGINT or SIGTERM stop it
//! gracefully: the server stops accepting calls, every running job's processes get SIGTERM
//! and stop as they do on a kill (the learner writes a checkpoint, replay syncs its log;
//! with `launcher = "kubernetes"` the job's objects are left running), and each unfinished
//! job stays PENDING or RUNNING with an `interrupted` event, so the next start on this data
//! directory resumes it; exit 0. To end a job for good, cancel it.

use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use hrl_orchestrator::config::LauncherKind;
use hrl_orchestrator::data_dir::DataDir;
use hrl_orchestrator::resume::resume_unfinished;
use hrl_orchestrator::validate::Admission;
use hrl_orchestrator::{
    JobService, KubernetesLauncher, Launcher, LocalLauncher, OrchestratorConfig, Store,
};
use hrl_proto::logging::LogFormat;
use tracing::info;

const SHUTDOWN_REASON: &str =
    "the orchestrator stopped while the job ran; its next start on this data directory resumes the job";

/// Orchestrator for hrl: serves JobService and runs the jobs' processes.
#[derive(Parser, Debug)]
#[command(name = "hrl-orchestrator", version)]
struct Args {
    /// TOML config (see orchestrator/README.md).
    #[arg(long)]
    config: PathBuf,
    /// Log line format on stderr.
    #[arg(long, value_enum, default_value_t = LogFormat::Text)]
    log_format: LogFormat,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    hrl_proto::logging::init(args.log_format);
    let mut config = OrchestratorConfig::load(&args.config)
        .with_context(|| format!("loading {}", args.config.display()))?;
    let token = config.resolve_token()?;
    // Held until exit: no second orchestrator on this directory, and an absolute path for
    // every job's processes (which run in their own working directories).
    let data_dir = DataDir::open(&config.data_dir)?;
    config.data_dir = data_dir.path().to_path_buf();
    let jobs_dir = config.data_dir.join("jobs");
    std::fs::create_dir_all(&jobs_dir)
        .with_context(|| format!("creating {}", jobs_dir.display()))?;
    let store_path = config.data_dir.join("orchestrator.sqlite");
    let store = Arc::new(
        Store::open(&store_path).with_context(|| format!("opening {}", store_path.display()))?,
    );
    let (launcher, cancel_wait): (Arc<dyn Launcher>, Duration) = match config.launcher {
        LauncherKind::Local => (
            Arc::new(LocalLauncher::new(
                store.clone(),
                config.local.clone(),
                config.run.clone(),
            )),
            Duration::from_secs_f64(config.local.stop_timeout_secs * 2.0 + 10.0),
        ),
        LauncherKind::Kubernetes => (
            Arc::new(
                KubernetesLauncher::new(
                    store.clone(),
                    config.kubernetes.clone(),
                    config.run.clone(),
                    config.data_dir.clone(),
                )
                .context("starting the Kubernetes launcher")?,
            ),
            // CancelJob waits for the deletes, not for the pods to be gone.
            Duration::from_secs_f64(config.kubernetes.poll_secs + 30.0),
        ),
    };
    info!(launcher = ?config.launcher, "launcher ready");
    // A local job's learner runs here; pods of the Kubernetes launcher request no GPU yet.
    let cuda_devices = match config.launcher {
        LauncherKind::Local => tch::Cuda::device_count(),
        LauncherKind::Kubernetes => 0,
    };
    let admission = Admission::server(&config.data_dir, cuda_devices)
        .with_context(|| format!("resolving {}", config.data_dir.display()))?;
    let resumed = resume_unfinished(&store, launcher.as_ref(), &admission)?;
    if !resumed.resumed.is_empty() || !resumed.failed.is_empty() {
        info!(resumed = ?resumed.resumed, failed = ?resumed.failed, "jobs the previous run left unfinished");
    }
    let service = JobService::new(store, launcher.clone(), jobs_dir, cancel_wait, admission);

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the runtime")?;
    runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind(&config.listen)
            .await
            .with_context(|| format!("cannot listen on {}", config.listen))?;
        let address = listener.local_addr()?;
        let mut stdout = std::io::stdout().lock();
        writeln!(stdout, "hrl-orchestrator listening on {address}")?;
        stdout.flush()?;
        drop(stdout);
        hrl_orchestrator::serve(listener, service, &token, stop_signal()).await?;
        anyhow::Ok(())
    })?;
    info!("stopping the jobs' processes");
    launcher.shutdown(SHUTDOWN_REASON);
    println!("hrl-orchestrator stopped");
    Ok(())
}

/// Completes on SIGINT or SIGTERM.
async fn stop_signal() {
    let Ok(mut signals) = hrl_proto::signals::StopSignals::install() else {
        return std::future::pending().await;
    };
    let name = signals.recv().await;
    info!(signal = name, "shutting down");
}
