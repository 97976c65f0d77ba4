"""Task table, eval suites, describe() and argument errors (no physics needed)."""

import re

import pytest

import hrl_envs
from hrl_envs import specs

ALL = ("walker_speed", "quadruped_speed", "ant_box5", "ant_box9", "ant_lmaze", "ant_smaze",
       "point_box5", "point_box9", "point_lmaze", "point_smaze", "ant_box5_touch",
       "point_box5_touch")


def test_task_names():
    assert hrl_envs.TASK_NAMES == ALL


def test_eval_suites_exact():
    assert hrl_envs.eval_suite("walker_speed") == [
        {"v_target": 0.0}, {"v_target": 1.0}, {"v_target": 2.0}, {"v_target": 3.0},
        {"v_target": 4.0}, {"v_target": 5.0}, {"v_target": 6.0}, {"v_target": 7.0},
        {"v_target": 8.0}]
    assert hrl_envs.eval_suite("quadruped_speed") == [
        {"v_target": 0.0}, {"v_target": 0.5}, {"v_target": 1.0}, {"v_target": 1.5},
        {"v_target": 2.0}, {"v_target": 2.5}, {"v_target": 3.0}, {"v_target": 3.5},
        {"v_target": 4.0}, {"v_target": 4.5}, {"v_target": 5.0}]
    for name in ("ant_box5", "ant_box9", "ant_lmaze", "ant_smaze", "ant_box5_touch",
                 "point_box5", "point_box9", "point_lmaze", "point_smaze", "point_box5_touch"):
        assert hrl_envs.eval_suite(name) == [{}]
    # callers get copies
    hrl_envs.eval_suite("walker_speed")[0]["v_target"] = 99.0
    assert hrl_envs.eval_suite("walker_speed")[0] == {"v_target": 0.0}


def test_describe():
    d = hrl_envs.describe("walker_speed")
    assert d["modes"] == ["train", "eval"]
    assert d["params"]["train"]["v_target"]["range"] == [1.0, 3.0]
    assert d["params"]["train"]["v_target"]["required"] is False
    assert d["params"]["eval"]["v_target"] == {"range": [0.0, 8.0], "required": True}
    assert d["action_size"] == 6 and d["proprio_size"] == 0
    assert d["episode_env_steps"] == {"train": 1000, "eval": 1000}
    assert d["image_shape"] == (64, 64, 3)

    q = hrl_envs.describe("quadruped_speed")
    assert q["params"]["train"]["v_target"]["range"] == [0.5, 1.5]
    assert q["params"]["eval"]["v_target"]["range"] == [0.0, 5.0]
    assert q["action_size"] == 12 and q["proprio_size"] == 0

    modes = {"ant_box5": ["train", "eval"], "ant_box9": ["eval"],
             "ant_lmaze": ["eval"], "ant_smaze": ["eval", "train"]}
    steps = {"ant_box5": {"train": 1000, "eval": 3000}, "ant_box9": {"eval": 3000},
             "ant_lmaze": {"eval": 3000}, "ant_smaze": {"eval": 3000, "train": 3000}}
    for name, m in modes.items():
        d = hrl_envs.describe(name)
        assert d["modes"] == m
        assert d["episode_env_steps"] == steps[name]
        assert d["action_size"] == 8
        assert d["proprio_size"] == specs.ANT_PROPRIO_SIZE == 153
        layout = {"type": "layout", "required": False, "maze": name in ("ant_lmaze", "ant_smaze"),
                  "default": f"layouts/{name[4:]}.txt"}
        assert all(p == {"layout": layout} for p in d["params"].values())
        assert d["target_epsilon"] == 0.9
    # smaze train mode is for fine-tuning with the eval reward; described so
    smaze = hrl_envs.describe("ant_smaze")
    assert "-8" in smaze["reward"]["train"] and "-0.5" in smaze["reward"]["train"]
    assert "fine-tun" in smaze["reward"]["train"]
    assert "||xy - xy_target||" in hrl_envs.describe("ant_box5")["reward"]["train"]


def test_unknown_task():
    with pytest.raises(ValueError, match=r"unknown task 'walker_sped'; known: walker_speed, "
                                         r"quadruped_speed, ant_box5, ant_box9, ant_lmaze, ant_smaze"):
        hrl_envs.make("walker_sped")
    with pytest.raises(ValueError, match="known: walker_speed"):
        hrl_envs.describe("nope")
    with pytest.raises(ValueError, match="known: walker_speed"):
        hrl_envs.eval_suite("nope")


def test_bad_modes():
    with pytest.raises(ValueError, match=r"'train' is not allowed for task 'ant_box9'; allowed modes: eval"):
        hrl_envs.make("ant_box9", mode="train")
    with pytest.raises(ValueError, match=r"'train' is not allowed for task 'ant_lmaze'; allowed modes: eval"):
        hrl_envs.make("ant_lmaze", mode="train")
    with pytest.raises(ValueError, match=r"unknown mode 'test'.*allowed modes: train, eval"):
        hrl_envs.make("walker_speed", mode="test")


def test_bad_params():
    with pytest.raises(ValueError, match=r"unknown parameter 'speed'.*allowed parameters: v_target"):
        hrl_envs.make("walker_speed", mode="eval", speed=1.0)
    with pytest.raises(ValueError, match=r"unknown parameter 'v_target'.*allowed parameters: layout"):
        hrl_envs.make("ant_box5", v_target=1.0)
    with pytest.raises(ValueError, match=r"unknown parameter 'layout'.*allowed parameters: v_target"):
        hrl_envs.make("walker_speed", layout="111\n1P1\n111\n")
    with pytest.raises(ValueError, match=re.escape("v_target=9.0 is outside the allowed range [0, 8]")):
        hrl_envs.make("walker_speed", mode="eval", v_target=9.0)
    with pytest.raises(ValueError, match=re.escape("v_target=0.5 is outside the allowed range [1, 3]")):
        hrl_envs.make("walker_speed", mode="train", v_target=0.5)
    with pytest.raises(ValueError, match=re.escape("v_target=5.5 is outside the allowed range [0, 5]")):
        hrl_envs.make("quadruped_speed", mode="eval", v_target=5.5)
    with pytest.raises(ValueError, match=re.escape("outside the allowed range [0.5, 1.5]")):
        hrl_envs.make("quadruped_speed", mode="train", v_target=2.0)
    with pytest.raises(ValueError, match=re.escape("requires parameter 'v_target' (allowed range [0, 8])")):
        hrl_envs.make("walker_speed", mode="eval")
    with pytest.raises(ValueError, match="must be a number"):
        hrl_envs.make("walker_speed", mode="eval", v_target="fast")
    with pytest.raises(ValueError, match="outside the allowed range"):
        hrl_envs.make("walker_speed", mode="eval", v_target=float("nan"))


def test_bad_action_repeat_and_seed():
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="action_repeat must be an integer >= 1"):
            hrl_envs.make("walker_speed", action_repeat=bad)
    with pytest.raises(ValueError, match="seed must be a non-negative integer"):
        hrl_envs.make("walker_speed", seed=-3)


def test_seeds_of_any_size_give_their_own_reproducible_stream():
    # A job seed may be up to 2**63 - 1 (plus env offsets); numpy's RandomState takes seeds
    # below 2**32 only, and the actor used to fail at env creation above that.
    assert specs.generator_seed(7) == 7
    assert specs.generator_seed(2**32 - 1) == 2**32 - 1
    assert specs.generator_seed(2**32) == [0, 1]
    assert specs.generator_seed(2**63 + 1003) == [1003, 2**31]

    def first(seed):
        env = hrl_envs.make("point_box5", mode="train", seed=seed)
        obs = env.reset()
        return obs["image"].tobytes(), tuple(sorted(obs["task"].items()))

    big = 2**63 - 1 + 1000
    assert first(big) == first(big)
    assert first(big) != first(big + 1)
    assert first(2**32) != first(0)  # not the low word's stream
    assert first(2**32 + 5) != first(5)


def test_episode_length_rounds_up():
    spec = specs.get_spec("walker_speed")
    assert specs.episode_length(spec, "train", 1) == 1000
    assert specs.episode_length(spec, "train", 2) == 500
    assert specs.episode_length(spec, "train", 3) == 334
