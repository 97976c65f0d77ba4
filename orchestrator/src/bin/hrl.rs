//! `hrl`: the command-line client of the orchestrator. Thin on purpose: parsing and logging
//! here, everything else in `hrl_orchestrator::cli`.

use std::process::ExitCode;

use clap::Parser;
use hrl_orchestrator::cli::Cli;

fn main() -> ExitCode {
    let cli = Cli::parse();
    hrl_proto::logging::init(cli.log_format);
    hrl_orchestrator::cli::run(cli)
}
