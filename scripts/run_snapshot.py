"""Carry a long experiment run from one machine to the next.

usage:
  run_snapshot.py save [--replace] DATA_DIR SNAPSHOT_DIR
  run_snapshot.py restore SNAPSHOT_DIR DATA_DIR

A run of `hrl experiment run` is resumable while the orchestrator's data directory lives:
a rerun reuses its finished jobs and their checkpoints. A run of many hours on a machine
that may be replaced between sessions needs more: what it has finished must outlive the
machine. `save` copies, from a data directory (its orchestrator may be running):

- `orchestrator.sqlite`, through SQLite's online backup (a consistent copy even while the
  orchestrator writes): every job, event, metric row and evaluation row;
- of each SUCCEEDED Train job, its final checkpoint (the one later jobs start from),
  `learner/metrics.jsonl` and every `actor-*/episodes.jsonl`;
- `MANIFEST.json`: the data directory it came from, the files with their sizes and SHA-256.

`save` refuses a SNAPSHOT_DIR that is not empty; with `--replace` it writes the new snapshot
beside it and then puts it in its place, so that a snapshot taken again and again (and
committed each time) is never half written.

Replay logs and the intermediate checkpoints stay behind (hundreds of MB per job), so a job
that had not finished cannot go on from a snapshot. `restore` therefore writes a new data
directory (it refuses one that already holds a store) where every PENDING or RUNNING job of
the snapshot is FAILED with a `snapshot` event saying why; `hrl experiment run` then submits
those jobs again from the start and reuses everything that had finished. Work directories are
moved to the new data directory (the `work_dir` of every job is rewritten), so the copy need
not live at the old path. Every copied file is checked against its SHA-256.
"""

import glob
import hashlib
import json
import os
import shutil
import sqlite3
import sys
import time

STORE = "orchestrator.sqlite"
MANIFEST = "MANIFEST.json"
LOST = (
    "lost with its machine: the run snapshot keeps finished jobs only "
    "(scripts/run_snapshot.py), so this job runs again from the start"
)


class SnapshotError(Exception):
    pass


def sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def backup(source, target):
    """SQLite's online backup of `source` into a new file `target`."""
    src = sqlite3.connect(f"file:{source}?mode=ro", uri=True)
    try:
        dst = sqlite3.connect(target)
        try:
            src.backup(dst)
        finally:
            dst.close()
    finally:
        src.close()


def final_checkpoint(work_dir):
    """The newest `step-N.ckpt` of a job's learner (a SUCCEEDED Train job's last is its
    final one, written at `max_updates`)."""
    found = sorted(glob.glob(os.path.join(work_dir, "learner", "checkpoints", "step-*.ckpt")))
    return found[-1] if found else None


def save(data_dir, out):
    data_dir = os.path.realpath(data_dir)
    store = os.path.join(data_dir, STORE)
    if not os.path.isfile(store):
        raise SnapshotError(f"{data_dir} holds no {STORE}: not an orchestrator data directory")
    if os.path.exists(out) and os.listdir(out):
        raise SnapshotError(f"{out} exists and is not empty; give save a new directory")
    os.makedirs(out, exist_ok=True)
    backup(store, os.path.join(out, STORE))
    db = sqlite3.connect(os.path.join(out, STORE))
    try:
        jobs = db.execute("SELECT id, kind, state, work_dir FROM jobs ORDER BY id").fetchall()
    finally:
        db.close()
    files, kept = {}, []
    for job_id, kind, state, work_dir in jobs:
        if kind != "train" or state != "SUCCEEDED" or not work_dir:
            continue
        ckpt = final_checkpoint(work_dir)
        if ckpt is None:
            raise SnapshotError(f"job-{job_id} SUCCEEDED but {work_dir} has no checkpoint")
        wanted = [ckpt, os.path.join(work_dir, "learner", "metrics.jsonl")]
        wanted += sorted(glob.glob(os.path.join(work_dir, "actor-*", "episodes.jsonl")))
        for path in wanted:
            if not os.path.isfile(path):
                continue
            rel = os.path.relpath(path, data_dir)
            if rel.startswith(".."):
                raise SnapshotError(f"job-{job_id}'s {path} is outside {data_dir}")
            target = os.path.join(out, rel)
            os.makedirs(os.path.dirname(target), exist_ok=True)
            shutil.copyfile(path, target)
            files[rel] = {"bytes": os.path.getsize(target), "sha256": sha256(target)}
        kept.append(f"job-{job_id}")
    files[STORE] = {"bytes": os.path.getsize(os.path.join(out, STORE)),
                    "sha256": sha256(os.path.join(out, STORE))}
    manifest = {
        "data_dir": data_dir,
        "saved": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "jobs": {f"job-{i}": s for i, _, s, _ in jobs},
        "checkpoints_of": kept,
        "files": files,
    }
    with open(os.path.join(out, MANIFEST), "w") as f:
        json.dump(manifest, f, indent=1, sort_keys=True)
        f.write("\n")
    return manifest


def save_replacing(data_dir, out):
    """`save` into a sibling directory, then swap it in for `out` (which may not exist)."""
    out = out.rstrip("/")
    new, old = out + ".new", out + ".old"
    for leftover in (new, old):
        if os.path.exists(leftover):
            shutil.rmtree(leftover)
    manifest = save(data_dir, new)
    if os.path.exists(out):
        os.rename(out, old)
    os.rename(new, out)
    if os.path.exists(old):
        shutil.rmtree(old)
    return manifest


def restore(snapshot, data_dir):
    with open(os.path.join(snapshot, MANIFEST)) as f:
        manifest = json.load(f)
    for rel, want in manifest["files"].items():
        path = os.path.join(snapshot, rel)
        if not os.path.isfile(path):
            raise SnapshotError(f"the snapshot lacks {rel}")
        if sha256(path) != want["sha256"]:
            raise SnapshotError(f"{rel} does not match its SHA-256 in {MANIFEST}")
    os.makedirs(data_dir, exist_ok=True)
    data_dir = os.path.realpath(data_dir)
    if os.path.exists(os.path.join(data_dir, STORE)):
        raise SnapshotError(
            f"{data_dir} already holds a {STORE}; restore writes a new data directory"
        )
    staging = os.path.join(data_dir, STORE + ".restoring")
    shutil.copyfile(os.path.join(snapshot, STORE), staging)
    db = sqlite3.connect(staging)
    try:
        old = manifest["data_dir"].rstrip("/")
        now = int(time.time() * 1000)
        with db:
            if old != data_dir:
                db.execute(
                    "UPDATE jobs SET work_dir = ?2 || substr(work_dir, length(?1) + 1) "
                    "WHERE substr(work_dir, 1, length(?1)) = ?1",
                    (old, data_dir),
                )
            lost = db.execute(
                "SELECT id FROM jobs WHERE state IN ('PENDING', 'RUNNING')"
            ).fetchall()
            for (job_id,) in lost:
                db.execute(
                    "UPDATE jobs SET state = 'FAILED', reason = ?2, finished_ms = ?3 WHERE id = ?1",
                    (job_id, LOST, now),
                )
                db.execute(
                    "INSERT INTO events (job_id, time_ms, kind, message) VALUES (?1, ?2, ?3, ?4)",
                    (job_id, now, "snapshot", LOST),
                )
                db.execute("UPDATE processes SET running = 0 WHERE job_id = ?1", (job_id,))
    finally:
        db.close()
    for rel in manifest["files"]:
        if rel == STORE:
            continue
        target = os.path.join(data_dir, rel)
        os.makedirs(os.path.dirname(target), exist_ok=True)
        shutil.copyfile(os.path.join(snapshot, rel), target)
    os.replace(staging, os.path.join(data_dir, STORE))
    return [f"job-{i}" for (i,) in lost]


def main(argv):
    replace = argv[1:3] == ["save", "--replace"]
    if replace:
        argv = argv[:2] + argv[3:]
    if len(argv) != 4 or argv[1] not in ("save", "restore"):
        print(__doc__.split("\n\n")[1], file=sys.stderr)
        return 2
    try:
        if argv[1] == "save":
            m = (save_replacing if replace else save)(argv[2], argv[3])
            size = sum(f["bytes"] for f in m["files"].values())
            print(
                f"saved {len(m['jobs'])} jobs ({', '.join(f'{j} {s}' for j, s in m['jobs'].items())}); "
                f"checkpoints of {', '.join(m['checkpoints_of']) or 'none'}; {size / 1e6:.1f} MB"
            )
        else:
            lost = restore(argv[2], argv[3])
            print(
                f"restored into {os.path.realpath(argv[3])}; "
                f"FAILED as lost (they run again): {', '.join(lost) or 'none'}"
            )
    except (SnapshotError, OSError, sqlite3.Error) as e:
        print(f"run_snapshot: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
