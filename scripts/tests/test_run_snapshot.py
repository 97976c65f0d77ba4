"""scripts/run_snapshot.py: what a snapshot keeps, and what a restore makes of it."""

import json
import os
import sqlite3
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
import run_snapshot  # noqa: E402

# The columns of the orchestrator's store (orchestrator/src/store.rs) that the script reads
# or writes; the rest of a row travels untouched in the SQLite backup.
SCHEMA = """
CREATE TABLE jobs (id INTEGER PRIMARY KEY AUTOINCREMENT, kind TEXT NOT NULL,
  spec BLOB NOT NULL, state TEXT NOT NULL, reason TEXT NOT NULL DEFAULT '',
  created_ms INTEGER NOT NULL, started_ms INTEGER NOT NULL DEFAULT 0,
  finished_ms INTEGER NOT NULL DEFAULT 0, work_dir TEXT NOT NULL DEFAULT '');
CREATE TABLE events (id INTEGER PRIMARY KEY AUTOINCREMENT, job_id INTEGER NOT NULL,
  time_ms INTEGER NOT NULL, kind TEXT NOT NULL, message TEXT NOT NULL);
CREATE TABLE metrics (id INTEGER PRIMARY KEY AUTOINCREMENT, job_id INTEGER NOT NULL,
  source TEXT NOT NULL, step INTEGER NOT NULL, time_ms INTEGER NOT NULL,
  metric_values TEXT NOT NULL);
CREATE TABLE processes (job_id INTEGER NOT NULL, name TEXT NOT NULL, pid INTEGER NOT NULL,
  restarts INTEGER NOT NULL, running INTEGER NOT NULL, PRIMARY KEY (job_id, name));
"""


def write(path, data):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "wb") as f:
        f.write(data)


@pytest.fixture
def data_dir(tmp_path):
    """job-1: a SUCCEEDED Train job with two checkpoints, metrics, episodes and a replay log;
    job-2: a RUNNING Train job; job-3: a SUCCEEDED FineTune job."""
    d = tmp_path / "data"
    jobs = d / "jobs"
    d.mkdir()
    db = sqlite3.connect(d / "orchestrator.sqlite")
    db.executescript("PRAGMA journal_mode=WAL;" + SCHEMA)
    for i, (kind, state) in enumerate(
        [("train", "SUCCEEDED"), ("train", "RUNNING"), ("finetune", "SUCCEEDED")], start=1
    ):
        db.execute(
            "INSERT INTO jobs (kind, spec, state, created_ms, work_dir) VALUES (?, ?, ?, ?, ?)",
            (kind, b"\x0a\x02spec", state, 1000 + i, str(jobs / f"job-{i}")),
        )
        db.execute(
            "INSERT INTO metrics (job_id, source, step, time_ms, metric_values) "
            "VALUES (?, 'learner', 10, 5, '{\"loss\": 1.5}')",
            (i,),
        )
    db.execute("INSERT INTO processes VALUES (2, 'learner', 4242, 0, 1)")
    db.commit()
    for i in (1, 2, 3):
        w = jobs / f"job-{i}"
        write(str(w / "learner/checkpoints/step-0000000100.ckpt"), b"early %d" % i)
        write(str(w / "learner/metrics.jsonl"), b'{"step": 10}\n')
        write(str(w / "actor-0/episodes.jsonl"), b'{"return": -1.0}\n')
        write(str(w / "replay/log-000.bin"), os.urandom(4096))
    write(str(jobs / "job-1/learner/checkpoints/step-0000000200.ckpt"), b"final checkpoint")
    write(str(jobs / "job-1/actor-1/episodes.jsonl"), b'{"return": -2.0}\n')
    yield d
    db.close()


def test_save_keeps_the_store_and_the_final_checkpoint_of_finished_train_jobs_only(
    data_dir, tmp_path
):
    out = tmp_path / "snap"
    m = run_snapshot.save(str(data_dir), str(out))
    assert m["jobs"] == {"job-1": "SUCCEEDED", "job-2": "RUNNING", "job-3": "SUCCEEDED"}
    assert m["checkpoints_of"] == ["job-1"]
    assert sorted(m["files"]) == [
        "jobs/job-1/actor-0/episodes.jsonl",
        "jobs/job-1/actor-1/episodes.jsonl",
        "jobs/job-1/learner/checkpoints/step-0000000200.ckpt",
        "jobs/job-1/learner/metrics.jsonl",
        "orchestrator.sqlite",
    ]
    assert (out / "jobs/job-1/learner/checkpoints/step-0000000200.ckpt").read_bytes() == (
        b"final checkpoint"
    )
    assert json.loads((out / "MANIFEST.json").read_text())["data_dir"] == str(data_dir)
    # The backup holds the rows the WAL had not yet checkpointed into the main file.
    copy = sqlite3.connect(out / "orchestrator.sqlite")
    assert copy.execute("SELECT COUNT(*) FROM metrics").fetchone() == (3,)
    with pytest.raises(run_snapshot.SnapshotError, match="not empty"):
        run_snapshot.save(str(data_dir), str(out))


def test_restore_moves_the_work_dirs_and_fails_the_unfinished_jobs_with_an_event(
    data_dir, tmp_path
):
    run_snapshot.save(str(data_dir), str(tmp_path / "snap"))
    new = tmp_path / "elsewhere" / "data"
    assert run_snapshot.restore(str(tmp_path / "snap"), str(new)) == ["job-2"]
    db = sqlite3.connect(new / "orchestrator.sqlite")
    rows = db.execute("SELECT id, state, reason, work_dir FROM jobs ORDER BY id").fetchall()
    assert [(i, s) for i, s, _, _ in rows] == [(1, "SUCCEEDED"), (2, "FAILED"), (3, "SUCCEEDED")]
    assert rows[0][2] == "" and "lost with its machine" in rows[1][2]
    assert [w for _, _, _, w in rows] == [str(new / "jobs" / f"job-{i}") for i in (1, 2, 3)]
    assert db.execute("SELECT job_id, kind FROM events").fetchall() == [(2, "snapshot")]
    assert db.execute("SELECT running FROM processes").fetchall() == [(0,)]
    assert db.execute("SELECT COUNT(*) FROM metrics").fetchone() == (3,)
    ckpt = new / "jobs/job-1/learner/checkpoints/step-0000000200.ckpt"
    assert ckpt.read_bytes() == b"final checkpoint"
    assert not (new / "jobs/job-1/replay").exists()
    assert not (new / "jobs/job-2").exists()


def test_restore_refuses_a_data_dir_with_a_store_and_a_damaged_snapshot_and_writes_nothing(
    data_dir, tmp_path
):
    snap = tmp_path / "snap"
    run_snapshot.save(str(data_dir), str(snap))
    before = (data_dir / "orchestrator.sqlite").read_bytes()
    with pytest.raises(run_snapshot.SnapshotError, match="already holds"):
        run_snapshot.restore(str(snap), str(data_dir))
    assert (data_dir / "orchestrator.sqlite").read_bytes() == before
    assert not (data_dir / "orchestrator.sqlite.restoring").exists()

    (snap / "jobs/job-1/learner/checkpoints/step-0000000200.ckpt").write_bytes(b"bit rot")
    target = tmp_path / "new"
    with pytest.raises(run_snapshot.SnapshotError, match="SHA-256"):
        run_snapshot.restore(str(snap), str(target))
    assert not target.exists()


def test_save_of_a_directory_without_a_store_is_a_clear_error(tmp_path):
    with pytest.raises(run_snapshot.SnapshotError, match="not an orchestrator data directory"):
        run_snapshot.save(str(tmp_path), str(tmp_path / "snap"))
    assert run_snapshot.main(["run_snapshot.py", "save", str(tmp_path), str(tmp_path / "s")]) == 1
    assert run_snapshot.main(["run_snapshot.py", "copy"]) == 2


def test_save_replace_swaps_in_a_new_snapshot_for_the_old_one(data_dir, tmp_path):
    snap = tmp_path / "snap"
    assert run_snapshot.main(["run_snapshot.py", "save", "--replace", str(data_dir), str(snap)]) == 0
    first = json.loads((snap / "MANIFEST.json").read_text())
    assert first["jobs"]["job-2"] == "RUNNING"
    db = sqlite3.connect(data_dir / "orchestrator.sqlite")
    db.execute("UPDATE jobs SET state = 'SUCCEEDED' WHERE id = 2")
    db.commit()
    db.close()
    assert run_snapshot.main(["run_snapshot.py", "save", "--replace", str(data_dir), str(snap)]) == 0
    second = json.loads((snap / "MANIFEST.json").read_text())
    assert second["jobs"]["job-2"] == "SUCCEEDED"
    assert second["checkpoints_of"] == ["job-1", "job-2"]
    assert (snap / "jobs/job-2/learner/checkpoints/step-0000000100.ckpt").read_bytes() == b"early 2"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data", "snap"]
