//! The fault suite's network part (issue 15 item 7), run by `make fault-suite` as root: an
//! actor on a second network host (a network namespace joined by a veth pair) sends its
//! chunks to replay and takes its params from the learner over gRPC, through a slow link whose
//! short queue drops what overflows it (`tc tbf`: this kernel has no `netem`); then the link is
//! cut (a `tbf` that passes next to nothing: every packet dropped) for longer than the
//! clients' keepalive, the learner is restarted while it is cut, and the link comes back.
//!
//! Asserts: the actor reconnects to both (chunks acknowledged again, a params version newer
//! than any from before the cut), and when it stops every chunk it sent is acknowledged and
//! stored exactly once with no sequence number missing (lost = 0). Prints a table (and with
//! `HRL_FAULT_REPORT_DIR`, writes `network.md`).

use std::time::{Duration, Instant};

use hrl_e2e::host::{require_root, Netns};
use hrl_e2e::{eventually, last_field, last_sequence, numbers, table_stats, Proc, Run};

const LONG: Duration = Duration::from_secs(300);
/// 8 Mbit/s with a 30 ms queue: about what the actor sends, so bursts are dropped.
const LOSSY: &str = "tbf rate 8mbit burst 16kbit latency 30ms";
/// One byte a second and a queue of one packet: every packet dropped, silently.
const CUT_QDISC: &str = "tbf rate 8bit burst 1600 limit 1600";
const CUT: Duration = Duration::from_secs(40);

/// Rewrites `127.0.0.1:` to `<address>:` in a config file: the servers bind the veth end.
fn rebind(config: &std::path::Path, address: &str) {
    let text = std::fs::read_to_string(config).unwrap();
    std::fs::write(config, text.replace("127.0.0.1:", &format!("{address}:"))).unwrap();
}

fn progress(actor: &Proc, name: &str) -> u64 {
    last_field(&actor.log_text(), "progress", name).unwrap_or(0)
}

#[test]
#[ignore = "the fault suite (root, minutes): `make fault-suite`"]
fn an_actor_on_another_host_cut_off_and_reconnected_loses_nothing() {
    require_root("the network fault test");
    let started = Instant::now();
    let netns = Netns::create();
    netns.shape(LOSSY);
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let run = Run::new(dir, "network_faults");
    let replay_config = run.replay_config();
    rebind(&replay_config, &netns.host_address);
    let mut replay = Proc::spawn("hrl-replay", "replay", &replay_config, dir);
    let replay_address = replay.address("hrl-replay");
    assert!(
        replay_address.starts_with(&netns.host_address),
        "{replay_address}"
    );
    let learner_config = run.learner_config(1_000_000, "");
    rebind(&learner_config, &netns.host_address);
    let mut learner = Proc::spawn("hrl-learner", "learner", &learner_config, dir);
    let learner_address = learner.address("hrl-learner");
    let actor_config = run.actor_config(1, true, &learner_address);
    rebind(&actor_config, &netns.host_address);
    // The backlog of the cut drains at the slow link's pace: give the final flush time.
    let text = std::fs::read_to_string(&actor_config).unwrap();
    std::fs::write(
        &actor_config,
        text.replace("flush_timeout_secs = 5.0", "flush_timeout_secs = 120.0"),
    )
    .unwrap();
    let mut actor = Proc::spawn_under(&netns.wrapper(), "hrl-actor", "actor-1", &actor_config, dir);
    actor.address("hrl-actor");

    // Lossy but connected: chunks are acknowledged and params arrive.
    eventually("the actor's chunks are acknowledged", LONG, || {
        progress(&actor, "acknowledged") >= 5 && progress(&actor, "params_version") >= 1
    });
    let lossy_from = (Instant::now(), progress(&actor, "acknowledged"));
    std::thread::sleep(Duration::from_secs(20));
    let lossy_acked = progress(&actor, "acknowledged") - lossy_from.1;
    let lossy_secs = lossy_from.0.elapsed().as_secs_f64();

    // Cut for longer than the keepalive timeouts; restart the learner meanwhile, so that the
    // actor's params stream must find a new learner behind a new connection.
    let version_before_cut = progress(&actor, "params_version");
    let dropped_lossy = netns.dropped();
    netns.shape(CUT_QDISC);
    let cut_at = Instant::now();
    let acked_at_cut = progress(&actor, "acknowledged");
    std::thread::sleep(Duration::from_secs(5));
    learner.signal(libc::SIGTERM);
    learner.wait_line("hrl-learner done at step", LONG);
    assert!(learner.wait(LONG).success(), "{}", learner.log_text());
    let mut learner = Proc::spawn("hrl-learner", "learner-2", &learner_config, dir);
    assert_eq!(learner.address("hrl-learner"), learner_address);
    std::thread::sleep(CUT.saturating_sub(cut_at.elapsed()));
    // A chunk answered in the cut's first moments (sent just before) is not a leak.
    let acked_in_cut = progress(&actor, "acknowledged").saturating_sub(acked_at_cut);
    // `tbf` replaced by `tbf` keeps counting: each phase's drops are differences.
    let dropped_cut = netns.dropped().saturating_sub(dropped_lossy);

    netns.shape(LOSSY);
    let restored = Instant::now();
    let acked_at_restore = progress(&actor, "acknowledged");
    let mut chunks_back = None;
    let mut params_back = None;
    eventually(
        "the actor reconnects to replay and the new learner",
        LONG,
        || {
            if chunks_back.is_none() && progress(&actor, "acknowledged") > acked_at_restore {
                chunks_back = Some(restored.elapsed().as_secs_f64());
            }
            if params_back.is_none() && progress(&actor, "params_version") > version_before_cut {
                params_back = Some(restored.elapsed().as_secs_f64());
            }
            chunks_back.is_some() && params_back.is_some()
        },
    );
    std::thread::sleep(Duration::from_secs(10));
    let dropped_after = netns.dropped().saturating_sub(dropped_lossy + dropped_cut);

    actor.signal(libc::SIGTERM);
    let flushing = Instant::now();
    let summary = numbers(&actor.wait_line("hrl-actor done:", LONG));
    let flush_secs = flushing.elapsed().as_secs_f64();
    assert!(actor.wait(LONG).success(), "{}", actor.log_text());
    learner.signal(libc::SIGTERM);
    assert!(learner.wait(LONG).success(), "{}", learner.log_text());
    let stats = table_stats(&replay_address, "train");
    let last = last_sequence(&replay_address, "train", 1);
    assert!(replay.terminate(LONG).success(), "{}", replay.log_text());

    let (first, next) = (summary["first_sequence"], summary["next_sequence"]);
    let sent = next - first;
    let stored_below = last.map_or(0, |l| l + 1);
    let holes = stored_below.saturating_sub(stats.chunks);
    // Acknowledged chunks (all below `first + acknowledged` once the flush is done) missing.
    let lost = summary["acknowledged"].saturating_sub(stats.chunks);
    let unacknowledged = sent - summary["acknowledged"];
    let text = format!(
        "Network faults: one actor in a network namespace (veth pair), chunks and params over \
         gRPC. Both ends shaped with `tc qdisc ... {LOSSY}` (this kernel has no `netem`: a slow \
         link whose short queue drops bursts), then cut for {cut:.0} s (`{CUT_QDISC}`: every \
         packet dropped) with the learner restarted during the cut, then shaped as before; \
         {total:.0} s in all (`make fault-suite`, test `network_faults`).\n\n\
         | phase | what happened | packets dropped |\n|---|---|---|\n\
         | slow, lossy link | {lossy_acked} chunks acknowledged in {lossy_secs:.0} s | \
         {dropped_lossy} |\n\
         | cut | {acked_in_cut} acknowledged after the cut began (sent just before it); \
         learner restarted | {dropped_cut} |\n\
         | link back | chunks acknowledged again after {chunks:.1} s, a params version newer \
         than before the cut after {params:.1} s | {dropped_after} |\n\
         | stop (SIGTERM, flush {flush_secs:.1} s) | {sent} chunks sent, {acknowledged} \
         acknowledged ({unacknowledged} not), {stored} stored, {holes} sequence numbers \
         missing, {lost} acknowledged but not stored | |\n\n\
         Rejected: {rejected:?}.\n",
        cut = CUT.as_secs_f64(),
        total = started.elapsed().as_secs_f64(),
        chunks = chunks_back.unwrap(),
        params = params_back.unwrap(),
        acknowledged = summary["acknowledged"],
        stored = stats.chunks,
        rejected = stats.rejected,
    );
    hrl_e2e::report("network", &text);

    assert_eq!(first, 0, "{text}");
    assert_eq!(summary["acknowledged"], sent, "{text}");
    assert_eq!(last, next.checked_sub(1), "{text}");
    assert_eq!(stats.chunks, sent, "{text}");
    assert_eq!((holes, lost), (0, 0), "{text}");
    assert!(summary["params_version"] > version_before_cut, "{text}");
}
