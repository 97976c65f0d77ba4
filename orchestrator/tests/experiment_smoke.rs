//! `hrl experiment run experiments/proxy_table1.toml --scale smoke` end to end: the real
//! `hrl` binary against a real `hrl-orchestrator` (the way `tests/tests/orchestrator.rs`
//! starts one: a small data-plane shape so that tiny jobs train at once), which launches
//! real `hrl-replay`, `hrl-learner`, `hrl-actor` and `hrl-eval` processes on the point
//! tasks. The other crates' binaries come from `cargo build --workspace --bins` (`make test`
//! builds them first).
//!
//! Waits are bounds on the run finishing, never timing assertions.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const TOKEN: &str = "experiment-smoke-token";
/// The whole smoke run (2 trains, 6 evaluations of 3000-step episodes) must end by then.
const LIMIT: Duration = Duration::from_secs(1800);

/// The directory of this crate's binaries, which must also hold the data plane's.
fn bin_dir() -> PathBuf {
    let dir = Path::new(env!("CARGO_BIN_EXE_hrl-orchestrator"))
        .parent()
        .unwrap()
        .to_path_buf();
    for name in ["hrl-replay", "hrl-learner", "hrl-actor", "hrl-eval"] {
        assert!(
            dir.join(name).exists(),
            "{} is missing: build the workspace's binaries first (cargo build --workspace --bins)",
            dir.join(name).display()
        );
    }
    dir
}

/// A running orchestrator, stopped with SIGTERM when dropped (its jobs' processes die with it).
struct Orchestrator {
    child: Child,
    address: String,
}

impl Drop for Orchestrator {
    fn drop(&mut self) {
        // SAFETY: kill(2) on our own child's pid has no memory-safety preconditions.
        unsafe {
            libc::kill(self.child.id() as i32, libc::SIGTERM);
        }
        let _ = self.child.wait();
    }
}

fn start_orchestrator(dir: &Path) -> Orchestrator {
    let config = dir.join("orchestrator.toml");
    std::fs::write(
        &config,
        format!(
            r#"listen = "127.0.0.1:0"
data_dir = "{data}"
token = "{TOKEN}"

[local]
bin_dir = "{bins}"
restart_limit = 2
restart_backoff_secs = 0.5
stop_timeout_secs = 60.0

[run]
batch_size = 4
seq_len = 16
chunk_steps = 16
samples_per_insert = 4.0
tolerance = 512.0
min_size = 128
publish_every = 5
# Not a divisor of the smoke scale's 4 updates: the learner's last update writes a record of
# its own.
log_every = 3
"#,
            data = dir.join("data").display(),
            bins = bin_dir().display(),
        ),
    )
    .unwrap();
    let log = std::fs::File::create(dir.join("orchestrator.log")).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_hrl-orchestrator"))
        .arg("--config")
        .arg(&config)
        .stdout(Stdio::piped())
        .stderr(log)
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let mut lines = BufReader::new(stdout).lines();
    let prefix = "hrl-orchestrator listening on ";
    let address = loop {
        match lines.next() {
            Some(Ok(line)) if line.starts_with(prefix) => {
                break line[prefix.len()..].trim().to_string()
            }
            Some(_) => continue,
            None => panic!(
                "the orchestrator exited before listening; log:\n{}",
                std::fs::read_to_string(dir.join("orchestrator.log")).unwrap_or_default()
            ),
        }
    };
    std::thread::spawn(move || lines.for_each(drop));
    Orchestrator { child, address }
}

#[test]
fn the_proxy_table1_smoke_run_trains_evaluates_and_reports_through_a_real_orchestrator() {
    let tmp = tempfile::tempdir().unwrap();
    let orchestrator = start_orchestrator(tmp.path());
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments/proxy_table1.toml");
    let results = tmp.path().join("results");
    let run = |log: &str| {
        let mut child = Command::new(env!("CARGO_BIN_EXE_hrl"))
            .args(["experiment", "run"])
            .arg(&file)
            .args(["--scale", "smoke", "--max-running", "2", "--results"])
            .arg(&results)
            .env("HRL_ADDRESS", &orchestrator.address)
            .env("HRL_TOKEN", TOKEN)
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(tmp.path().join(log)).unwrap())
            .spawn()
            .unwrap();
        let started = Instant::now();
        let status = loop {
            if let Some(status) = child.try_wait().unwrap() {
                break status;
            }
            if started.elapsed() > LIMIT {
                let _ = child.kill();
                panic!("the smoke run did not end within {LIMIT:?}");
            }
            std::thread::sleep(Duration::from_millis(500));
        };
        let mut stdout = String::new();
        std::io::Read::read_to_string(&mut child.stdout.take().unwrap(), &mut stdout).unwrap();
        let stderr = std::fs::read_to_string(tmp.path().join(log)).unwrap();
        (status, stdout, stderr)
    };

    let (status, stdout, stderr) = run("run-1.log");
    assert!(status.success(), "{status}\n{stderr}");
    let dir = results.join("proxy_table1-smoke");
    // The report is rewritten as each job ends (7 of the 8 leave others unfinished), and the
    // last one, with every job done, says nothing of being part way.
    let part_way = stderr
        .lines()
        .filter(|l| l.contains("proxy_table1: report so far in"))
        .count();
    assert_eq!(part_way, 7, "{stderr}");
    assert!(stderr.contains("(1 of 8 jobs finished)"), "{stderr}");
    let readme = std::fs::read_to_string(dir.join("README.md")).unwrap();
    assert!(!readme.contains("Written part way"), "{readme}");
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("state.json")).unwrap()).unwrap();
    let jobs = state["jobs"].as_object().unwrap();
    assert_eq!(jobs.len(), 8, "2 trains and 6 evaluations: {jobs:?}");
    assert_eq!(succeeded_in(&dir.join("jobs.csv")), 8);
    for name in [
        "zero-shot.md",
        "zero-shot.csv",
        "training.md",
        "README.md",
        "trajectories-point_box9.png",
        "trajectories-point_lmaze.png",
        "trajectories-point_smaze.png",
    ] {
        assert!(
            stdout.lines().any(|l| Path::new(l) == dir.join(name)),
            "{name} not reported: {stdout}"
        );
    }
    let zero_shot = std::fs::read_to_string(dir.join("zero-shot.md")).unwrap();
    for suite in ["point_box9", "point_lmaze", "point_smaze"] {
        assert!(zero_shot.contains(&format!("## {suite}")), "{zero_shot}");
        for agent in ["director", "dreamerv3"] {
            assert!(
                zero_shot.contains(&format!(
                    "| box5 | {agent} | sampled_goal_greedy_action | 1 | 1 |"
                )),
                "{agent} on {suite}: {zero_shot}"
            );
        }
    }

    // Every evaluator ran with the file's policy (the EvaluateJob carried it).
    let mut evaluators = 0;
    for entry in std::fs::read_dir(tmp.path().join("data/jobs")).unwrap() {
        let config = entry.unwrap().path().join("configs/eval.toml");
        if let Ok(text) = std::fs::read_to_string(&config) {
            evaluators += 1;
            assert!(
                text.contains("policy = \"sampled_goal_greedy_action\""),
                "{}: {text}",
                config.display()
            );
        }
    }
    assert_eq!(evaluators, 6);

    // Each learner wrote a record every 3 updates and one at its last (4), with the agent's
    // losses of the updates since the record before, so the job's step is its budget.
    let mut learners = 0;
    for entry in std::fs::read_dir(tmp.path().join("data/jobs")).unwrap() {
        let path = entry.unwrap().path().join("learner/metrics.jsonl");
        let Ok(text) = std::fs::read_to_string(&path) else {
            continue;
        };
        learners += 1;
        let records: Vec<serde_json::Value> = text
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        let steps: Vec<u64> = records
            .iter()
            .map(|r| r["step"].as_u64().unwrap())
            .collect();
        assert_eq!(steps, [3, 4], "{}", path.display());
        let last = records.last().unwrap();
        assert!(
            last["model_loss"].as_f64().is_some_and(f64::is_finite),
            "{}: {last}",
            path.display()
        );
    }
    assert_eq!(learners, 2);

    // `tensorboard --logdir <data dir>` sees every train job's learner and actor, with the
    // learner's losses and the actors' episode scores (the tensorboard package's reader).
    let python =
        std::env::var("HRL_TENSORBOARD_PYTHON").expect("HRL_TENSORBOARD_PYTHON (make setup)");
    let script = "import json, sys\n\
                  from tensorboard.backend.event_processing import event_multiplexer\n\
                  m = event_multiplexer.EventMultiplexer()\n\
                  m.AddRunsFromDirectory(sys.argv[1])\n\
                  m.Reload()\n\
                  print(json.dumps({run: sorted(tags['scalars']) for run, tags in m.Runs().items()}))\n";
    let output = stdout_of(
        Command::new(python)
            .args(["-c", script])
            .arg(tmp.path().join("data")),
    );
    let runs: std::collections::BTreeMap<String, Vec<String>> =
        serde_json::from_slice(&output).unwrap();
    let learners: Vec<_> = runs.keys().filter(|r| r.ends_with("/learner")).collect();
    let actors: Vec<_> = runs.keys().filter(|r| r.ends_with("/actor-1")).collect();
    assert_eq!((learners.len(), actors.len()), (2, 2), "{runs:?}");
    for run in learners {
        assert!(
            runs[run].contains(&"train/image_loss".to_string()),
            "{run}: {:?}",
            runs[run]
        );
    }
    // An actor has scalars once one of its episodes ended (at this scale, not always both).
    assert!(
        actors
            .iter()
            .any(|run| runs[*run].contains(&"episode/score".to_string())),
        "{runs:?}"
    );

    // A rerun submits nothing and writes the same tables.
    let (status, _, stderr) = run("run-2.log");
    assert!(status.success(), "{stderr}");
    assert!(stderr.contains("8 of 8 jobs already succeeded"), "{stderr}");
    assert!(!stderr.contains("submitted"), "{stderr}");
    assert_eq!(
        std::fs::read_to_string(dir.join("zero-shot.md")).unwrap(),
        zero_shot
    );
}

/// The SUCCEEDED rows of a report's `jobs.csv`.
fn succeeded_in(jobs_csv: &Path) -> usize {
    let csv = std::fs::read_to_string(jobs_csv).unwrap();
    let count = csv
        .lines()
        .skip(1)
        .filter(|l| l.contains(",SUCCEEDED,"))
        .count();
    eprintln!("{}:\n{csv}", jobs_csv.display());
    count
}

/// `hrl experiment run FILE --scale smoke --results RESULTS` against `address`, its stderr
/// into `log`.
fn spawn_run(file: &Path, results: &Path, address: &str, max_running: u32, log: &Path) -> Child {
    Command::new(env!("CARGO_BIN_EXE_hrl"))
        .args(["experiment", "run"])
        .arg(file)
        .args(["--scale", "smoke", "--max-running"])
        .arg(max_running.to_string())
        .arg("--results")
        .arg(results)
        .env("HRL_ADDRESS", address)
        .env("HRL_TOKEN", TOKEN)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(log).unwrap())
        .spawn()
        .unwrap()
}

/// The stdout of `command`, which must exit 0 (else its stderr is the panic).
fn stdout_of(command: &mut Command) -> Vec<u8> {
    let output = command.output().unwrap();
    assert!(
        output.status.success(),
        "{command:?}: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    output.stdout
}

fn run_snapshot(args: &[&Path]) -> String {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/run_snapshot.py");
    String::from_utf8(stdout_of(Command::new("python3").arg(script).args(args))).unwrap()
}

fn key_to_job(results: &Path) -> serde_json::Map<String, serde_json::Value> {
    let path = results.join("proxy_table2-smoke/state.json");
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    state["jobs"].as_object().unwrap().clone()
}

/// The run of a machine that is lost, carried to the next one by `scripts/run_snapshot.py`:
/// Table 2's smoke run is snapshotted while its orchestrator runs, after the pretraining job
/// ended and the next job was just submitted; the snapshot is restored into a data directory
/// at another path under a second orchestrator, and the same `hrl experiment run` line
/// finishes the run there: the pretraining job is reused (the five fine-tuning jobs start
/// from its restored checkpoint), the job that had not finished is FAILED "lost with its
/// machine" and runs again under a new id.
#[test]
fn a_snapshotted_run_goes_on_under_an_orchestrator_on_a_restored_data_directory() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    std::fs::create_dir_all(&a).unwrap();
    std::fs::create_dir_all(&b).unwrap();
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments/proxy_table2.toml");
    let results = tmp.path().join("results");
    let snapshot = tmp.path().join("snapshot");

    let first = start_orchestrator(&a);
    // One job at a time, in the plan's order: the pretraining job is job-1, the Director
    // from scratch job-2, submitted once job-1 has ended.
    let log = tmp.path().join("run-1.log");
    let mut client = spawn_run(&file, &results, &first.address, 1, &log);
    let started = Instant::now();
    let second_submitted = "train/smaze_scratch/director/seed0: submitted job-2";
    loop {
        let text = std::fs::read_to_string(&log).unwrap_or_default();
        if text.contains(second_submitted) {
            assert!(
                text.contains("train/box5/director/seed0: submitted job-1"),
                "{text}"
            );
            break;
        }
        assert!(
            client.try_wait().unwrap().is_none(),
            "the run ended early: {text}"
        );
        assert!(started.elapsed() < LIMIT, "job-2 not submitted: {text}");
        std::thread::sleep(Duration::from_millis(50));
    }
    let saved = run_snapshot(&[Path::new("save"), &a.join("data"), &snapshot]);
    let _ = client.kill();
    let _ = client.wait();
    drop(first);
    assert!(saved.contains("job-1 SUCCEEDED"), "{saved}");
    assert!(saved.contains("checkpoints of job-1;"), "{saved}");
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(snapshot.join("MANIFEST.json")).unwrap())
            .unwrap();
    assert!(
        manifest["files"]
            .as_object()
            .unwrap()
            .keys()
            .all(|f| f == "orchestrator.sqlite" || f.starts_with("jobs/job-1/")),
        "{manifest}"
    );
    // job-2 had just been submitted: its processes were still starting (seconds before a
    // 4-update job can end), so the snapshot has it unfinished.
    let job2 = manifest["jobs"]["job-2"].as_str().unwrap();
    assert!(matches!(job2, "PENDING" | "RUNNING"), "{manifest}");
    let before = key_to_job(&results);
    assert_eq!(before.len(), 2, "{before:?}");

    let restored = run_snapshot(&[Path::new("restore"), &snapshot, &b.join("data")]);
    assert!(
        restored.contains("FAILED as lost (they run again): job-2"),
        "{restored}"
    );
    let second = start_orchestrator(&b);
    let log = tmp.path().join("run-2.log");
    let mut client = spawn_run(&file, &results, &second.address, 2, &log);
    let status = loop {
        if let Some(status) = client.try_wait().unwrap() {
            break status;
        }
        assert!(
            started.elapsed() < LIMIT,
            "the run did not end within {LIMIT:?}"
        );
        std::thread::sleep(Duration::from_millis(500));
    };
    let stderr = std::fs::read_to_string(&log).unwrap();
    assert!(status.success(), "{status}\n{stderr}");

    let after = key_to_job(&results);
    assert_eq!(after.len(), 8, "{after:?}");
    assert_eq!(after["train/box5/director/seed0"], "job-1", "{after:?}");
    let rerun = after["train/smaze_scratch/director/seed0"]
        .as_str()
        .unwrap();
    assert_ne!(rerun, "job-2", "{after:?}");
    assert!(
        !stderr.contains("train/box5/director/seed0: submitted"),
        "{stderr}"
    );
    assert_eq!(
        succeeded_in(&results.join("proxy_table2-smoke/jobs.csv")),
        8
    );

    // The lost job says why under the second orchestrator.
    let store = rusqlite::Connection::open(b.join("data/orchestrator.sqlite")).unwrap();
    let (state, reason): (String, String) = store
        .query_row("SELECT state, reason FROM jobs WHERE id = 2", [], |r| {
            Ok((r.get(0)?, r.get(1)?))
        })
        .unwrap();
    assert_eq!(state, "FAILED");
    assert!(reason.contains("lost with its machine"), "{reason}");

    // Each fine-tuning job started from job-1's final checkpoint, restored under b.
    // (The data directory's canonical path: the orchestrator resolves it so.)
    let restored_checkpoint = std::fs::canonicalize(b.join("data"))
        .unwrap()
        .join("jobs/job-1/learner/checkpoints/step-0000000004.ckpt");
    assert!(restored_checkpoint.is_file());
    let finetunes: Vec<&str> = after
        .iter()
        .filter(|(key, _)| key.starts_with("finetune/"))
        .map(|(_, id)| id.as_str().unwrap())
        .collect();
    assert_eq!(finetunes.len(), 5);
    for id in finetunes {
        let config = b.join("data/jobs").join(id).join("configs/learner.toml");
        let text = std::fs::read_to_string(&config).unwrap();
        assert!(
            text.contains(&format!(
                "init_checkpoint = \"{}\"",
                restored_checkpoint.display()
            )),
            "{}: {text}",
            config.display()
        );
    }
}
