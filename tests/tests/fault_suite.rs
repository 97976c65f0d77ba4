//! The fault suite's kill loops (issue 15 item 7), run by `make fault-suite` and not by
//! `make test` (they take minutes). The orchestrator's is at the end
//! (`sigkill_the_orchestrator_...`). The data plane's: real `hrl-replay`, `hrl-learner` and two
//! `hrl-actor`s (one over shm, one over gRPC) train on `walker_speed`, and one of them at a
//! time is killed with SIGKILL at a random point and started again, `HRL_FAULT_KILLS` times
//! each (default 3), in an order and at moments drawn from `HRL_FAULT_SEED` (default 1).
//!
//! What it counts, and asserts:
//! - **chunks acknowledged, chunks lost.** Each actor's progress line says every chunk below
//!   `acknowledged_below` has been answered; the last such line before an actor is killed,
//!   and its summary when it stops at the end, bound what it was told is stored. Replay must
//!   hold every one of them: each life's acknowledged chunks lie at or below the actor's last
//!   stored sequence number (lost = 0), and the sequence numbers missing below the last are
//!   no more than the chunks killed lives had sent without an answer yet (a chunk lost in
//!   flight at a replay kill, which the actor died before sending again).
//! - **resumes exact.** A restarted learner must resume from the newest checkpoint on disk at
//!   the moment it was killed (or start fresh if there was none); a restarted actor must
//!   continue right after the last sequence number replay holds from it.
//!
//! It prints a table and, with `HRL_FAULT_REPORT_DIR=<dir>`, writes it to `<dir>/kill-loop.md`.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use hrl_e2e::{eventually, field, last_field, last_sequence, numbers, table_stats, Proc, Run};

const START: Duration = Duration::from_secs(180);
const LONG: Duration = Duration::from_secs(400);

/// xorshift64*: the kill order and moments, reproducible from the seed.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }

    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
}

fn env_u64(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .map(|v| {
            v.parse()
                .unwrap_or_else(|_| panic!("{name}={v} is not a number"))
        })
        .unwrap_or(default)
}

/// One run of an actor process: its first sequence number and (a lower bound of) the end of
/// the range it was told is stored: every sequence in `first..acknowledged_below`.
#[derive(Debug)]
struct Lifetime {
    first: u64,
    acknowledged_below: u64,
    killed: bool,
}

struct Actor {
    id: u64,
    config: std::path::PathBuf,
    proc: Proc,
    lifetimes: Vec<Lifetime>,
    restarts_exact: u64,
    restarts: u64,
    /// Per restart: replay's last sequence when it started (and, if it did not continue right
    /// after it, where it did).
    resumes: Vec<String>,
}

impl Actor {
    fn first_sequence(&mut self) -> u64 {
        let log = &self.proc.log;
        let mut first = None;
        eventually("the actor reports its first sequence", LONG, || {
            let text = std::fs::read_to_string(log).unwrap_or_default();
            first = last_field(&text, "acting", "first_sequence");
            first.is_some()
        });
        first.unwrap()
    }
}

/// Replay's last sequence of `actor_id` once it has not changed for 4 s (at most 120 s).
fn settled_last_sequence(replay: &str, actor_id: u64) -> Option<u64> {
    let deadline = Instant::now() + Duration::from_secs(120);
    let mut last = last_sequence(replay, "train", actor_id);
    let mut since = Instant::now();
    while since.elapsed() < Duration::from_secs(4) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(250));
        let now = last_sequence(replay, "train", actor_id);
        if now != last {
            (last, since) = (now, Instant::now());
        }
    }
    last
}

#[test]
#[ignore = "the fault suite (minutes): `make fault-suite`"]
fn sigkill_replay_learner_and_actors_at_random_points_loses_nothing_and_resumes_exactly() {
    let kills = env_u64("HRL_FAULT_KILLS", 3);
    let seed = env_u64("HRL_FAULT_SEED", 1);
    let mut rng = Rng(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1);
    let started = Instant::now();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let run = Run::new(dir, "fault_suite");
    let replay_config = run.replay_config();
    let mut replay = Proc::spawn("hrl-replay", "replay", &replay_config, dir);
    let replay_address = replay.address("hrl-replay");
    // Checkpoints every 0.6 s, so that most learner kills find one; many updates, so that the
    // learner trains through every kill (it is stopped with SIGTERM at the end).
    let learner_config = run.learner_config(1_000_000, "");
    let text = std::fs::read_to_string(&learner_config).unwrap().replace(
        "[params]",
        "[checkpoint]\nevery_minutes = 0.01\nkeep = 3\n\n[params]",
    );
    std::fs::write(&learner_config, text).unwrap();
    let mut learner = Proc::spawn("hrl-learner", "learner", &learner_config, dir);
    let learner_address = learner.address("hrl-learner");
    let mut actors: Vec<Actor> = [(1, false), (2, true)]
        .into_iter()
        .map(|(id, remote)| {
            let config = run.actor_config(id, remote, &learner_address);
            let mut proc = Proc::spawn("hrl-actor", &format!("actor-{id}"), &config, dir);
            proc.address("hrl-actor");
            Actor {
                id,
                config,
                proc,
                lifetimes: Vec::new(),
                restarts_exact: 0,
                restarts: 0,
                resumes: Vec::new(),
            }
        })
        .collect();
    let mut firsts: Vec<u64> = actors.iter_mut().map(Actor::first_sequence).collect();
    assert_eq!(firsts, [0, 0]);
    eventually("the learner trains", LONG, || run.learner_step() >= 3);

    let mut schedule: Vec<&str> = ["replay", "learner", "actor-1", "actor-2"]
        .iter()
        .flat_map(|p| std::iter::repeat_n(*p, kills as usize))
        .collect();
    for i in (1..schedule.len()).rev() {
        let j = rng.below(i as u64 + 1) as usize;
        schedule.swap(i, j);
    }
    let mut kills_of: BTreeMap<&str, u64> = BTreeMap::new();
    let (mut learner_resumes, mut learner_exact) = (0u64, 0u64);
    let mut learner_resumed_at: Vec<(Option<u64>, u64)> = Vec::new();
    for (round, target) in schedule.iter().enumerate() {
        // A random moment: 1 to 8 s after the previous restart, once the learner trains.
        let step = run.learner_step();
        eventually("the learner trains between kills", LONG, || {
            run.learner_step() > step
        });
        std::thread::sleep(Duration::from_millis(1000 + rng.below(7000)));
        *kills_of.entry(target).or_default() += 1;
        eprintln!(
            "[fault-suite] round {round}: SIGKILL {target} at {:.0} s (learner step {})",
            started.elapsed().as_secs_f64(),
            run.learner_step()
        );
        match *target {
            "replay" => {
                replay.kill9();
                replay = Proc::spawn(
                    "hrl-replay",
                    &format!("replay-{round}"),
                    &replay_config,
                    dir,
                );
                assert_eq!(replay.address("hrl-replay"), replay_address);
            }
            "learner" => {
                learner.kill9();
                let newest = run.checkpoint_steps().last().copied();
                learner = Proc::spawn(
                    "hrl-learner",
                    &format!("learner-{round}"),
                    &learner_config,
                    dir,
                );
                assert_eq!(learner.address("hrl-learner"), learner_address);
                let log = learner.log.clone();
                let mut resumed = None;
                match newest {
                    Some(_) => eventually("the restarted learner resumes", LONG, || {
                        let text = std::fs::read_to_string(&log).unwrap_or_default();
                        resumed = last_field(&text, "resumed from checkpoint", "step");
                        resumed.is_some()
                    }),
                    None => resumed = Some(0),
                }
                learner_resumes += 1;
                let resumed = resumed.unwrap();
                learner_exact += u64::from(Some(resumed) == newest || newest.is_none());
                learner_resumed_at.push((newest, resumed));
            }
            name => {
                let index = actors
                    .iter()
                    .position(|a| format!("actor-{}", a.id) == name)
                    .unwrap();
                let actor = &mut actors[index];
                let log = std::fs::read_to_string(&actor.proc.log).unwrap_or_default();
                let first = firsts[index];
                // What the actor had been told before the kill (a lower bound: acks after its
                // last progress line cannot be seen).
                let acknowledged_below = last_field(&log, "progress", "acknowledged_below")
                    .unwrap_or(first)
                    .max(first);
                actor.proc.kill9();
                actor.lifetimes.push(Lifetime {
                    first,
                    acknowledged_below,
                    killed: true,
                });
                // Chunks the dead actor had in flight may still land: an shm request waiting in
                // replay's queue (for the rate limiter) is stored even though its sender is
                // gone. Restart once replay's last sequence has held still for 4 s.
                let last = settled_last_sequence(&replay_address, actor.id);
                actor.proc =
                    Proc::spawn("hrl-actor", &format!("{name}-{round}"), &actor.config, dir);
                actor.proc.address("hrl-actor");
                firsts[index] = actor.first_sequence();
                actor.restarts += 1;
                let exact = firsts[index] == last.map_or(0, |l| l + 1);
                actor.restarts_exact += u64::from(exact);
                actor.resumes.push(format!(
                    "{}{}",
                    last.map_or("none".into(), |l| l.to_string()),
                    if exact {
                        String::new()
                    } else {
                        format!(" (restarted at {})", firsts[index])
                    }
                ));
            }
        }
    }

    // Stop everything cleanly: each actor flushes and says what was acknowledged.
    eventually("the learner trains after the last kill", LONG, || {
        run.learner_step() > 0
    });
    for (index, actor) in actors.iter_mut().enumerate() {
        actor.proc.signal(libc::SIGTERM);
        let summary = numbers(&actor.proc.wait_line("hrl-actor done:", START));
        assert!(
            actor.proc.wait(START).success(),
            "{}",
            actor.proc.log_text()
        );
        assert_eq!(summary["first_sequence"], firsts[index], "{summary:?}");
        actor.lifetimes.push(Lifetime {
            first: summary["first_sequence"],
            acknowledged_below: summary["first_sequence"] + summary["acknowledged"],
            killed: false,
        });
    }
    learner.signal(libc::SIGTERM);
    learner.wait_line("hrl-learner done at step", LONG);
    assert!(learner.wait(START).success(), "{}", learner.log_text());
    let stats = table_stats(&replay_address, "train");
    let lasts: Vec<Option<u64>> = actors
        .iter()
        .map(|a| last_sequence(&replay_address, "train", a.id))
        .collect();
    assert!(replay.terminate(START).success(), "{}", replay.log_text());

    // Count. A sequence number below an actor's last may be missing only where a killed life
    // had sent chunks it was not answered for (at or above its `acknowledged_below`, below
    // where the next life started): a chunk lost in flight at a replay kill that the actor
    // died before sending again. More holes than that means an acknowledged chunk is gone.
    let contiguous: u64 = lasts.iter().map(|l| l.map_or(0, |l| l + 1)).sum();
    let holes = contiguous.saturating_sub(stats.chunks);
    let unanswered: u64 = actors
        .iter()
        .map(|a| {
            a.lifetimes
                .windows(2)
                .map(|w| w[1].first.saturating_sub(w[0].acknowledged_below))
                .sum::<u64>()
        })
        .sum();
    let mut rows = Vec::new();
    let (mut acknowledged_all, mut lost_all) = (0u64, 0u64);
    for (actor, last) in actors.iter().zip(&lasts) {
        let held_below = last.map_or(0, |l| l + 1);
        let acknowledged: u64 = actor
            .lifetimes
            .iter()
            .map(|l| l.acknowledged_below.saturating_sub(l.first))
            .sum();
        let lost: u64 = actor
            .lifetimes
            .iter()
            .map(|l| l.acknowledged_below.saturating_sub(l.first.max(held_below)))
            .sum();
        acknowledged_all += acknowledged;
        lost_all += lost;
        rows.push((
            actor.id,
            actor.lifetimes.len(),
            acknowledged,
            lost,
            held_below,
        ));
    }
    let mut report = format!(
        "Fault suite kill loop: seed {seed}, {kills} SIGKILLs per process, {:.0} s \
         (`HRL_FAULT_KILLS={kills} HRL_FAULT_SEED={seed} make fault-suite`).\n\n\
         | process | SIGKILLs | restarts resumed exactly |\n|---|---|---|\n",
        started.elapsed().as_secs_f64()
    );
    report.push_str(&format!(
        "| hrl-replay | {} | {} of {} (every acknowledged chunk read back; actors went on) |\n",
        kills_of.get("replay").copied().unwrap_or(0),
        kills_of.get("replay").copied().unwrap_or(0),
        kills_of.get("replay").copied().unwrap_or(0),
    ));
    report.push_str(&format!(
        "| hrl-learner | {} | {learner_exact} of {learner_resumes} from the newest checkpoint \
         (killed at / resumed from: {}) |\n",
        kills_of.get("learner").copied().unwrap_or(0),
        learner_resumed_at
            .iter()
            .map(|(n, r)| format!("{} / {r}", n.map_or("none".into(), |n| n.to_string())))
            .collect::<Vec<_>>()
            .join(", ")
    ));
    for actor in &actors {
        report.push_str(&format!(
            "| hrl-actor {} ({}) | {} | {} of {} right after replay's last sequence (last: {}) |\n",
            actor.id,
            if actor.id == 1 { "shm" } else { "gRPC" },
            kills_of
                .get(format!("actor-{}", actor.id).as_str())
                .copied()
                .unwrap_or(0),
            actor.restarts_exact,
            actor.restarts,
            actor.resumes.join(", ")
        ));
    }
    report.push_str(
        "\n| actor | lifetimes | chunks acknowledged | acknowledged but not stored | replay holds 0.. |\n|---|---|---|---|---|\n",
    );
    for (id, lifetimes, acknowledged, lost, held) in &rows {
        report.push_str(&format!(
            "| {id} | {lifetimes} | {acknowledged} | {lost} | {} |\n",
            held.saturating_sub(1)
        ));
    }
    report.push_str(&format!(
        "\nIn all: {acknowledged_all} chunks acknowledged, {lost_all} lost. The table holds {} \
         chunks; {holes} sequence numbers below the actors' last are missing, of at most \
         {unanswered} chunks the killed actors had sent without an answer yet (a chunk lost in \
         flight at a replay kill, not yet sent again). Rejected: {:?}.\n",
        stats.chunks, stats.rejected
    ));
    hrl_e2e::report("kill-loop", &report);

    assert_eq!(lost_all, 0, "{report}");
    assert!(
        holes <= unanswered,
        "{holes} sequence numbers below the actors' last are not stored, more than the {unanswered} \
         chunks their killed lives had not been answered for: an acknowledged chunk is missing. \
         {report}"
    );
    assert_eq!(learner_exact, learner_resumes, "{report}");
    for actor in &actors {
        assert_eq!(actor.restarts_exact, actor.restarts, "{report}");
        assert!(
            actor.lifetimes.iter().filter(|l| l.killed).count() as u64
                == kills_of[format!("actor-{}", actor.id).as_str()]
        );
    }
    for reason in ["malformed", "wrong_shape", "sequence", "foreign_actor"] {
        assert_eq!(
            stats.rejected.get(reason).copied().unwrap_or(0),
            0,
            "{report}"
        );
    }
}

/// The orchestrator's part of the kill loop: one Train job (walker_speed, two shm actors)
/// under a real `hrl-orchestrator`, which is killed with SIGKILL at a random point
/// `HRL_FAULT_KILLS` times and started again on the same data directory. Its job's processes
/// stop when it dies (`PR_SET_PDEATHSIG`); each new orchestrator must resume the job (the
/// learner from the newest checkpoint on disk, each actor after replay's last sequence of
/// it), and the job must end SUCCEEDED with one metric row per update. Afterwards the job's
/// replay log is opened by a fresh `hrl-replay`: every chunk an actor life was told is
/// stored must be there.
#[test]
#[ignore = "the fault suite (minutes): `make fault-suite`"]
fn sigkill_the_orchestrator_at_random_points_and_its_job_resumes_exactly() {
    use hrl_e2e::jobs::{client, connect, finished, get, start_orchestrator_named, state};
    use hrl_proto::v1 as pb;

    let kills = env_u64("HRL_FAULT_KILLS", 3);
    let seed = env_u64("HRL_FAULT_SEED", 1);
    let mut rng = Rng(seed.wrapping_mul(0x2545_f491_4f6c_dd1d) | 1);
    let started = Instant::now();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let steps = 120 + 60 * kills as i64;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let mut orchestrator = start_orchestrator_named(dir, "orchestrator-0");
    let mut address = orchestrator.address("hrl-orchestrator");
    let job = runtime.block_on(async {
        let mut jobs = client(&connect(&address).await, hrl_e2e::jobs::TOKEN);
        let mut request = hrl_e2e::jobs::train("walker_speed", steps);
        if let Some(pb::job_spec::Kind::Train(t)) =
            request.spec.as_mut().and_then(|s| s.kind.as_mut())
        {
            t.actors = 2;
        }
        jobs.submit_job(request).await.unwrap().into_inner()
    });
    let work_dir = std::path::PathBuf::from(&job.work_dir);
    let logs = work_dir.join("logs");
    let checkpoints = || hrl_e2e::checkpoint_steps(&work_dir.join("learner"));
    let job_now = |address: &str| {
        runtime.block_on(async {
            let mut jobs = client(&connect(address).await, hrl_e2e::jobs::TOKEN);
            get(&mut jobs, &job.id).await
        })
    };
    let (mut exact, mut resumed_at) = (0u64, Vec::new());
    for round in 0..kills {
        // A random moment, 1 to 8 s after the learner trains again under this orchestrator.
        let before = job_now(&address).step;
        eventually("the job trains under this orchestrator", LONG, || {
            let now = job_now(&address);
            now.step > before && now.processes.iter().filter(|p| p.running).count() == 4
        });
        std::thread::sleep(Duration::from_millis(1000 + rng.below(7000)));
        let now = job_now(&address);
        assert!(
            now.step < steps,
            "the job finished before kill {round}: {now:?}"
        );
        let pids: Vec<i64> = now
            .processes
            .iter()
            .filter(|p| p.running && p.pid > 0)
            .map(|p| p.pid)
            .collect();
        eprintln!(
            "[fault-suite] orchestrator round {round}: SIGKILL at {:.0} s (learner step {})",
            started.elapsed().as_secs_f64(),
            now.step
        );
        orchestrator.kill9();
        eventually(
            "the job's processes stop with their orchestrator",
            LONG,
            || pids.iter().all(|&pid| !hrl_e2e::running(pid)),
        );
        let newest = checkpoints().last().copied();
        let resumes_before = std::fs::read_to_string(logs.join("learner.log"))
            .unwrap_or_default()
            .matches("resumed from checkpoint")
            .count();
        orchestrator = start_orchestrator_named(dir, &format!("orchestrator-{}", round + 1));
        address = orchestrator.address("hrl-orchestrator");
        let mut resumed = None;
        eventually("the resumed learner loads a checkpoint", LONG, || {
            let log = std::fs::read_to_string(logs.join("learner.log")).unwrap_or_default();
            if log.matches("resumed from checkpoint").count() > resumes_before {
                resumed = last_field(&log, "resumed from checkpoint", "step");
            }
            resumed.is_some() || newest.is_none()
        });
        exact += u64::from(resumed == newest);
        resumed_at.push(format!(
            "{} / {}",
            newest.map_or("none".into(), |n| n.to_string()),
            resumed.map_or("fresh".into(), |r| r.to_string())
        ));
    }
    let done = runtime.block_on(async {
        let mut jobs = client(&connect(&address).await, hrl_e2e::jobs::TOKEN);
        finished(&mut jobs, &job.id).await
    });
    assert!(orchestrator.terminate(LONG).success());

    // Each actor life's progress lines (the log is appended across lives): where it started,
    // and how far it had been told its chunks are stored.
    let mut rows = Vec::new();
    let mut resumes_exact_actors = 0u64;
    let mut resumes_actors = 0u64;
    let mut lives_of = BTreeMap::new();
    for id in [1u64, 2] {
        let log = std::fs::read_to_string(logs.join(format!("actor-{id}.log"))).unwrap();
        let mut lives: Vec<Lifetime> = Vec::new();
        for line in log.lines() {
            if line.contains("acting") {
                if let Some(first) = field(line, "first_sequence") {
                    lives.push(Lifetime {
                        first,
                        acknowledged_below: first,
                        killed: true,
                    });
                }
            } else if line.contains("progress") {
                if let (Some(life), Some(below)) =
                    (lives.last_mut(), field(line, "acknowledged_below"))
                {
                    life.acknowledged_below = below.max(life.first);
                }
            }
        }
        lives_of.insert(id, lives);
    }
    // The job's replay log, opened by a fresh replay: what it holds of each actor.
    let config = std::fs::read_to_string(work_dir.join("configs/replay.toml")).unwrap();
    let port = hrl_e2e::free_port();
    let mut reopened = String::new();
    for line in config.lines() {
        if line.trim_start().starts_with("grpc_listen") {
            reopened.push_str(&format!("grpc_listen = \"127.0.0.1:{port}\"\n"));
        } else if line.trim_start().starts_with("shm_prefix") {
            reopened.push_str(&format!(
                "shm_prefix = \"{}/reopened\"\n",
                hrl_e2e::unique("fault_suite_orchestrator")
            ));
        } else {
            reopened.push_str(line);
            reopened.push('\n');
        }
    }
    let reopened = hrl_e2e::write_config(dir, "replay-reopened.toml", &reopened);
    let mut replay = Proc::spawn("hrl-replay", "replay-reopened", &reopened, &work_dir);
    let replay_address = replay.address("hrl-replay");
    let stats = table_stats(&replay_address, "train");
    let mut lost_all = 0u64;
    let mut acknowledged_all = 0u64;
    let mut contiguous = 0u64;
    for (id, lives) in &lives_of {
        let last = last_sequence(&replay_address, "train", *id);
        let held_below = last.map_or(0, |l| l + 1);
        contiguous += held_below;
        for pair in lives.windows(2) {
            resumes_actors += 1;
            resumes_exact_actors += u64::from(pair[1].first >= pair[0].acknowledged_below);
        }
        let acknowledged: u64 = lives
            .iter()
            .map(|l| l.acknowledged_below.saturating_sub(l.first))
            .sum();
        let lost: u64 = lives
            .iter()
            .map(|l| l.acknowledged_below.saturating_sub(l.first.max(held_below)))
            .sum();
        acknowledged_all += acknowledged;
        lost_all += lost;
        rows.push(format!(
            "| {id} | {} | {} | {acknowledged} | {lost} | {} |",
            lives.len(),
            lives
                .iter()
                .map(|l| l.first.to_string())
                .collect::<Vec<_>>()
                .join(", "),
            held_below.saturating_sub(1)
        ));
    }
    assert!(replay.terminate(LONG).success(), "{}", replay.log_text());
    let holes = contiguous.saturating_sub(stats.chunks);
    let report = format!(
        "Fault suite, the orchestrator: seed {seed}, {kills} SIGKILLs of `hrl-orchestrator` \
         while its Train job (walker_speed, {steps} updates, two shm actors) runs, each \
         followed by a new orchestrator on the same data directory; {:.0} s \
         (`HRL_FAULT_KILLS={kills} HRL_FAULT_SEED={seed} make fault-suite`).\n\n\
         | | result |\n|---|---|\n\
         | job | {} after {kills} kills, {} metric rows for {steps} updates |\n\
         | learner resumes from the newest checkpoint | {exact} of {kills} (newest on disk / \
         resumed from: {}) |\n\
         | actor restarts past every chunk acknowledged to the life before | \
         {resumes_exact_actors} of {resumes_actors} |\n\n\
         | actor | lives that began acting (a life killed while it loaded its envs has none) | first sequence of each | chunks acknowledged | acknowledged \
         but not stored | replay holds 0.. |\n|---|---|---|---|---|---|\n{}\n\n\
         In all: {acknowledged_all} chunks acknowledged, {lost_all} lost; the log holds {} \
         chunks, {holes} sequence numbers missing below the actors' last (chunks a stopped \
         life had sent without an answer). Rejected: {:?}.\n",
        started.elapsed().as_secs_f64(),
        match state(&done) {
            pb::JobState::Succeeded => "SUCCEEDED".to_string(),
            other => format!("{other:?} ({})", done.reason),
        },
        done.metric_rows,
        resumed_at.join(", "),
        rows.join("\n"),
        stats.chunks,
        stats.rejected,
    );
    hrl_e2e::report("orchestrator-kills", &report);
    assert_eq!(state(&done), pb::JobState::Succeeded, "{report}");
    assert_eq!(done.metric_rows, steps, "{report}");
    assert_eq!(exact, kills, "{report}");
    assert_eq!(resumes_exact_actors, resumes_actors, "{report}");
    assert_eq!(lost_all, 0, "{report}");
}
