//! `hrl-actor`: one actor process (an env vector, the policy, chunks to replay). Thin on
//! purpose: flags, logging, signals and the health endpoint here; the loop is
//! [`hrl_actor::actor_loop::run`].
//!
//! On start it prints `hrl-actor listening on <address>` (its gRPC Health endpoint), and at
//! the end `hrl-actor done: actor_id <id> env_steps <n> chunks <n> first_sequence <a> next_sequence <b> acknowledged <n> params_version <v> steps_per_second <r>`.
//! SIGINT or SIGTERM stop it gracefully: replay acknowledges the buffered chunks, exit 0.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use clap::Parser;
use hrl_actor::{actor_loop, ActorConfig};
use hrl_proto::logging::LogFormat;
use hrl_proto::v1 as pb;
use hrl_replay::grpc_server::HealthGrpc;
use hrl_replay::Shutdown;
use tokio_stream::wrappers::TcpListenerStream;
use tracing::info;

/// Actor for hrl: steps environments with the latest policy and streams chunks to replay.
#[derive(Parser, Debug)]
#[command(name = "hrl-actor", version)]
struct Args {
    /// TOML config (see actor/README.md).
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
    let config = ActorConfig::load(&args.config)
        .with_context(|| format!("loading {}", args.config.display()))?;
    let shutdown = Shutdown::new();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    let listener = runtime
        .block_on(tokio::net::TcpListener::bind(&config.health_listen))
        .with_context(|| format!("health_listen {}", config.health_listen))?;
    let address = listener.local_addr()?;
    let health =
        pb::health_server::HealthServer::new(HealthGrpc::for_component("actor", shutdown.clone()));
    let stopping = shutdown.clone();
    let server = runtime.spawn(
        tonic::transport::Server::builder()
            .add_service(health)
            .serve_with_incoming_shutdown(TcpListenerStream::new(listener), async move {
                stopping.wait().await
            }),
    );
    runtime.spawn({
        let shutdown = shutdown.clone();
        async move {
            let Ok(mut signals) = hrl_proto::signals::StopSignals::install() else {
                return;
            };
            let name = signals.recv().await;
            info!(signal = name, "stopping: flushing chunks to replay");
            shutdown.trigger();
        }
    });
    let mut stdout = std::io::stdout().lock();
    writeln!(stdout, "hrl-actor listening on {address}")?;
    stdout.flush()?;
    drop(stdout);
    let summary = actor_loop::run(&config, &shutdown)?;
    shutdown.trigger();
    let _ = runtime.block_on(server);
    info!(?summary, "actor stopped");
    println!(
        "hrl-actor done: actor_id {} env_steps {} chunks {} first_sequence {} next_sequence {} acknowledged {} params_version {} steps_per_second {:.1}",
        summary.actor_id,
        summary.env_steps,
        summary.chunks,
        summary.first_sequence,
        summary.next_sequence,
        summary.sink.acknowledged(),
        summary.params_version,
        summary.env_steps as f64 / summary.seconds.max(1e-9)
    );
    Ok(())
}
