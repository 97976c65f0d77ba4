"""scripts/openloop_table.py: what it averages, its windows and its errors."""

import json
import os
import sys

import pytest

HERE = os.path.dirname(__file__)
sys.path.insert(0, os.path.join(HERE, ".."))
import openloop_table as ol  # noqa: E402


def job(tmp_path, name, rows):
    learner = tmp_path / name / "learner"
    learner.mkdir(parents=True)
    with open(learner / "metrics.jsonl", "w") as f:
        for row in rows:
            f.write(json.dumps(row) + "\n")
    return str(tmp_path / name)


def row(step, change, mae, persist):
    return {
        "step": step,
        "openloop_change_corr": change,
        "openloop_reward_corr": 0.5,
        "openloop_reward_mae": mae,
        "persist_reward_mae": persist,
    }


def test_summary_averages_the_records_and_divides_by_persistence(tmp_path):
    d = job(
        tmp_path,
        "a",
        [{"step": 5, "model_loss": 1.0}, row(10, 0.2, 1.0, 2.0), row(20, 0.4, 3.0, 2.0)],
    )
    rows = ol.records(d)
    assert len(rows) == 2  # the record without openloop_* keys is skipped
    s = ol.summary(rows)
    assert s["openloop_change_corr"] == pytest.approx(0.3)
    assert s["openloop_change_corr_sd"] == pytest.approx(0.1414, abs=1e-3)
    assert s["mae_ratio"] == pytest.approx(1.0)
    assert ol.summary([]) is None
    assert len(ol.records(d, from_step=15)) == 1


def test_windows_split_by_update(tmp_path):
    d = job(tmp_path, "a", [row(s, s / 100, 1.0, 4.0) for s in (10, 20, 30, 40)])
    text = ol.table([("a", d)], window=20)
    lines = text.splitlines()[2:]
    assert [line.split("|")[2].strip() for line in lines] == ["0-20", "20-40"]
    assert "0.15 ± 0.07" in lines[0] and "| 0.25 |" in lines[0]
    empty = job(tmp_path, "b", [{"step": 10}])
    assert "| b | - | 0 |" in ol.table([("b", empty)])


def test_bad_arguments_exit_with_a_message(tmp_path):
    with pytest.raises(SystemExit, match="no learner/metrics.jsonl"):
        ol.main([f"x={tmp_path}"])
    with pytest.raises(SystemExit, match="must be positive"):
        ol.main(["--window", "0", f"x={tmp_path}"])
    with pytest.raises(SystemExit, match="expected NAME=JOB_DIR"):
        ol.main(["nonsense"])
