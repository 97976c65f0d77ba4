"""scripts/director_goal_probe.py: the true reward it recomputes, and what it tabulates."""

import json
import math
import os
import sys

import pytest

HERE = os.path.dirname(__file__)
sys.path.insert(0, os.path.join(HERE, ".."))
sys.path.insert(0, os.path.join(HERE, "..", "..", "envs"))
import director_goal_probe as probe  # noqa: E402
from hrl_envs import specs  # noqa: E402


def test_constants_are_the_tasks():
    assert probe.TARGET_EPSILON == specs.TARGET_EPSILON
    assert probe.TOUCH_BONUS == specs.NAV_TOUCH_BONUS


def test_a_touch_respawns_the_target_and_pays_the_bonus():
    targets = [(0.0, 0.0), (5.0, 0.0)]
    path = [(2.0, 0.0), (1.0, 0.0), (0.5, 0.0), (3.0, 0.0)]
    ks, touched = probe.target_per_step(path, targets)
    assert ks == [0, 0, 1, 1]
    assert touched == [False, False, True, False]
    rewards = probe.training_rewards(path, targets, ks, touched)
    # Each env step: minus the distance to the target it moved toward (the old one on the
    # touching step), plus the bonus on a touch.
    assert rewards == pytest.approx([0.0, -1.0, -0.5 + 50.0, -2.0])


def write_run(tmp_path, path, targets, repeat, values):
    d = tmp_path / "run"
    d.mkdir()
    row = {"task": "point_box5_touch", "mode": "eval", "params": {}, "episode": 0,
           "metrics": {"length": (len(path) - 1) // repeat},
           "top_down": {"path": path, "targets": targets, "walls": []}}
    (d / "evaluation.jsonl").write_text(json.dumps(row) + "\n")
    lines = [json.dumps({"entry": 0, "episode": 0, "step": s, "values": v})
             for s, v in enumerate(values)]
    (d / "diagnostics.jsonl").write_text("\n".join(lines) + "\n")
    return d


def test_summary_of_a_hand_made_run(tmp_path):
    # Action repeat 2: agent step s covers env steps 2s-1 and 2s. The agent walks from
    # x = 4 toward a target at the origin, one metre per env step.
    path = [(4.0 - i, 0.0) for i in range(5)]  # x = 4, 3, 2, 1, 0; touch at x = 0
    targets = [(0.0, 0.0), (3.0, 4.0)]
    true = [0.0, -3.0 - 2.0, -1.0 + 0.0 + 50.0]  # agent steps 1 and 2
    values = []
    for s in range(3):
        v = {"reward_now": 2.0 * true[s] + 1.0, "decided": 1.0 if s % 2 == 0 else 0.0,
             "reward_goal": 0.5, "cosine_goal": 0.25 * s, "uniform_reward_mean": -1.0,
             "uniform_reward_max": 2.0, "manager_reward_mean": 0.0, "manager_reward_max": 1.0,
             "greedy_reward": 0.0, "logp_reward_corr": 0.3, "manager_entropy": 0.6}
        values.append(v)
    run = probe.load_run(write_run(tmp_path, path, targets, 2, values))
    assert run[0]["reward"] == pytest.approx(true)
    assert run[0]["touch"] == [False, False, True]
    # Distance to the target in view at agent steps 0, 1, 2 (after the touch: the next one).
    assert run[0]["dist"] == pytest.approx([4.0, 2.0, 5.0])
    s = probe.summarise(run)
    assert s["probe r"] == pytest.approx(1.0)  # a linear function of the truth
    assert s["touches"] == 1 and s["decisions"] == 2
    assert s["goal - now"] == pytest.approx(((0.5 - 1.0) + (0.5 - (2.0 * 49.0 + 1.0))) / 2)
    assert s["uniform max - goal"] == pytest.approx(1.5)
    assert s["manager - uniform"] == pytest.approx(1.0)
    # Decisions at agent steps 0 and 2: the distance went from 4 to 5 (a new target), and
    # the worker's reward the step before the second decision was 0.25.
    assert s["approach (m)"] == pytest.approx(1.0)
    assert s["cos end"] == pytest.approx(0.25)
    assert math.isnan(s["probe r, no touch"])  # one non-touch step: no spread


def test_a_run_without_diagnostics_is_a_clear_error(tmp_path):
    d = write_run(tmp_path, [(0.0, 0.0), (1.0, 0.0)], [(5.0, 5.0)], 1, [])
    (d / "diagnostics.jsonl").write_text("")
    with pytest.raises(SystemExit, match="empty"):
        probe.load_run(d)


def test_the_latent_probe_finds_a_distance_the_latent_holds(tmp_path):
    import random

    rng = random.Random(0)
    d = tmp_path / "runs"
    d.mkdir()
    evaluation, diagnostics = [], []
    for episode in range(6):
        # A random walk toward and away from a fixed target; the latent's first number is
        # the distance, the others noise; the head predicts a constant.
        target = [(rng.uniform(-3, 3), rng.uniform(-3, 3)), (9.0, 9.0)]
        # Steps of at most 0.05 m from 3 m away: never within the touch radius.
        x, y = target[0][0] + 3.0, target[0][1]
        path = [(x, y)]
        for _ in range(60):
            x += rng.uniform(-0.05, 0.05)
            y += rng.uniform(-0.05, 0.05)
            path.append((x, y))
        evaluation.append({"task": "point_box5_touch", "mode": "train", "params": {},
                           "episode": episode, "metrics": {"length": 60},
                           "top_down": {"path": path, "targets": target, "walls": []}})
        for s, (px, py) in enumerate(path):
            dist = math.hypot(px - target[0][0], py - target[0][1])
            feat = [dist] + [rng.gauss(0, 1) for _ in range(5)]
            diagnostics.append({"entry": 0, "episode": episode, "step": s,
                                "values": {"reward_now": -2.0}, "feat": feat})
    (d / "evaluation.jsonl").write_text("\n".join(json.dumps(r) for r in evaluation) + "\n")
    (d / "diagnostics.jsonl").write_text("\n".join(json.dumps(r) for r in diagnostics) + "\n")
    p = probe.latent_probe(probe.load_run(d))
    assert p["latent R2 dist"] > 0.95, p
    assert p["latent R2 reward"] > 0.95, p  # the reward is minus the distance here
    assert math.isnan(p["head r2"])  # a constant head has no correlation


def test_the_latent_probe_needs_features(tmp_path):
    d = write_run(tmp_path, [(0.0, 0.0), (1.0, 0.0), (2.0, 0.0)], [(5.0, 5.0)], 1,
                  [{"reward_now": -1.0}] * 3)
    with pytest.raises(SystemExit, match="diagnostic_features"):
        probe.latent_probe(probe.load_run(d))
