//! The `hrl` command line. Global flags fall back to the environment: `--address` to
//! `HRL_ADDRESS` (else [`DEFAULT_ADDRESS`]), `--token` to `HRL_TOKEN`.

use std::path::PathBuf;

use clap::builder::TypedValueParser as _;
use clap::{Args, Parser, Subcommand, ValueEnum};
use hrl_proto::logging::LogFormat;

use crate::cli::experiment::Scale;
use crate::config::TOKEN_ENV;

/// The environment variable that holds the orchestrator's address when `--address` is not
/// given.
pub const ADDRESS_ENV: &str = "HRL_ADDRESS";
/// Where `hrl up` listens by default (the orchestrator config's default `listen`).
pub const DEFAULT_ADDRESS: &str = "http://127.0.0.1:50070";

/// hrl: train, evaluate and fine-tune world-model agents through an hrl orchestrator.
#[derive(Parser, Debug)]
#[command(name = "hrl", version)]
pub struct Cli {
    /// Orchestrator address [default: $HRL_ADDRESS, else http://127.0.0.1:50070].
    #[arg(long, global = true)]
    pub address: Option<String>,
    /// Bearer token of the orchestrator [default: $HRL_TOKEN].
    #[arg(long, global = true)]
    pub token: Option<String>,
    /// Log line format on stderr.
    #[arg(long, value_enum, default_value_t = LogFormat::Text, global = true)]
    pub log_format: LogFormat,
    #[command(subcommand)]
    pub command: Command,
}

impl Cli {
    /// `--address`, else `HRL_ADDRESS`, else [`DEFAULT_ADDRESS`].
    pub fn resolved_address(&self) -> String {
        resolve(self.address.as_deref(), std::env::var(ADDRESS_ENV).ok())
            .unwrap_or_else(|| DEFAULT_ADDRESS.to_string())
    }

    /// `--token`, else `HRL_TOKEN`; `None` when neither is set.
    pub fn resolved_token(&self) -> Option<String> {
        resolve(self.token.as_deref(), std::env::var(TOKEN_ENV).ok())
    }
}

fn resolve(flag: Option<&str>, env: Option<String>) -> Option<String> {
    flag.map(str::to_string)
        .or(env)
        .filter(|value| !value.is_empty())
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Run a local orchestrator in the foreground (Ctrl-C stops it and its jobs).
    Up(UpArgs),
    /// Submit a Train job; prints its id.
    Train(TrainArgs),
    /// Submit an Evaluate job (zero-shot suite of a checkpoint); prints its id.
    Eval(EvalArgs),
    /// Submit a FineTune job (a checkpoint, some components frozen); prints its id.
    Finetune(FinetuneArgs),
    /// Without JOB: all jobs as a table. With JOB: follow it until it ends (exit 0 if it
    /// SUCCEEDED, 1 otherwise).
    Status { job: Option<String> },
    /// Results of jobs: Evaluate jobs' tables side by side; for Train and FineTune jobs
    /// their real episodes and the env steps until the moving mean of the training return
    /// crossed the task's threshold.
    Results {
        #[arg(required = true)]
        jobs: Vec<String>,
        #[arg(long, value_enum, default_value_t = ResultsFormat::Table)]
        format: ResultsFormat,
        /// Training episodes in the moving mean of the threshold crossing.
        #[arg(long, default_value_t = crate::cli::metrics::DEFAULT_SOLVE_WINDOW,
              value_parser = clap::value_parser!(u32).range(1..).map(|w| w as usize))]
        window: usize,
    },
    /// PNG charts of jobs: learning curves (Train, FineTune: the actors' episode return
    /// against env steps, the jobs of one agent as a mean with a min-max band), return vs
    /// target speed (Evaluate), top-down trajectories (navigation). All jobs of one chart must
    /// be of one task.
    Plot {
        #[arg(required = true)]
        jobs: Vec<String>,
        /// Directory the PNGs are written to (created if missing).
        #[arg(long)]
        out: PathBuf,
        /// The learner metric drawn against env steps (default episode_return; e.g.
        /// episode_length, or episode_return/v_target=1.5 for one parameter bin).
        #[arg(long)]
        metric: Option<String>,
    },
    /// An item of the study as a file of jobs (experiments/*.toml): list or run them.
    Experiment {
        #[command(subcommand)]
        command: ExperimentCommand,
    },
    /// Cancel a job (its processes get SIGTERM).
    Cancel { job: String },
    /// Set the number of actor processes of a running Train or FineTune job.
    Scale {
        job: String,
        #[arg(long)]
        actors: i32,
    },
    /// Print fresh data-plane credentials for processes started by hand (the orchestrator
    /// makes its own per job): `HRL_JOB_KEY=...` for replay and the learner and
    /// `HRL_JOB_TOKEN=...` for actors, as `export` lines for a shell. With `--tls-dir`, also
    /// write a fresh CA and a server certificate for `--tls-name` (ca.pem, cert.pem, key.pem)
    /// and print the config lines that use them. Needs no orchestrator.
    Credentials(CredentialsArgs),
}

#[derive(clap::Args, Debug, Clone, PartialEq)]
pub struct CredentialsArgs {
    /// Write ca.pem, cert.pem and key.pem (0600) here: a CA made for this call only (its key
    /// is not kept) and a server certificate signed by it, for replay and the learner.
    #[arg(long)]
    pub tls_dir: Option<std::path::PathBuf>,
    /// A name the servers are dialled by (DNS name or IP address; repeat for more). Default:
    /// localhost and 127.0.0.1.
    #[arg(long = "tls-name", requires = "tls_dir")]
    pub tls_names: Vec<String>,
}

#[derive(Subcommand, Debug)]
pub enum ExperimentCommand {
    /// List the jobs FILE would submit (key, kind, agent, task, seed, steps, suite, freeze
    /// mask, dependency); needs no orchestrator.
    Plan {
        file: PathBuf,
        /// real: the file's budgets; smoke: its [smoke] steps, episodes and seeds.
        #[arg(long, value_enum, default_value_t = Scale::Real)]
        scale: Scale,
    },
    /// Submit FILE's jobs, follow them and write <results>/<name>/ (Markdown and CSV tables,
    /// PNG charts). Resumable: a rerun reuses finished jobs and submits only what is missing
    /// or failed.
    Run {
        file: PathBuf,
        #[arg(long, value_enum, default_value_t = Scale::Real)]
        scale: Scale,
        /// Where the report directory goes (<results>/<name>/, <name>-smoke/ at smoke scale).
        #[arg(long, default_value = "results")]
        results: PathBuf,
        /// Jobs running at once.
        #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(1..).map(|n| n as usize))]
        max_running: usize,
        /// The report directory of another experiment's run (its state.json), repeatable:
        /// a planned job with no job of its own takes that run's SUCCEEDED job with the very
        /// same request (same orchestrator) instead of training it again.
        #[arg(long = "reuse-from", value_name = "DIR")]
        reuse_from: Vec<PathBuf>,
    },
}

#[derive(Args, Debug)]
pub struct UpArgs {
    /// Data directory: the job store, every job's working directory, the generated config.
    #[arg(long, default_value = "hrl-data")]
    pub data_dir: PathBuf,
    /// host:port to listen on (port 0 picks a free one).
    #[arg(long, default_value = "127.0.0.1:50070")]
    pub listen: String,
}

/// `--wait`: follow the submitted job like `hrl status JOB`.
#[derive(Args, Debug, Clone, Copy)]
pub struct WaitArg {
    /// Follow the job until it ends; exit 1 unless it SUCCEEDED.
    #[arg(long)]
    pub wait: bool,
}

#[derive(Args, Debug)]
pub struct TrainArgs {
    /// dreamerv3 or director.
    #[arg(long)]
    pub agent: String,
    /// Training task, e.g. walker_speed.
    #[arg(long)]
    pub task: String,
    /// Agent preset: tiny, small, medium, director.
    #[arg(long, default_value = "tiny")]
    pub preset: String,
    /// Learner updates.
    #[arg(long)]
    pub steps: i64,
    /// Actor processes.
    #[arg(long, default_value_t = 1)]
    pub actors: i32,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Agent-config override `key=value` (dotted key, e.g. rssm.deter=128); repeatable.
    #[arg(long = "set", value_name = "KEY=VALUE", value_parser = parse_override)]
    pub overrides: Vec<String>,
    /// A navigation task's layout: a text grid file in the format of
    /// `envs/hrl_envs/layouts/*.txt`, sent with the job and checked by the orchestrator.
    #[arg(long, value_name = "FILE", value_parser = read_layout)]
    pub layout: Option<String>,
    #[command(flatten)]
    pub wait: WaitArg,
}

#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Learner checkpoint (`step-N.ckpt`) inside the orchestrator's data directory.
    #[arg(long)]
    pub checkpoint: String,
    /// Task whose evaluation suite runs, e.g. walker_speed.
    #[arg(long)]
    pub suite: String,
    /// Episodes per suite entry.
    #[arg(long, default_value_t = 1)]
    pub episodes: i32,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// How the policy picks: sample, greedy, or sampled_goal_greedy_action (Director:
    /// sampled goals, the worker's mode, the reference's evaluation).
    #[arg(long, default_value = "sample")]
    pub policy: String,
    /// A navigation task's layout: a text grid file in the format of
    /// `envs/hrl_envs/layouts/*.txt`, sent with the job and checked by the orchestrator.
    #[arg(long, value_name = "FILE", value_parser = read_layout)]
    pub layout: Option<String>,
    #[command(flatten)]
    pub wait: WaitArg,
}

#[derive(Args, Debug)]
pub struct FinetuneArgs {
    /// Learner checkpoint (`step-N.ckpt`) inside the orchestrator's data directory.
    #[arg(long)]
    pub checkpoint: String,
    #[arg(long)]
    pub task: String,
    /// Components to freeze, comma-separated (dreamerv3: wm, actor, critic; director: wm,
    /// manager, vae, worker).
    #[arg(long, value_delimiter = ',')]
    pub freeze: Vec<String>,
    /// Learner updates after the checkpoint.
    #[arg(long)]
    pub steps: i64,
    #[arg(long, default_value_t = 1)]
    pub actors: i32,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Solve criterion: record the learner step at which an actor episode's return first
    /// exceeds this (default: the task's own, e.g. ant_smaze -10000).
    #[arg(long)]
    pub solve_return: Option<f64>,
    /// A navigation task's layout: a text grid file in the format of
    /// `envs/hrl_envs/layouts/*.txt`, sent with the job and checked by the orchestrator.
    #[arg(long, value_name = "FILE", value_parser = read_layout)]
    pub layout: Option<String>,
    /// Override `key=value` of the checkpoint's agent config, repeatable: only fields that
    /// keep its networks (device, optimisers such as model_opt.lr, loss weights, horizons).
    #[arg(long = "set", value_name = "KEY=VALUE", value_parser = parse_override)]
    pub overrides: Vec<String>,
    #[command(flatten)]
    pub wait: WaitArg,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ResultsFormat {
    Table,
    Csv,
    Json,
}

/// `--layout FILE`: the file's text (checked by the orchestrator).
pub fn read_layout(path: &str) -> Result<String, String> {
    std::fs::read_to_string(path).map_err(|e| format!("cannot read the layout file {path}: {e}"))
}

/// `--set key=value`: a dotted key, `=`, a value (checked by the orchestrator).
pub fn parse_override(text: &str) -> Result<String, String> {
    match text.split_once('=') {
        Some((key, value)) if !key.trim().is_empty() && !value.trim().is_empty() => {
            Ok(format!("{}={}", key.trim(), value.trim()))
        }
        _ => Err(format!(
            "'{text}' is not key=value (e.g. --set rssm.deter=128)"
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(args: &[&str]) -> Result<Cli, clap::Error> {
        Cli::try_parse_from(std::iter::once("hrl").chain(args.iter().copied()))
    }

    #[test]
    fn train_without_task_is_an_error_naming_it() {
        let e = parse(&["train", "--agent", "director", "--steps", "10"]).unwrap_err();
        assert_eq!(e.kind(), clap::error::ErrorKind::MissingRequiredArgument);
        assert!(e.to_string().contains("--task"), "{e}");
    }

    #[test]
    fn train_flags_and_set_overrides_are_parsed() {
        let cli = parse(&[
            "--address",
            "http://h:1",
            "train",
            "--agent",
            "director",
            "--task",
            "walker_speed",
            "--steps",
            "500",
            "--actors",
            "3",
            "--set",
            "rssm.deter=128",
            "--set",
            " lr = 3e-4",
            "--wait",
        ])
        .unwrap();
        assert_eq!(cli.resolved_address(), "http://h:1");
        let Command::Train(train) = cli.command else {
            panic!("{:?}", cli.command)
        };
        assert_eq!(
            (
                train.agent.as_str(),
                train.task.as_str(),
                train.preset.as_str()
            ),
            ("director", "walker_speed", "tiny")
        );
        assert_eq!((train.steps, train.actors, train.seed), (500, 3, 0));
        assert_eq!(train.overrides, ["rssm.deter=128", "lr=3e-4"]);
        assert!(train.wait.wait);
    }

    #[test]
    fn a_set_without_key_or_value_is_refused() {
        assert_eq!(parse_override("a.b=1").unwrap(), "a.b=1");
        for bad in ["rssm.deter", "=3", "rssm.deter=", ""] {
            assert!(
                parse_override(bad).unwrap_err().contains("key=value"),
                "{bad}"
            );
        }
        let e = parse(&[
            "train",
            "--agent",
            "dreamerv3",
            "--task",
            "walker_speed",
            "--steps",
            "1",
            "--set",
            "nokey",
        ])
        .unwrap_err();
        assert!(e.to_string().contains("'nokey' is not key=value"), "{e}");
    }

    #[test]
    fn finetune_freeze_is_a_comma_list_and_flags_beat_the_environment() {
        let cli = parse(&[
            "finetune",
            "--checkpoint",
            "c/step-200.ckpt",
            "--task",
            "walker_speed",
            "--freeze",
            "wm,vae",
            "--steps",
            "50",
        ])
        .unwrap();
        let Command::Finetune(finetune) = &cli.command else {
            panic!("{:?}", cli.command)
        };
        assert_eq!(finetune.freeze, ["wm", "vae"]);
        assert_eq!(
            resolve(Some("flag"), Some("env".into())).as_deref(),
            Some("flag")
        );
        assert_eq!(resolve(None, Some("env".into())).as_deref(), Some("env"));
        assert_eq!(resolve(None, Some(String::new())), None);
    }
}
