//! `hrl-eval`: zero-shot evaluation of a checkpoint on a task's evaluation suite (see
//! [`hrl_actor::eval`]). Thin on purpose: flags, logging and signals here.
//!
//! Once the checkpoint is loaded it prints `hrl-eval evaluating <suite>: <agent> agent,
//! <entries> entries x <episodes> episodes`; at the end one `hrl-eval result <json>` line per
//! episode (the lines of the output file, for launchers that read only the process's
//! output, e.g. pod logs), a table of the mean metrics per suite entry, then `hrl-eval done:
//! episodes <n> entries <n> env_steps <n> seconds <s> output <path>`. SIGINT or SIGTERM stop it between steps without writing results (exit 1).

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use clap::Parser;
use hrl_actor::eval::{self, EvalConfig, RESULT_PREFIX};
use hrl_proto::logging::LogFormat;
use hrl_replay::Shutdown;
use tracing::info;

/// Evaluates a checkpoint zero-shot on every entry of a task's evaluation suite.
#[derive(Parser, Debug)]
#[command(name = "hrl-eval", version)]
struct Args {
    /// TOML config (see the docs of hrl_actor::eval, or actor/README.md).
    #[arg(long)]
    config: PathBuf,
    /// Log line format on stderr.
    #[arg(long, value_enum, default_value_t = LogFormat::Text)]
    log_format: LogFormat,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    hrl_proto::logging::init(args.log_format);
    let config = EvalConfig::load(&args.config)
        .with_context(|| format!("loading {}", args.config.display()))?;
    let shutdown = Shutdown::new();
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    let mut signals = {
        let _guard = runtime.enter();
        hrl_proto::signals::StopSignals::install().context("SIGINT and SIGTERM handlers")?
    };
    let stopping = shutdown.clone();
    std::thread::spawn(move || {
        runtime.block_on(async move {
            let name = signals.recv().await;
            info!(signal = name, "stopping the evaluation");
            stopping.trigger();
        })
    });
    let episodes = config.episodes;
    let suite = config.suite.clone();
    let summary = eval::run(&config, &shutdown, |agent, entries| {
        println!(
            "hrl-eval evaluating {suite}: {agent} agent, {entries} entries x {episodes} episodes"
        );
        let _ = std::io::stdout().flush();
    })?;
    let mut stdout = std::io::stdout().lock();
    for result in &summary.results {
        writeln!(stdout, "{RESULT_PREFIX}{}", serde_json::to_string(result)?)?;
    }
    write!(stdout, "{}", eval::summary_table(&summary.results))?;
    writeln!(
        stdout,
        "hrl-eval done: episodes {} entries {} env_steps {} seconds {:.1} output {}",
        summary.results.len(),
        summary.entries,
        summary.env_steps,
        summary.seconds,
        config.output.display()
    )?;
    stdout.flush()?;
    Ok(())
}
