//! The fault suite's storage part (issue 15 item 7), run by `make fault-suite` as root:
//! replay's log on a disk that fills up, and on a disk whose fsync fails, with a real
//! `hrl-replay`, `hrl-learner` and an `hrl-actor` (shm) training on `walker_speed`.
//!
//! - **Disk full**: the log directory is a tmpfs of a few MiB. Once it is full, writes fail
//!   with ENOSPC: replay must keep running and answering, acknowledge nothing more, and the
//!   actor must keep its chunks; once the tmpfs is given more space, they are stored.
//! - **Failed fsync**: the log directory is an ext4 image on a loop device whose backing file
//!   lies on a small tmpfs. When that fills, the loop device's writes fail and fsync returns
//!   EIO (the kernel's own failure, nothing injected). Replay must exit (its log refuses
//!   appends after a failed fsync); after more space, `e2fsck` and a remount, as an operator
//!   would do, a restarted replay must open the log and hold every chunk it acknowledged.
//!
//! Each ends with the actor stopped: every chunk it sent acknowledged and stored exactly
//! once, no sequence number missing. Each prints a table (and with `HRL_FAULT_REPORT_DIR`,
//! writes `disk-full.md` / `fsync-failure.md`).

use std::path::Path;
use std::time::{Duration, Instant};

use hrl_e2e::host::{require_root, Mount};
use hrl_e2e::{eventually, last_field, last_sequence, numbers, table_stats, Proc, Run};

const LONG: Duration = Duration::from_secs(300);

fn progress(actor: &Proc, name: &str) -> u64 {
    last_field(&actor.log_text(), "progress", name).unwrap_or(0)
}

/// Replay, learner and one shm actor of `run`, with the log in `<dir>/replay-log`.
fn start(run: &Run, dir: &Path) -> (Proc, String, Proc, Proc) {
    let mut replay = Proc::spawn("hrl-replay", "replay", &run.replay_config(), dir);
    let address = replay.address("hrl-replay");
    let mut learner = Proc::spawn(
        "hrl-learner",
        "learner",
        &run.learner_config(1_000_000, ""),
        dir,
    );
    let learner_address = learner.address("hrl-learner");
    let config = run.actor_config(1, false, &learner_address);
    // The backlog of the fault drains at the rate limiter's pace (the learner's sampling):
    // give the final flush time.
    let text = std::fs::read_to_string(&config).unwrap();
    std::fs::write(
        &config,
        text.replace("flush_timeout_secs = 5.0", "flush_timeout_secs = 120.0"),
    )
    .unwrap();
    let mut actor = Proc::spawn("hrl-actor", "actor-1", &config, dir);
    actor.address("hrl-actor");
    (replay, address, learner, actor)
}

/// Stops the actor, the learner and replay; returns the actor's summary, replay's Stats and
/// last sequence of actor 1.
fn stop(
    mut actor: Proc,
    mut learner: Proc,
    mut replay: Proc,
    address: &str,
) -> (
    std::collections::BTreeMap<String, u64>,
    hrl_proto::v1::TableStats,
    Option<u64>,
) {
    actor.signal(libc::SIGTERM);
    let flushing = Instant::now();
    let mut summary = numbers(&actor.wait_line("hrl-actor done:", LONG));
    summary.insert("flush_ms".into(), flushing.elapsed().as_millis() as u64);
    assert!(actor.wait(LONG).success(), "{}", actor.log_text());
    learner.signal(libc::SIGTERM);
    assert!(learner.wait(LONG).success(), "{}", learner.log_text());
    let stats = table_stats(address, "train");
    let last = last_sequence(address, "train", 1);
    assert!(replay.terminate(LONG).success(), "{}", replay.log_text());
    (summary, stats, last)
}

/// The report's last row: what the actor sent, was told is stored, and what replay holds.
fn stop_row(summary: &std::collections::BTreeMap<String, u64>, stored: u64) -> String {
    let sent = summary["next_sequence"] - summary["first_sequence"];
    let acknowledged = summary["acknowledged"];
    format!(
        "| stop (SIGTERM, flush {:.1} s) | {sent} chunks sent, {acknowledged} acknowledged \
         ({} not), {stored} stored, {} acknowledged but not stored |",
        summary["flush_ms"] as f64 / 1e3,
        sent - acknowledged,
        acknowledged.saturating_sub(stored),
    )
}

/// Every chunk the actor sent is acknowledged and stored once, none missing.
fn assert_all_stored(
    summary: &std::collections::BTreeMap<String, u64>,
    stats: &hrl_proto::v1::TableStats,
    last: Option<u64>,
    text: &str,
) {
    let sent = summary["next_sequence"] - summary["first_sequence"];
    assert_eq!(summary["first_sequence"], 0, "{text}");
    assert_eq!(summary["acknowledged"], sent, "{text}");
    assert_eq!(last, summary["next_sequence"].checked_sub(1), "{text}");
    assert_eq!(stats.chunks, sent, "{text}");
}

/// Reopens the log with a fresh replay and checks it holds what the last one did.
fn reopen(run: &Run, dir: &Path, stats: &hrl_proto::v1::TableStats, last: Option<u64>) {
    let mut replay = Proc::spawn("hrl-replay", "replay-reopened", &run.replay_config(), dir);
    let address = replay.address("hrl-replay");
    let reopened = table_stats(&address, "train");
    assert_eq!(reopened.chunks, stats.chunks, "{}", replay.log_text());
    assert_eq!(last_sequence(&address, "train", 1), last);
    assert!(replay.terminate(LONG).success(), "{}", replay.log_text());
}

#[test]
#[ignore = "the fault suite (root, minutes): `make fault-suite`"]
fn replay_on_a_full_disk_holds_inserts_back_and_stores_them_once_there_is_space() {
    require_root("the disk-full test");
    let started = Instant::now();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let run = Run::new(dir, "disk_full");
    let disk = Mount::tmpfs(&dir.join("replay-log"), "4m");
    let (replay, address, learner, mut actor) = start(&run, dir);

    // Full: nothing more is acknowledged for 15 s, while replay keeps answering.
    eventually("the log's disk fills", LONG, || {
        replay.log_text().contains("No space left on device")
    });
    let used = disk.used_percent();
    let full_at = Instant::now();
    std::thread::sleep(Duration::from_secs(3));
    let acked_full = progress(&actor, "acknowledged");
    let stats_full = table_stats(&address, "train");
    std::thread::sleep(Duration::from_secs(15));
    let acked_later = progress(&actor, "acknowledged");
    let stats_later = table_stats(&address, "train");
    assert!(actor.is_running(), "{}", actor.log_text());
    let enospc = replay.log_text().matches("No space left on device").count()
        + actor.log_text().matches("No space left on device").count();

    disk.resize("256m");
    let resized = Instant::now();
    eventually("inserts are acknowledged again", LONG, || {
        progress(&actor, "acknowledged") > acked_later + 5
    });
    let back_after = resized.elapsed().as_secs_f64();
    let full_secs = resized.duration_since(full_at).as_secs_f64();
    let (summary, stats, last) = stop(actor, learner, replay, &address);
    let text = format!(
        "Disk full: replay's log on a 4 MiB tmpfs until it fills, then grown to 256 MiB in \
         place; replay, learner and one shm actor on walker_speed; {total:.0} s \
         (`make fault-suite`, test `storage_faults`).\n\n\
         | phase | what happened |\n|---|---|\n\
         | filling | {stored_full} chunks stored when the disk was full ({used} % used) |\n\
         | full ({full_secs:.0} s) | {held} chunks acknowledged in the last 15 s (table: \
         {stored_full} then {stored_later} chunks); replay kept running and answering; \
         {enospc} `No space left on device` lines logged |\n\
         | space again | acknowledged again after {back_after:.1} s |\n\
         {stop}\n\n\
         Rejected: {rejected:?}. A replay started on the log afterwards holds the same {stored} \
         chunks.\n",
        stop = stop_row(&summary, stats.chunks),
        total = started.elapsed().as_secs_f64(),
        stored_full = stats_full.chunks,
        stored_later = stats_later.chunks,
        held = acked_later - acked_full,
        stored = stats.chunks,
        rejected = stats.rejected,
    );
    hrl_e2e::report("disk-full", &text);
    assert_eq!(
        acked_later, acked_full,
        "acknowledged while the disk was full: {text}"
    );
    assert_eq!(stats_later.chunks, stats_full.chunks, "{text}");
    assert!(enospc > 0, "{text}");
    assert_all_stored(&summary, &stats, last, &text);
    reopen(&run, dir, &stats, last);
}

#[test]
#[ignore = "the fault suite (root, minutes): `make fault-suite`"]
fn replay_exits_on_a_failed_fsync_and_a_restart_holds_every_acknowledged_chunk() {
    require_root("the fsync failure test");
    let started = Instant::now();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let run = Run::new(dir, "fsync_failure");
    let backing = Mount::tmpfs(&dir.join("backing"), "6m");
    let disk = Mount::ext4_image(
        &dir.join("backing/disk.img"),
        "256M",
        &dir.join("replay-log"),
    );
    let (mut replay, address, learner, actor) = start(&run, dir);

    // The loop device's writes fail once the backing tmpfs is full: fsync returns EIO.
    let status = replay.wait(LONG);
    let failed_at = Instant::now();
    let replay_log = replay.log_text();
    assert!(
        !status.success(),
        "replay exited 0 after a failed fsync: {replay_log}"
    );
    let acknowledged_below = last_field(&actor.log_text(), "progress", "acknowledged_below");
    let why = replay_log
        .lines()
        .rev()
        .find(|l| l.contains("refuses inserts") || l.contains("Input/output error"))
        .unwrap_or("(no line)")
        .to_string();
    assert!(replay_log.contains("refuses inserts"), "{replay_log}");

    backing.resize("512m");
    let fsck = disk.fsck_and_remount();
    let mut replay = Proc::spawn("hrl-replay", "replay-restarted", &run.replay_config(), dir);
    assert_eq!(
        replay.address("hrl-replay"),
        address,
        "{}",
        replay.log_text()
    );
    let reopened = table_stats(&address, "train");
    let reopened_last = last_sequence(&address, "train", 1);
    // Every chunk acknowledged before the failure is there (the actor's last progress line
    // before replay exited is a lower bound of what it had been told).
    let held = reopened_last.map_or(0, |l| l + 1);
    let acked_before = acknowledged_below.unwrap_or(0);
    let back = Instant::now();
    let acked_at_restart = progress(&actor, "acknowledged");
    eventually("the actor's chunks are acknowledged again", LONG, || {
        progress(&actor, "acknowledged") > acked_at_restart + 5
    });
    let back_after = back.elapsed().as_secs_f64();
    let recovery = replay
        .log_text()
        .lines()
        .find(|l| l.contains("torn") || l.contains("recovered"))
        .unwrap_or("")
        .to_string();
    let (summary, stats, last) = stop(actor, learner, replay, &address);
    let text = format!(
        "Failed fsync: replay's log on ext4 in a 256 MiB image on a loop device whose backing \
         file lies on a 6 MiB tmpfs; when that fills, fsync returns EIO. Then the tmpfs is \
         grown, `e2fsck -fy` run and the image mounted again; {total:.0} s \
         (`make fault-suite`, test `storage_faults`).\n\n\
         | phase | what happened |\n|---|---|\n\
         | failure | replay exited ({status}) at {failed:.0} s: `{why}` |\n\
         | acknowledged before it | at least {acked_before} (the actor's last progress line) |\n\
         | e2fsck | {fsck} |\n\
         | restart | the log opened; it holds chunks 0..{held_last} ({chunks} chunks); \
         `{recovery}` |\n\
         | after | acknowledged again {back_after:.1} s after the restart |\n\
         {stop}\n\n\
         Rejected: {rejected:?}.\n",
        stop = stop_row(&summary, stats.chunks),
        total = started.elapsed().as_secs_f64(),
        failed = failed_at.duration_since(started).as_secs_f64(),
        why = why.trim(),
        fsck = fsck
            .lines()
            .rfind(|l| l.contains("files"))
            .unwrap_or("(no summary line)")
            .trim(),
        held_last = held.saturating_sub(1),
        chunks = reopened.chunks,
        rejected = stats.rejected,
        recovery = recovery.trim(),
    );
    hrl_e2e::report("fsync-failure", &text);
    assert!(held >= acked_before, "{text}");
    assert_eq!(reopened.chunks, held, "{text}");
    assert_all_stored(&summary, &stats, last, &text);
    reopen(&run, dir, &stats, last);
    drop(disk);
    drop(backing);
}
