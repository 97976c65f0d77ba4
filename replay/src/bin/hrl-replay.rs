//! `hrl-replay`: the replay service process (tables, durable log, gRPC and shm front ends).
//!
//! Thin on purpose: flags, logging and signals here; everything else is
//! [`hrl_replay::ReplayServer`]. On start it prints one line to stdout,
//! `hrl-replay listening on <address>`, with the real port when the config says port 0.
//! SIGINT or SIGTERM shut it down gracefully (drain, flush the logs, exit 0). A table log
//! that a failed write or fsync poisoned (see `log.rs`) makes it shut down and exit 1, so
//! that its supervisor (the orchestrator, Kubernetes) restarts it and the restart rebuilds
//! every table from what is on disk.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use clap::Parser;
use hrl_proto::logging::LogFormat;
use hrl_proto::signals::StopSignals;
use hrl_replay::{ReplayServer, ServiceConfig};
use tracing::{error, info};

/// How often the process looks for a poisoned table log.
const POISON_POLL: std::time::Duration = std::time::Duration::from_millis(500);

/// Replay for hrl: stores trajectory chunks durably and serves batches at the train ratio.
#[derive(Parser, Debug)]
#[command(name = "hrl-replay", version)]
struct Args {
    /// TOML config: [server], [log] and [tables.<name>] (see replay/README.md).
    #[arg(long)]
    config: PathBuf,
    /// Log line format on stderr.
    #[arg(long, value_enum, default_value_t = LogFormat::Text)]
    log_format: LogFormat,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    // iceoryx2 logs on its own; keep it to errors unless IOX2_LOG_LEVEL asks for more.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    hrl_proto::logging::init(args.log_format);
    let config = ServiceConfig::load(&args.config)
        .with_context(|| format!("loading {}", args.config.display()))?;
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        // Every call into the library core runs on this pool, one per stream at a time; the
        // config checks it is larger than both stream caps together.
        .max_blocking_threads(config.server.max_blocking_threads)
        .build()
        .context("starting the tokio runtime")?
        .block_on(serve(config))
}

async fn serve(config: ServiceConfig) -> anyhow::Result<()> {
    let mut signals =
        StopSignals::install().context("installing the SIGINT and SIGTERM handlers")?;
    let server = ReplayServer::start(config).await?;
    let mut stdout = std::io::stdout().lock();
    writeln!(stdout, "hrl-replay listening on {}", server.grpc_address())?;
    stdout.flush()?;
    drop(stdout);
    let replay = server.replay().clone();
    let poisoned = async move {
        loop {
            tokio::time::sleep(POISON_POLL).await;
            if let Some(found) = replay.poisoned() {
                return found;
            }
        }
    };
    let signal_name = tokio::select! {
        name = signals.recv() => name,
        (table, why) = poisoned => {
            error!(table, why, "a table log refuses inserts; shutting down so that a restart recovers it from disk");
            if let Err(e) = server.shutdown().await {
                error!(error = %e, "shutdown after the log failure");
            }
            anyhow::bail!("table '{table}': {why}; exiting so that a restart recovers the log from disk");
        }
    };
    info!(
        signal = signal_name,
        "shutting down: draining in-flight requests"
    );
    server.shutdown().await?;
    Ok(())
}
