//! The data plane end to end: real `hrl-replay`, `hrl-learner` and `hrl-actor` processes on
//! `walker_speed` with the tiny preset.
//!
//! Waits are bounds on events (a process printing a line, a counter reaching a value), never
//! timing assertions: on a loaded 2-core machine everything is just slower.

use std::time::Duration;

use hrl_e2e::{
    eventually, jsonl, last_sequence, last_sequence_over, numbers, table_stats, table_stats_over,
    Proc, Run,
};

const START: Duration = Duration::from_secs(180);
const LONG: Duration = Duration::from_secs(400);

/// One actor on iceoryx2 (chunks and params) and one over gRPC (chunks to replay, params
/// from the learner's WatchParams), one learner. The learner trains, both actors land in the
/// same table and swap in newer params, and the samples-per-insert ratio stays in bounds.
/// Midway, the gRPC actor is killed with SIGKILL: the learner keeps training, and the
/// restarted actor continues after the last sequence number replay holds from it.
#[test]
fn two_actors_feed_one_learner_over_shm_and_grpc_and_survive_an_actor_kill() {
    let tmp = tempfile::tempdir().unwrap();
    let run = Run::new(tmp.path(), "two_actors");
    let max_updates = 24;
    let (mut replay, replay_address, mut learner, learner_address) =
        replay_and_learner(&run, tmp.path(), max_updates);
    assert_eq!(replay_address, run.replay_address());
    let mut local = Proc::spawn(
        "hrl-actor",
        "actor-1",
        &run.actor_config(1, false, &learner_address),
        tmp.path(),
    );
    let remote_config = run.actor_config(2, true, &learner_address);
    let mut remote = Proc::spawn("hrl-actor", "actor-2", &remote_config, tmp.path());
    local.address("hrl-actor");
    remote.address("hrl-actor");

    eventually("the learner reaches update 10", LONG, || {
        run.learner_step() >= 10
    });
    eventually("replay holds chunks of the remote actor", LONG, || {
        last_sequence(&replay_address, "train", 2).is_some()
    });
    remote.kill9();
    let step_at_kill = run.learner_step();
    eventually(
        "the learner keeps training without the killed actor",
        LONG,
        || run.learner_step() >= step_at_kill + 5,
    );
    // Read after the wait: a chunk in flight at the kill may land a moment after it.
    let killed_at = last_sequence(&replay_address, "train", 2).unwrap();
    let mut remote = Proc::spawn("hrl-actor", "actor-2-restarted", &remote_config, tmp.path());
    remote.address("hrl-actor");

    let done = learner.wait_line("hrl-learner done at step", LONG);
    assert!(learner.wait(START).success());
    let learner_summary = numbers(&format!("step {done}"));
    assert_eq!(learner_summary["step"], max_updates, "{done}");
    let local_summary = numbers(&local_stop(&mut local));
    let remote_summary = numbers(&local_stop(&mut remote));

    // Both paths landed in the same table, each actor's chunks contiguous from its first
    // sequence and nothing stored twice: every acknowledged chunk is stored, and nothing
    // beyond the sequences the actors buffered.
    assert_eq!(local_summary["first_sequence"], 0);
    assert_eq!(
        remote_summary["first_sequence"],
        killed_at + 1,
        "the restarted actor continues after the last sequence replay held"
    );
    let stats = table_stats(&replay_address, "train");
    for (id, summary) in [(1, &local_summary), (2, &remote_summary)] {
        assert_acknowledged_are_stored(&replay_address, None, id, summary);
    }
    let acknowledged =
        local_summary["acknowledged"] + killed_at + 1 + remote_summary["acknowledged"];
    let buffered = local_summary["next_sequence"] + remote_summary["next_sequence"];
    assert!(
        (acknowledged..=buffered).contains(&stats.chunks),
        "stored {} chunks; acknowledged {acknowledged}, buffered {buffered}: {stats:?}",
        stats.chunks
    );
    // Nothing was refused as bad data ("rate_limited" counts inserts the limiter deferred;
    // the sinks retry those).
    for reason in ["malformed", "wrong_shape"] {
        assert_eq!(
            stats.rejected.get(reason).copied().unwrap_or(0),
            0,
            "{stats:?}"
        );
    }

    // Newer params reached both transports.
    assert!(local_summary["params_version"] >= 2, "{local_summary:?}");
    assert!(remote_summary["params_version"] >= 2, "{remote_summary:?}");

    // The rate limiter kept the observed ratio within its tolerance (plus one chunk's worth,
    // the documented overshoot of an indivisible insert).
    let t = run.table;
    let diff = stats.inserted_steps as f64 * t.samples_per_insert - stats.sampled_steps as f64;
    let offset = t.samples_per_insert * t.min_size as f64;
    let slack = t.tolerance + t.samples_per_insert * t.chunk_steps as f64;
    assert!(
        (diff - offset).abs() <= slack,
        "inserted {} sampled {} ratio {:.2}: diff {diff} outside {offset} +- {slack}",
        stats.inserted_steps,
        stats.sampled_steps,
        stats.samples_per_insert
    );
    assert!(stats.sampled_steps >= max_updates * (t.batch_size * t.seq_len) as u64);

    // The learner's metrics: one record per update, finite world-model loss, the version.
    let records = jsonl(&tmp.path().join("learner/metrics.jsonl"));
    let steps: Vec<u64> = records.iter().filter_map(|r| r["step"].as_u64()).collect();
    assert_eq!(steps, (1..=max_updates).collect::<Vec<_>>());
    let last = records.last().unwrap();
    assert!(
        last["model_loss"].as_f64().is_some_and(f64::is_finite),
        "{last}"
    );
    assert!(last["params_version"].as_f64().unwrap() >= 5.0, "{last}");
    // Every record says how many env steps the actors had taken (replay's Episodes), which
    // only grows, and never more than replay received in the end.
    let env_steps: Vec<f64> = records
        .iter()
        .map(|r| r["env_steps"].as_f64().unwrap_or(f64::NAN))
        .collect();
    assert!(
        env_steps.windows(2).all(|w| w[0] <= w[1]) && env_steps[0] > 0.0,
        "{env_steps:?}"
    );
    let received = (stats.inserted_steps + stats.recovered_steps) as f64;
    assert!(
        *env_steps.last().unwrap() <= received,
        "{env_steps:?} vs {received}"
    );
    assert!(last["episodes"].as_f64().is_some(), "{last}");
    assert!(replay.terminate(START).success(), "{}", replay.log_text());
}

/// Replay holds the actor's sequences from `first_sequence` through at least its last
/// acknowledged one, and none it never buffered.
fn assert_acknowledged_are_stored(
    replay: &str,
    tls: Option<&hrl_proto::tls::ClientTls>,
    id: u64,
    summary: &std::collections::BTreeMap<String, u64>,
) {
    let last =
        last_sequence_over(replay, tls, "train", id).expect("replay holds chunks of the actor");
    let first = summary["first_sequence"];
    let acknowledged_upto = (first + summary["acknowledged"]).saturating_sub(1);
    assert!(
        last >= acknowledged_upto && last < summary["next_sequence"],
        "actor {id}: replay's last sequence {last}, acknowledged up to {acknowledged_upto}: {summary:?}"
    );
}

/// Issue 15: actors with no configured id (the pods of a Kubernetes Deployment, which share
/// one config and the job's shared actor token) register with replay, which gives each its
/// own id (never two on one, as `cksum(pod name) + 1` could) and a token bound to it; their
/// chunks land under those ids and nothing is refused as another actor's. As on Kubernetes,
/// every gRPC call is behind TLS with a job CA: replay's front end and the learner's
/// WatchParams serve with its certificate, and the actors trust only that CA.
#[test]
fn actors_without_an_id_get_distinct_ones_from_replay_and_their_chunks_land_under_them() {
    // replay's ASSIGNED_ACTOR_IDS_FROM: the ids below are left to launchers that number
    // their actors.
    const ASSIGNED_FROM: u64 = 1 << 20;
    let tmp = tempfile::tempdir().unwrap();
    let run = Run::new(tmp.path(), "registered");
    let (server_tls, client_tls) =
        hrl_proto::tls::JobCertificates::generate(&["127.0.0.1".to_string()])
            .unwrap()
            .write(&tmp.path().join("tls"))
            .unwrap();
    let server_line = format!(
        "tls = {{ cert = {:?}, key = {:?} }}\n",
        server_tls.cert.display().to_string(),
        server_tls.key.display().to_string()
    );
    let client_line = format!(
        "tls = {{ ca = {:?} }}\n",
        client_tls.ca.display().to_string()
    );
    let edit = |path: &std::path::Path, edits: &[(&str, String)]| {
        let mut text = std::fs::read_to_string(path).unwrap();
        for (section, line) in edits {
            assert!(text.contains(section), "{section} in {}", path.display());
            text = text.replacen(section, &format!("{section}{line}"), 1);
        }
        std::fs::write(path, text).unwrap();
    };
    edit(&run.replay_config(), &[("[server]\n", server_line.clone())]);
    edit(&run.learner_config(6, ""), &[("[params]\n", server_line)]);
    let mut replay = Proc::spawn(
        "hrl-replay",
        "replay",
        &tmp.path().join("replay.toml"),
        tmp.path(),
    );
    let replay_address = replay.address("hrl-replay");
    let mut learner = Proc::spawn(
        "hrl-learner",
        "learner",
        &tmp.path().join("learner.toml"),
        tmp.path(),
    );
    let learner_address = learner.address("hrl-learner");
    let mut actors: Vec<Proc> = ["actor-a", "actor-b"]
        .into_iter()
        .map(|name| {
            let config = run.actor_config_named(name, 0, true, &learner_address);
            edit(
                &config,
                &[
                    ("[replay]\n", client_line.clone()),
                    ("[params]\n", client_line.clone()),
                ],
            );
            Proc::spawn("hrl-actor", name, &config, tmp.path())
        })
        .collect();
    for actor in &mut actors {
        actor.address("hrl-actor");
    }
    learner.wait_line("hrl-learner done at step", LONG);
    assert!(learner.wait(START).success());
    let summaries: Vec<_> = actors
        .iter_mut()
        .map(|actor| numbers(&local_stop(actor)))
        .collect();
    let ids: Vec<u64> = summaries.iter().map(|s| s["actor_id"]).collect();
    assert_ne!(ids[0], ids[1], "two actors on one id: {ids:?}");
    assert!(ids.iter().all(|&id| id >= ASSIGNED_FROM), "{ids:?}");
    for (id, summary) in ids.iter().zip(&summaries) {
        assert_eq!(summary["first_sequence"], 0, "a new actor: {summary:?}");
        assert!(summary["acknowledged"] > 0, "{summary:?}");
        assert_acknowledged_are_stored(&replay_address, Some(&client_tls), *id, summary);
    }
    let stats = table_stats_over(&replay_address, Some(&client_tls), "train");
    for reason in ["foreign_actor", "sequence", "malformed"] {
        assert_eq!(
            stats.rejected.get(reason).copied().unwrap_or(0),
            0,
            "{reason}: {stats:?}"
        );
    }
    assert!(replay.terminate(START).success(), "{}", replay.log_text());
}

/// Replay, then a learner that trains `max_updates` updates, each with its address.
fn replay_and_learner(
    run: &Run,
    dir: &std::path::Path,
    max_updates: u64,
) -> (Proc, String, Proc, String) {
    let mut replay = Proc::spawn("hrl-replay", "replay", &run.replay_config(), dir);
    let replay_address = replay.address("hrl-replay");
    let mut learner = Proc::spawn(
        "hrl-learner",
        "learner",
        &run.learner_config(max_updates, ""),
        dir,
    );
    let learner_address = learner.address("hrl-learner");
    (replay, replay_address, learner, learner_address)
}

/// SIGTERM an actor and return its summary line.
fn local_stop(actor: &mut Proc) -> String {
    actor.signal(libc::SIGTERM);
    let line = actor.wait_line("hrl-actor done:", START);
    assert!(actor.wait(START).success(), "{}", actor.log_text());
    line
}

/// `kill -9` replay mid-run and restart it: every acknowledged chunk is there afterwards and
/// the actors go on without duplicates. Then `kill -9` the learner and restart it: it resumes
/// from its newest checkpoint, at the step that checkpoint saved, and finishes the run.
#[test]
fn replay_and_learner_recover_from_kill_9() {
    let tmp = tempfile::tempdir().unwrap();
    let run = Run::new(tmp.path(), "kill_9");
    let max_updates = 24;
    let replay_config = run.replay_config();
    let mut replay = Proc::spawn("hrl-replay", "replay", &replay_config, tmp.path());
    let replay_address = replay.address("hrl-replay");
    // Checkpoints every 0.6 s, so that the learner kill finds one.
    let learner_config = run.learner_config(max_updates, "");
    let text = std::fs::read_to_string(&learner_config).unwrap().replace(
        "[params]",
        "[checkpoint]\nevery_minutes = 0.01\nkeep = 2\n\n[params]",
    );
    std::fs::write(&learner_config, text).unwrap();
    let mut learner = Proc::spawn("hrl-learner", "learner", &learner_config, tmp.path());
    let learner_address = learner.address("hrl-learner");
    let mut actors: Vec<Proc> = [(1, false), (2, true)]
        .into_iter()
        .map(|(id, remote)| {
            let config = run.actor_config(id, remote, &learner_address);
            Proc::spawn("hrl-actor", &format!("actor-{id}"), &config, tmp.path())
        })
        .collect();
    for actor in &mut actors {
        actor.address("hrl-actor");
    }

    eventually("the learner reaches update 5", LONG, || {
        run.learner_step() >= 5
    });
    let before = table_stats(&replay_address, "train");
    replay.kill9();
    let mut replay = Proc::spawn("hrl-replay", "replay-restarted", &replay_config, tmp.path());
    assert_eq!(replay.address("hrl-replay"), replay_address);
    let recovered = table_stats(&replay_address, "train");
    assert!(
        recovered.recovered_chunks >= before.chunks,
        "every chunk stored before the kill is read back from the log: {before:?} -> {recovered:?}"
    );

    let step_before = run.learner_step();
    eventually("the learner trains on the restarted replay", LONG, || {
        run.learner_step() >= step_before + 5
    });
    eventually("the learner has written a checkpoint", LONG, || {
        !run.checkpoint_steps().is_empty()
    });
    learner.kill9();
    let saved = *run.checkpoint_steps().last().unwrap();
    let version_at_kill: u64 = std::fs::read_to_string(tmp.path().join("learner/params.version"))
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    assert!(saved < max_updates);
    let mut learner = Proc::spawn(
        "hrl-learner",
        "learner-restarted",
        &learner_config,
        tmp.path(),
    );
    assert_eq!(learner.address("hrl-learner"), learner_address);
    let done = numbers(&format!(
        "step {}",
        learner.wait_line("hrl-learner done at step", LONG)
    ));
    assert!(learner.wait(START).success());
    assert_eq!(
        done["from"], saved,
        "resumed from the newest checkpoint: {done:?}"
    );
    assert_eq!(done["step"], max_updates);
    let log = learner.log_text();
    assert!(log.contains("resumed from checkpoint"), "{log}");

    let summaries: Vec<_> = actors.iter_mut().map(|a| numbers(&local_stop(a))).collect();
    let stats = table_stats(&replay_address, "train");
    let (mut acknowledged, mut buffered) = (0, 0);
    for (id, summary) in [(1, &summaries[0]), (2, &summaries[1])] {
        assert_eq!(summary["first_sequence"], 0);
        assert_acknowledged_are_stored(&replay_address, None, id, summary);
        assert!(
            summary["params_version"] > version_at_kill,
            "actor {id} took params from the restarted learner: {summary:?}"
        );
        acknowledged += summary["acknowledged"];
        buffered += summary["next_sequence"];
    }
    // Recovered + newly stored: every acknowledged sequence once, nothing never buffered.
    assert!(
        (acknowledged..=buffered).contains(&stats.chunks),
        "stored {} chunks; acknowledged {acknowledged}, buffered {buffered}: {stats:?} {summaries:?}",
        stats.chunks
    );
    assert!(replay.terminate(START).success(), "{}", replay.log_text());
}
