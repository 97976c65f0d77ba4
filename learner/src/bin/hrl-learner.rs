//! `hrl-learner`: the training process. Thin on purpose: flags, logging and signals here;
//! the loop is [`hrl_learner::Learner`].
//!
//! On start it prints one line to stdout, `hrl-learner listening on <address>` (Params and
//! Health over gRPC, the real port when the config says port 0), and once more at the end
//! `hrl-learner done at step <step> resumed from <step> params version <v> checkpoint <path>`. SIGINT or SIGTERM stop it
//! gracefully: the update in progress finishes, a checkpoint is written, exit 0.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use clap::Parser;
use hrl_learner::{Learner, LearnerConfig};
use hrl_proto::logging::LogFormat;
use hrl_replay::Shutdown;
use tracing::info;

/// Learner for hrl: trains the agent on batches from replay and publishes its parameters.
#[derive(Parser, Debug)]
#[command(name = "hrl-learner", version)]
struct Args {
    /// TOML config (see learner/README.md).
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
    let config = LearnerConfig::load(&args.config)
        .with_context(|| format!("loading {}", args.config.display()))?;
    let shutdown = Shutdown::new();
    watch_signals(shutdown.clone())?;
    let learner = Learner::start(config, shutdown)?;
    let mut stdout = std::io::stdout().lock();
    writeln!(
        stdout,
        "hrl-learner listening on {}",
        learner.grpc_address()
    )?;
    stdout.flush()?;
    drop(stdout);
    let summary = learner.run()?;
    info!(?summary, "learner stopped");
    let checkpoint = summary
        .last_checkpoint
        .as_ref()
        .map_or("none".to_string(), |p| p.display().to_string());
    println!(
        "hrl-learner done at step {} resumed from {} params version {} checkpoint {checkpoint}",
        summary.step, summary.resumed_from, summary.params_version
    );
    Ok(())
}

/// SIGINT/SIGTERM trigger `shutdown`; the training loop checks it between updates.
fn watch_signals(shutdown: Shutdown) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the signal runtime")?;
    std::thread::Builder::new()
        .name("signals".into())
        .spawn(move || {
            runtime.block_on(async {
                let Ok(mut signals) = hrl_proto::signals::StopSignals::install() else {
                    return;
                };
                let name = signals.recv().await;
                info!(signal = name, "stopping after the current update");
                shutdown.trigger();
            })
        })
        .context("starting the signal thread")?;
    Ok(())
}
