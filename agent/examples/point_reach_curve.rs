//! One learning curve of the random-target point reach (the learning tests' task, loop and
//! agents, `tests/common/point_reach.rs`): trains one agent of one seed until it reaches the
//! bar or `--max-updates`, and appends its curve to a CSV file, one row per evaluation:
//! `agent,seed,overrides,update,greedy_return,threshold,seconds`.
//!
//! `cargo run -p hrl-agent --example point_reach_curve -- --agent dreamerv3|director
//! [--seed N] [--max-updates N] [--envs N] [--batch BxT] [--threads N]
//! [--eval-mode greedy|sampled_goal_greedy_action] [--also-eval-mode MODE] [--csv FILE] [--no-stop] [OVERRIDE ...]`
//!
//! Rows are written once the run ends (solved or out of updates), so an interrupted run
//! leaves no partial curve in the file; `--no-stop` keeps training after the bar is reached
//! (whole curves for plots).

#[path = "../tests/common/point_reach.rs"]
#[allow(dead_code)]
mod point_reach;

use std::io::Write;

use hrl_agent::PolicyMode;
use point_reach::{director, flat_agent, train_until_solved, Setup};

struct Args {
    agent: String,
    seed: u64,
    setup: Setup,
    csv: Option<String>,
    overrides: Vec<String>,
}

fn eval_mode(flag: &str, name: String) -> Result<PolicyMode, String> {
    match name.as_str() {
        "greedy" => Ok(PolicyMode::Greedy),
        "sampled_goal_greedy_action" => Ok(PolicyMode::SampledGoalGreedyAction),
        other => Err(format!(
            "unknown {flag} '{other}'; known: greedy, sampled_goal_greedy_action"
        )),
    }
}

fn parse() -> Result<Args, String> {
    let mut args = Args {
        agent: String::new(),
        seed: 1,
        setup: Setup::random_target(1400, 2),
        csv: None,
        overrides: Vec::new(),
    };
    let mut it = std::env::args().skip(1);
    let value = |name: &str, v: Option<String>| v.ok_or(format!("{name} needs a value"));
    let number = |name: &str, v: Option<String>| -> Result<u64, String> {
        value(name, v)?.parse().map_err(|e| format!("{name}: {e}"))
    };
    while let Some(a) = it.next() {
        match a.as_str() {
            "--agent" => args.agent = value(&a, it.next())?,
            "--seed" => args.seed = number(&a, it.next())?,
            "--max-updates" => args.setup.max_updates = number(&a, it.next())? as usize,
            "--envs" => args.setup.envs = number(&a, it.next())? as usize,
            "--threads" => args.setup.threads = number(&a, it.next())? as i32,
            "--csv" => args.csv = Some(value(&a, it.next())?),
            "--no-stop" => args.setup.stop_when_solved = false,
            "--batch" => {
                let v = value(&a, it.next())?;
                let (b, t) = v.split_once('x').ok_or("--batch is BxT, e.g. 16x16")?;
                args.setup.batch = (
                    b.parse().map_err(|e| format!("--batch B: {e}"))?,
                    t.parse().map_err(|e| format!("--batch T: {e}"))?,
                );
            }
            "--eval-mode" => args.setup.eval_mode = eval_mode(&a, value(&a, it.next())?)?,
            "--also-eval-mode" => {
                args.setup.also_eval = Some(eval_mode(&a, value(&a, it.next())?)?)
            }
            other if other.starts_with("--") => return Err(format!("unknown flag {other}")),
            _ => args.overrides.push(a),
        }
    }
    if args.agent != "dreamerv3" && args.agent != "director" {
        return Err(format!(
            "--agent '{}': known agents are dreamerv3, director",
            args.agent
        ));
    }
    Ok(args)
}

fn main() {
    let args = parse().unwrap_or_else(|e| {
        eprintln!("point_reach_curve: {e}");
        std::process::exit(2);
    });
    let mut agent = if args.agent == "director" {
        director(args.seed, &args.overrides)
    } else {
        flat_agent(args.seed, &args.overrides)
    };
    let started = std::time::Instant::now();
    let report: &[&str] = if args.agent == "director" {
        &[
            "image_loss",
            "post_classes_used",
            "manager_entropy",
            "worker_reward",
        ]
    } else {
        &[
            "image_loss",
            "post_classes_used",
            "reward_loss",
            "actor_loss",
        ]
    };
    let outcome = train_until_solved(agent.as_mut(), args.setup, report);
    let seconds = started.elapsed().as_secs_f64();
    let solved = outcome
        .curve
        .iter()
        .find(|(_, r)| *r >= outcome.threshold)
        .map(|(u, _)| *u);
    println!(
        "{} seed {}: {} (bar {:.2}, best {:.2}) in {seconds:.0} s",
        args.agent,
        args.seed,
        solved.map_or("not solved".to_string(), |u| format!(
            "solved at update {u}"
        )),
        outcome.threshold,
        outcome.best()
    );
    if let Some(path) = &args.csv {
        let new = !std::path::Path::new(path).exists();
        let mut file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .unwrap_or_else(|e| {
                eprintln!("point_reach_curve: cannot open {path}: {e}");
                std::process::exit(1);
            });
        let mut text = String::new();
        if new {
            text.push_str("agent,seed,overrides,update,greedy_return,threshold,seconds\n");
        }
        for (update, ret) in &outcome.curve {
            text.push_str(&format!(
                "{},{},{},{update},{ret:.4},{:.4},{seconds:.1}\n",
                args.agent,
                args.seed,
                args.overrides.join(" ").replace(',', ";"),
                outcome.threshold
            ));
        }
        file.write_all(text.as_bytes())
            .and_then(|_| file.sync_all())
            .unwrap_or_else(|e| {
                eprintln!("point_reach_curve: cannot write {path}: {e}");
                std::process::exit(1);
            });
    }
}
