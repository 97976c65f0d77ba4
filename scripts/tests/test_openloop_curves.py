"""scripts/openloop_curves.py: windows from each job's first record, means over seeds, files."""

import os
import sys

import pytest

HERE = os.path.dirname(__file__)
sys.path.insert(0, os.path.join(HERE, ".."))
import openloop_curves as oc  # noqa: E402

sys.path.insert(0, HERE)
from test_openloop_table import job, row  # noqa: E402  (the same job directories)


def test_windows_count_from_the_first_record_and_average_over_seeds(tmp_path):
    # A fine-tune from step 1 and a job from step 0: both windows line up.
    a = job(tmp_path, "a", [row(11, 0.2, 1.0, 2.0), row(21, 0.4, 3.0, 2.0), row(31, 0.6, 1.0, 1.0)])
    b = job(tmp_path, "b", [row(10, 0.4, 2.0, 2.0), row(20, 0.6, 2.0, 2.0), row(30, 0.8, 3.0, 1.0)])
    c = job(tmp_path, "c", [row(10, -0.1, 4.0, 2.0)])
    data = oc.curves([("x/s0", a), ("x/s1", b), ("y/s0", c)], window=20)
    assert list(data) == ["x", "y"]
    first, second = data["x"]
    # Window 1 (updates 0-20 since the first record): a's first two, b's first two.
    assert first[0] == 20 and first[1] == 2
    assert first[2][0] == pytest.approx((0.3 + 0.5) / 2)
    assert first[3][0] == pytest.approx((1.0 + 1.0) / 2)  # a: 2/2, b: 2/2
    assert second[2] == pytest.approx((0.7, 0.1414), abs=1e-3)
    assert second[3][0] == pytest.approx((1.0 + 3.0) / 2)
    assert data["y"] == [(20, 1, (-0.1, 0.0), (2.0, 0.0))]


def test_a_window_missing_in_one_seed_is_left_out(tmp_path):
    a = job(tmp_path, "a", [row(10, 0.2, 1.0, 2.0), row(50, 0.4, 1.0, 2.0)])
    b = job(tmp_path, "b", [row(10, 0.4, 1.0, 2.0)])
    data = oc.curves([("x/s0", a), ("x/s1", b)], window=20)
    assert [p[0] for p in data["x"]] == [20]


def test_main_writes_the_table_and_the_plot_and_refuses_bad_input(tmp_path):
    a = job(tmp_path, "a", [row(s, s / 100, 1.0, 2.0) for s in (10, 20, 30, 40)])
    b = job(tmp_path, "b", [row(s, s / 50, 3.0, 2.0) for s in (10, 20, 30, 40)])
    out = str(tmp_path / "curves")
    oc.main(["--window", "20", "--out", out, f"x/s0={a}", f"x/s1={b}"])
    text = open(out + ".md").read()
    assert "| x | 0-20 | 2 | 0.23 ± 0.11 | 1.00 ± 0.71 |" in text
    from PIL import Image

    assert Image.open(out + ".png").size[0] == 900
    for argv, words in [
        (["--window", "0", f"x={a}"], "positive"),
        (["--window", "w", f"x={a}"], "whole number"),
        ([f"x={tmp_path / 'none'}"], "no learner/metrics.jsonl"),
        (["x"], "expected GROUP/NAME=JOB_DIR"),
    ]:
        with pytest.raises(SystemExit) as e:
            oc.main(argv)
        assert words in str(e.value)
    empty = job(tmp_path, "e", [{"step": 3, "model_loss": 1.0}])
    with pytest.raises(SystemExit) as e:
        oc.main(["--out", out, f"z/s0={empty}"])
    assert "every job of: z" in str(e.value)


def test_the_legend_wraps_to_a_new_row_where_an_entry_would_pass_the_edge():
    # Entries 100 wide (34 + 66) with a gap of 24, between x = 80 and 400: three fit in a
    # row (80, 204, 328 would end at 428 > 400, so the third starts row 1).
    places = oc.legend_rows(["a", "b", "c", "d"], lambda t: 66, 80, 400)
    assert places == [(0, 80), (0, 204), (1, 80), (1, 204)]
    # One entry wider than the row still gets a place of its own, never an empty row.
    assert oc.legend_rows(["wide", "x"], lambda t: 1000 if t == "wide" else 10, 80, 400) == [
        (0, 80), (1, 80)]
