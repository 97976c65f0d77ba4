//! The control plane end to end: the real `hrl-orchestrator` binary, driven only through its
//! gRPC API over a socket, launching real `hrl-replay`, `hrl-learner`, `hrl-actor` and
//! `hrl-eval` processes for Train, Evaluate and FineTune jobs (walker_speed, tiny preset).
//!
//! Waits are bounds on events (a state change, a metric row), never timing assertions.

use std::collections::BTreeSet;
use std::time::Duration;

use hrl_e2e::jobs::{
    client, connect, finished, get, start_orchestrator, start_orchestrator_named, state, train,
    until, watch, Jobs, LONG, TOKEN,
};
use hrl_proto::v1 as pb;
use pb::job_service_client::JobServiceClient;
use tonic::{Code, Status};

/// Whether a process with this pid exists (kill(pid, 0) succeeds).
fn alive(pid: i64) -> bool {
    // SAFETY: signal 0 only checks for existence; it has no memory-safety preconditions.
    unsafe { libc::kill(pid as i32, 0) == 0 }
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

/// The newest `step-N.ckpt` of a finished training job.
fn last_checkpoint(job: &pb::Job) -> std::path::PathBuf {
    let dir = std::path::Path::new(&job.work_dir).join("learner/checkpoints");
    std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "ckpt"))
        .max()
        .unwrap_or_else(|| panic!("no checkpoint in {}", dir.display()))
}

async fn submit(jobs: &mut Jobs, kind: pb::job_spec::Kind) -> Result<pb::Job, Status> {
    jobs.submit_job(pb::SubmitJobRequest {
        spec: Some(pb::JobSpec { kind: Some(kind) }),
    })
    .await
    .map(|r| r.into_inner())
}

/// One orchestrator, two Train jobs and an Evaluate job. Calls without the token and invalid
/// requests are refused and change nothing. Job A (12 updates) is watched from submission: it
/// goes RUNNING, its learner is killed with SIGKILL midway and restarted by the supervisor,
/// and the job ends SUCCEEDED with one metric row per update. Job B is scaled to two actors,
/// then cancelled: CancelJob returns it CANCELLED and none of its four pids is alive any
/// more. Job A's checkpoint is then evaluated zero-shot on the speed grid 0..8.
#[test]
fn train_scale_cancel_and_evaluate_through_the_grpc_api() {
    let tmp = tempfile::tempdir().unwrap();
    // In the orchestrator's environment (its config's token is the one it checks): the
    // jobs' processes must not inherit it.
    std::env::set_var("HRL_TOKEN", "the-users-token");
    let mut orchestrator = start_orchestrator(tmp.path());
    let address = orchestrator.address("hrl-orchestrator");

    runtime().block_on(async {
        let channel = connect(&address).await;
        let mut jobs = client(&channel, TOKEN);
        let list = |jobs: &mut Jobs| {
            let mut jobs = jobs.clone();
            async move {
                jobs.list_jobs(pb::ListJobsRequest::default())
                    .await
                    .unwrap()
                    .into_inner()
                    .jobs
            }
        };

        // Refused: no token, a wrong token; then invalid requests. Nothing is stored.
        let mut anonymous = JobServiceClient::new(channel.clone());
        let status = anonymous
            .submit_job(train("walker_speed", 12))
            .await
            .unwrap_err();
        assert_eq!(status.code(), Code::Unauthenticated, "{status:?}");
        let status = anonymous
            .list_jobs(pb::ListJobsRequest::default())
            .await
            .unwrap_err();
        assert_eq!(status.code(), Code::Unauthenticated, "{status:?}");
        let status = client(&channel, "not-the-token")
            .submit_job(train("walker_speed", 12))
            .await
            .unwrap_err();
        assert_eq!(status.code(), Code::Unauthenticated, "{status:?}");
        let with_layout = |task: &str, layout: &str| {
            let mut request = train(task, 12);
            if let Some(pb::job_spec::Kind::Train(t)) =
                request.spec.as_mut().and_then(|s| s.kind.as_mut())
            {
                t.layout = Some(layout.into());
            }
            request
        };
        for (request, field) in [
            (train("walker_sped", 12), "train.task"),
            (train("walker_speed", -4), "train.steps"),
            // A layout with an open wall, with two starts, and one for a task that takes none.
            (
                with_layout("point_box5", "11111\n1...1\n1.P..\n1...1\n11111\n"),
                "train.layout: layout for 'point_box5' (a box): open cell at row 2, column 4",
            ),
            (
                with_layout("point_box5", "11111\n1.P.1\n1.P.1\n1...1\n11111\n"),
                "train.layout: layout for 'point_box5' (a box): needs exactly one 'P'",
            ),
            (
                with_layout("walker_speed", "111\n1P1\n111\n"),
                "train.layout: 'walker_speed' is not a navigation task",
            ),
        ] {
            let status = jobs.submit_job(request).await.unwrap_err();
            assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
            assert!(status.message().starts_with(field), "{status:?}");
        }
        assert!(
            list(&mut jobs).await.is_empty(),
            "refused requests stored a job"
        );
        let mut health = pb::health_client::HealthClient::new(channel.clone());
        let reply = health
            .check(pb::HealthCheckRequest {})
            .await
            .unwrap()
            .into_inner();
        assert_eq!(reply.component, "orchestrator");

        // Job A: watched from submission to the end.
        let a = jobs
            .submit_job(train("walker_speed", 12))
            .await
            .unwrap()
            .into_inner();
        let mut watch_client = jobs.clone();
        let a_id = a.id.clone();
        let watch = tokio::spawn(async move {
            let mut stream = watch_client
                .watch_job(pb::WatchJobRequest { job_id: a_id })
                .await
                .unwrap()
                .into_inner();
            let mut updates = Vec::new();
            while let Some(update) = stream.message().await.unwrap() {
                updates.push(update.update.unwrap());
            }
            updates
        });
        let running = until(&mut jobs, &a.id, "job A runs its learner", |j| {
            j.processes.iter().any(|p| p.name == "learner" && p.running)
        })
        .await;
        assert_eq!(state(&running), pb::JobState::Running);

        // A second orchestrator on the same data directory is refused before it touches the
        // store (on start it would mark job A FAILED), and job A runs on.
        let second = std::process::Command::new(hrl_e2e::bin("hrl-orchestrator"))
            .arg("--config")
            .arg(tmp.path().join("orchestrator.toml"))
            .current_dir(tmp.path())
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&second.stderr);
        assert!(
            !second.status.success(),
            "a second orchestrator started: {stderr}"
        );
        assert!(
            stderr.contains("is in use by another hrl-orchestrator")
                && stderr.contains(&format!("pid {}", orchestrator.pid())),
            "{stderr}"
        );
        assert_eq!(state(&get(&mut jobs, &a.id).await), pb::JobState::Running);
        let mut read = Vec::new();
        for process in running.processes.iter().filter(|p| p.running && p.pid > 0) {
            let Ok(environ) = std::fs::read(format!("/proc/{}/environ", process.pid)) else {
                continue; // exited since
            };
            let environ = String::from_utf8_lossy(&environ);
            assert!(environ.contains("PATH="), "{}: {environ}", process.name);
            assert!(
                !environ.contains("HRL_TOKEN="),
                "{} inherited HRL_TOKEN",
                process.name
            );
            read.push(process.name.clone());
        }
        assert!(
            read.iter().any(|n| n == "learner"),
            "read the environments of {read:?}"
        );

        // Job B: cancelled once its replay, learner and actor run.
        let b = jobs
            .submit_job(train("walker_speed", 100_000))
            .await
            .unwrap()
            .into_inner();
        until(&mut jobs, &b.id, "job B runs three processes", |j| {
            j.processes
                .iter()
                .filter(|p| p.running && p.pid > 0)
                .count()
                == 3
        })
        .await;
        // ScaleJob: a second actor (actor-2) starts; a bad count is refused.
        let status = jobs
            .scale_job(pb::ScaleJobRequest {
                job_id: b.id.clone(),
                actors: 0,
            })
            .await
            .unwrap_err();
        assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
        assert!(status.message().starts_with("actors:"), "{status:?}");
        jobs.scale_job(pb::ScaleJobRequest {
            job_id: b.id.clone(),
            actors: 2,
        })
        .await
        .unwrap();
        let b_running = until(&mut jobs, &b.id, "job B runs a second actor", |j| {
            j.processes
                .iter()
                .any(|p| p.name == "actor-2" && p.running && p.pid > 0)
        })
        .await;
        let pids: Vec<i64> = b_running
            .processes
            .iter()
            .filter(|p| p.running)
            .map(|p| p.pid)
            .collect();
        assert_eq!(pids.len(), 4, "{b_running:?}");
        assert!(pids.iter().all(|&pid| alive(pid)), "{b_running:?}");
        let cancelled = jobs
            .cancel_job(pb::CancelJobRequest {
                job_id: b.id.clone(),
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(state(&cancelled), pb::JobState::Cancelled, "{cancelled:?}");
        assert_eq!(cancelled.reason, "cancelled by request");
        assert!(
            cancelled.processes.iter().all(|p| !p.running && p.pid == 0),
            "{cancelled:?}"
        );
        for pid in &pids {
            assert!(
                !alive(*pid),
                "pid {pid} of the cancelled job is still alive"
            );
        }
        let status = jobs
            .cancel_job(pb::CancelJobRequest {
                job_id: b.id.clone(),
            })
            .await
            .unwrap_err();
        assert_eq!(status.code(), Code::FailedPrecondition, "{status:?}");

        // Kill job A's learner midway; the supervisor restarts it.
        let midway = until(&mut jobs, &a.id, "job A's learner reaches update 3", |j| {
            j.step >= 3
        })
        .await;
        let learner = midway
            .processes
            .iter()
            .find(|p| p.name == "learner")
            .unwrap();
        assert!(
            midway.step < 12,
            "the learner finished before it could be killed: {midway:?}"
        );
        // SAFETY: kill(2) with a pid the orchestrator reported; no memory-safety preconditions.
        unsafe {
            libc::kill(learner.pid as i32, libc::SIGKILL);
        }
        let done = until(&mut jobs, &a.id, "job A finishes", |j| {
            [pb::JobState::Succeeded, pb::JobState::Failed].contains(&state(j))
        })
        .await;
        assert_eq!(state(&done), pb::JobState::Succeeded, "{done:?}");
        assert_eq!(done.step, 12);
        let restarted = done.processes.iter().find(|p| p.name == "learner").unwrap();
        assert_eq!(restarted.restarts, 1, "{done:?}");
        assert!(done.processes.iter().all(|p| !p.running), "{done:?}");

        // What WatchJob streamed: RUNNING before SUCCEEDED, the restart, one row per update.
        let updates = watch.await.unwrap();
        let states: Vec<pb::JobState> = updates
            .iter()
            .filter_map(|u| match u {
                pb::job_update::Update::Job(job) => Some(state(job)),
                _ => None,
            })
            .collect();
        assert!(states.contains(&pb::JobState::Running), "{states:?}");
        assert_eq!(states.last(), Some(&pb::JobState::Succeeded), "{states:?}");
        let events: Vec<String> = updates
            .iter()
            .filter_map(|u| match u {
                pb::job_update::Update::Event(e) => Some(e.message.clone()),
                _ => None,
            })
            .collect();
        assert!(
            events
                .iter()
                .any(|e| e.starts_with("learner: restart 1 of 2")),
            "{events:?}"
        );
        let metrics: Vec<&pb::MetricRow> = updates
            .iter()
            .filter_map(|u| match u {
                pb::job_update::Update::Metric(m) => Some(m),
                _ => None,
            })
            .collect();
        let steps: BTreeSet<i64> = metrics.iter().map(|m| m.step).collect();
        assert_eq!(steps, (1..=12).collect::<BTreeSet<_>>(), "{events:?}");
        let last = metrics.iter().filter(|m| m.step == 12).last().unwrap();
        assert!(last.values["model_loss"].is_finite(), "{last:?}");
        // The learner reads batches over shared memory and reached replay's gRPC Stats and
        // Episodes at the address the launcher gave it (replay asked for port 0).
        assert!(last.values["env_steps"] > 0.0, "{last:?}");
        assert!(
            last.values.contains_key("replay_samples_per_insert"),
            "{last:?}"
        );
        assert_eq!(done.metric_rows, 12);
        let checkpoints = std::path::Path::new(&done.work_dir).join("learner/checkpoints");
        let steps: Vec<u64> = std::fs::read_dir(&checkpoints)
            .unwrap()
            .filter_map(|e| {
                let name = e.ok()?.file_name().into_string().ok()?;
                name.strip_prefix("step-")?
                    .strip_suffix(".ckpt")?
                    .parse()
                    .ok()
            })
            .collect();
        assert!(steps.contains(&12), "{}: {steps:?}", checkpoints.display());

        let status = jobs
            .scale_job(pb::ScaleJobRequest {
                job_id: a.id.clone(),
                actors: 2,
            })
            .await
            .unwrap_err();
        assert_eq!(status.code(), Code::FailedPrecondition, "{status:?}");

        // Evaluate job A's checkpoint zero-shot on the speed grid: one row per speed and
        // metric, one episode each.
        let checkpoint = last_checkpoint(&done).display().to_string();
        let evaluate = |episodes: i32| {
            pb::job_spec::Kind::Evaluate(pb::EvaluateJob {
                checkpoint: checkpoint.clone(),
                suite: "walker_speed".into(),
                episodes,
                seed: 1,
                ..Default::default()
            })
        };
        let status = submit(&mut jobs, evaluate(0)).await.unwrap_err();
        assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
        assert!(
            status.message().starts_with("evaluate.episodes"),
            "{status:?}"
        );
        let e = submit(&mut jobs, evaluate(1)).await.unwrap();
        let e_done = finished(&mut jobs, &e.id).await;
        assert_eq!(state(&e_done), pb::JobState::Succeeded, "{e_done:?}");
        let table = jobs
            .get_evaluation(pb::GetEvaluationRequest {
                job_id: e.id.clone(),
            })
            .await
            .unwrap()
            .into_inner();
        let speeds: BTreeSet<i64> = table
            .rows
            .iter()
            .map(|r| {
                let task = r.task.as_ref().unwrap();
                assert_eq!(
                    (task.name.as_str(), task.mode.as_str()),
                    ("walker_speed", "eval")
                );
                task.params["v_target"] as i64
            })
            .collect();
        assert_eq!(speeds, (0..=8).collect::<BTreeSet<_>>());
        for metric in ["return", "mean_reward", "mean_abs_speed_error", "length"] {
            let rows: Vec<&pb::EvaluationRow> =
                table.rows.iter().filter(|r| r.metric == metric).collect();
            assert_eq!(rows.len(), 9, "{metric}: {table:?}");
            assert!(rows.iter().all(|r| r.value.is_finite() && r.episode == 0));
        }
        // An episode is 1000 env steps, 500 agent steps at action repeat 2; the mean per-step
        // reward is 1 - |v - v_target| <= 1.
        assert!(table
            .rows
            .iter()
            .filter(|r| r.metric == "length")
            .all(|r| r.value == 500.0));
        assert!(table
            .rows
            .iter()
            .filter(|r| r.metric == "mean_reward")
            .all(|r| r.value <= 1.0));
        let status = jobs
            .scale_job(pb::ScaleJobRequest {
                job_id: e.id.clone(),
                actors: 2,
            })
            .await
            .unwrap_err();
        assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");

        let listed = list(&mut jobs).await;
        let listed: Vec<(String, pb::JobState)> =
            listed.iter().map(|j| (j.id.clone(), state(j))).collect();
        assert_eq!(
            listed,
            [
                (a.id.clone(), pb::JobState::Succeeded),
                (b.id.clone(), pb::JobState::Cancelled),
                (e.id.clone(), pb::JobState::Succeeded)
            ]
        );
    });
    assert!(
        orchestrator.terminate(Duration::from_secs(120)).success(),
        "{}",
        orchestrator.log_text()
    );
}

/// How the first orchestrator of [`a_stopped_orchestrators_job_resumes`] stops.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Stop {
    /// SIGKILL: it dies at once, its job's processes get SIGTERM (`PR_SET_PDEATHSIG`).
    Kill,
    /// SIGTERM: it stops on purpose, stopping its job's processes itself.
    Terminate,
}

/// The orchestrator killed with SIGKILL while a job trains. Its job's processes get SIGTERM
/// (`PR_SET_PDEATHSIG`) and stop gracefully, the learner writing a checkpoint. A new
/// orchestrator on the same data directory resumes the job (before, it marked it FAILED):
/// the learner resumes from that checkpoint, the actor continues right after replay's last
/// sequence of it, and the job ends SUCCEEDED with one metric row per update.
#[test]
fn a_killed_orchestrators_job_resumes_from_its_checkpoint_under_the_next_one() {
    a_stopped_orchestrators_job_resumes(Stop::Kill);
}

/// The same with a graceful stop (SIGTERM, as `hrl up`'s Ctrl-C sends): the orchestrator
/// exits 0 after stopping the job's processes, and the job is not failed (before, it ended
/// FAILED "orchestrator stopped while the job ran" and an experiment reran it from the
/// start). It gets one `interrupted` event, then the next orchestrator resumes it from the
/// checkpoint its learner wrote on SIGTERM, as above.
#[test]
fn a_gracefully_stopped_orchestrators_job_resumes_from_its_checkpoint_under_the_next_one() {
    a_stopped_orchestrators_job_resumes(Stop::Terminate);
}

fn a_stopped_orchestrators_job_resumes(stop: Stop) {
    let tmp = tempfile::tempdir().unwrap();
    let mut orchestrator = start_orchestrator(tmp.path());
    let address = orchestrator.address("hrl-orchestrator");
    let steps = 30;
    let rt = runtime();
    let midway = rt.block_on(async {
        let mut jobs = client(&connect(&address).await, TOKEN);
        let job = jobs
            .submit_job(train("walker_speed", steps))
            .await
            .unwrap()
            .into_inner();
        until(&mut jobs, &job.id, "the learner reaches update 3", |j| {
            j.step >= 3
        })
        .await
    });
    assert!(midway.step < steps, "finished before the stop: {midway:?}");
    let pids: Vec<i64> = midway
        .processes
        .iter()
        .filter(|p| p.running && p.pid > 0)
        .map(|p| p.pid)
        .collect();
    assert_eq!(pids.len(), 3, "{midway:?}");
    match stop {
        Stop::Kill => orchestrator.kill9(),
        Stop::Terminate => {
            // A client follows the job through the stop, as `hrl experiment run` and `hrl
            // status --wait` do (before, its open stream held the stop forever: the server
            // waited for it, and it waited for the job, which is stopped after the server).
            let mut following = rt.block_on(async {
                let mut jobs = client(&connect(&address).await, TOKEN);
                let mut stream = watch(&mut jobs, &midway.id).await;
                assert!(stream.message().await.unwrap().is_some());
                stream
            });
            let status = orchestrator.terminate(LONG);
            assert!(status.success(), "{status:?}: {}", orchestrator.log_text());
            let ended = rt.block_on(async {
                loop {
                    match following.message().await {
                        Ok(Some(_)) => continue,
                        other => return other,
                    }
                }
            });
            let ended = ended.unwrap_err();
            assert_eq!(ended.code(), tonic::Code::Unavailable, "{ended:?}");
            assert!(ended.message().contains("shutting down"), "{ended:?}");
            // It stopped them itself before exiting.
            assert!(
                pids.iter().all(|&pid| !hrl_e2e::running(pid)),
                "{pids:?}: {}",
                orchestrator.log_text()
            );
        }
    }
    hrl_e2e::eventually(
        "the job's processes stop with their orchestrator",
        LONG,
        || pids.iter().all(|&pid| !hrl_e2e::running(pid)),
    );
    let work_dir = std::path::Path::new(&midway.work_dir);
    let logs = work_dir.join("logs");
    let learner_log = std::fs::read_to_string(logs.join("learner.log")).unwrap();
    let saved = hrl_e2e::last_field(&learner_log, "checkpoint written", "step")
        .unwrap_or_else(|| panic!("no checkpoint line in the learner's log:\n{learner_log}"));
    let actor_log = std::fs::read_to_string(logs.join("actor-1.log")).unwrap();
    // What the first life had been told is stored (a lower bound: its last progress line).
    let acknowledged_below =
        hrl_e2e::last_field(&actor_log, "progress", "acknowledged_below").unwrap_or(0);

    let mut orchestrator = start_orchestrator_named(tmp.path(), "orchestrator-2");
    let address = orchestrator.address("hrl-orchestrator");
    let (done, events) = runtime().block_on(async {
        let mut jobs = client(&connect(&address).await, TOKEN);
        let done = finished(&mut jobs, &midway.id).await;
        let mut stream = watch(&mut jobs, &midway.id).await;
        let mut events = Vec::new();
        while let Some(update) = stream.message().await.unwrap() {
            if let Some(pb::job_update::Update::Event(event)) = update.update {
                events.push((event.kind, event.message));
            }
        }
        (done, events)
    });
    assert_eq!(state(&done), pb::JobState::Succeeded, "{done:?}");
    assert_eq!(done.step, steps);
    assert_eq!(done.metric_rows, steps, "{done:?}");
    let kinds: Vec<&str> = events.iter().map(|(kind, _)| kind.as_str()).collect();
    let interrupted = kinds.iter().filter(|k| **k == "interrupted").count();
    assert_eq!(
        interrupted,
        usize::from(stop == Stop::Terminate),
        "{events:?}"
    );
    let resumed_at = kinds.iter().position(|k| *k == "resumed");
    assert!(resumed_at.is_some(), "{events:?}");
    if stop == Stop::Terminate {
        let at = kinds.iter().position(|k| *k == "interrupted").unwrap();
        assert!(at < resumed_at.unwrap(), "{events:?}");
        assert!(events[at].1.contains("resumes"), "{events:?}");
    }
    assert!(
        !events
            .iter()
            .any(|(kind, message)| kind == "state" && message.contains("FAILED")),
        "{events:?}"
    );
    let learner_log = std::fs::read_to_string(logs.join("learner.log")).unwrap();
    let resumed = hrl_e2e::last_field(&learner_log, "resumed from checkpoint", "step");
    assert_eq!(resumed, Some(saved), "{learner_log}");
    // The resumed actor continues after replay's last sequence of it: past every chunk the
    // first life was told is stored, so none of them is overwritten.
    let actor_log = std::fs::read_to_string(logs.join("actor-1.log")).unwrap();
    let firsts: Vec<u64> = actor_log
        .lines()
        .filter(|l| l.contains("acting"))
        .filter_map(|l| hrl_e2e::field(l, "first_sequence"))
        .collect();
    assert_eq!(firsts.len(), 2, "{actor_log}");
    assert_eq!(firsts[0], 0, "{actor_log}");
    assert!(
        firsts[1] > 0 && firsts[1] >= acknowledged_below,
        "resumed at {} though {acknowledged_below} were acknowledged: {actor_log}",
        firsts[1]
    );
    assert!(orchestrator.terminate(LONG).success());
}

/// The tensors of a checkpoint whose names start with one of `prefixes`, as raw bytes.
fn tensors(path: &std::path::Path, prefixes: &[&str]) -> Vec<(String, Vec<u8>)> {
    let bytes = std::fs::read(path).unwrap();
    let file = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut out: Vec<(String, Vec<u8>)> = file
        .tensors()
        .into_iter()
        .filter(|(name, _)| {
            prefixes.iter().any(|p| {
                name.starts_with(&format!("{p}/")) || name.starts_with(&format!("opt/{p}/"))
            })
        })
        .map(|(name, view)| (name, view.data().to_vec()))
        .collect();
    out.sort();
    out
}

/// A Director trained briefly, then fine-tuned with `freeze = [worker, vae]`: the fine-tune
/// job succeeds, its checkpoint's worker and goal-VAE tensors (and their optimizer moments)
/// are bit-identical to the ones it started from while the world model moved. An unknown
/// component in the freeze mask is refused and stores nothing.
#[test]
fn finetune_with_frozen_worker_and_vae_leaves_them_bit_identical() {
    let tmp = tempfile::tempdir().unwrap();
    let mut orchestrator = start_orchestrator(tmp.path());
    let address = orchestrator.address("hrl-orchestrator");
    runtime().block_on(async {
        let channel = connect(&address).await;
        let mut jobs = client(&channel, TOKEN);
        let trained = submit(
            &mut jobs,
            pb::job_spec::Kind::Train(pb::TrainJob {
                agent: "director".into(),
                task: "walker_speed".into(),
                preset: "tiny".into(),
                steps: 4,
                actors: 1,
                seed: 2,
                ..Default::default()
            }),
        )
        .await
        .unwrap();
        let trained = finished(&mut jobs, &trained.id).await;
        assert_eq!(state(&trained), pb::JobState::Succeeded, "{trained:?}");
        let start = last_checkpoint(&trained);

        let finetune = |freeze: &[&str]| {
            pb::job_spec::Kind::Finetune(pb::FineTuneJob {
                checkpoint: start.display().to_string(),
                task: "walker_speed".into(),
                freeze: freeze.iter().map(|f| f.to_string()).collect(),
                steps: 3,
                actors: 1,
                seed: 5,
                solve_return: None,
                layout: None,
                overrides: Vec::new(),
            })
        };
        let status = submit(&mut jobs, finetune(&["worker", "actor"]))
            .await
            .unwrap_err();
        assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
        assert!(
            status.message().starts_with("finetune.freeze"),
            "{status:?}"
        );
        let listed = jobs
            .list_jobs(pb::ListJobsRequest::default())
            .await
            .unwrap()
            .into_inner()
            .jobs;
        assert_eq!(
            listed.len(),
            1,
            "a refused request stored a job: {listed:?}"
        );

        let tuned = submit(&mut jobs, finetune(&["worker", "vae"]))
            .await
            .unwrap();
        let tuned = finished(&mut jobs, &tuned.id).await;
        assert_eq!(state(&tuned), pb::JobState::Succeeded, "{tuned:?}");
        assert_eq!(tuned.step, trained.step + 3, "{tuned:?}");
        let end = last_checkpoint(&tuned);

        let frozen_before = tensors(&start, &["worker", "vae"]);
        let frozen_after = tensors(&end, &["worker", "vae"]);
        assert!(
            frozen_before.len() > 10,
            "{:?}",
            frozen_before.iter().map(|t| &t.0).collect::<Vec<_>>()
        );
        assert_eq!(
            frozen_before.iter().map(|t| &t.0).collect::<Vec<_>>(),
            frozen_after.iter().map(|t| &t.0).collect::<Vec<_>>()
        );
        for ((name, before), (_, after)) in frozen_before.iter().zip(&frozen_after) {
            assert!(
                before == after,
                "frozen tensor {name} changed in fine-tuning"
            );
        }
        let moved = tensors(&start, &["wm"])
            .into_iter()
            .zip(tensors(&end, &["wm"]))
            .filter(|((_, before), (_, after))| before != after)
            .count();
        assert!(moved > 0, "fine-tuning did not change the world model");
    });
    assert!(
        orchestrator.terminate(Duration::from_secs(120)).success(),
        "{}",
        orchestrator.log_text()
    );
}
