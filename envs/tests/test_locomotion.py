"""walker_speed / quadruped_speed: rewards from the physics, targets, episodes."""

import numpy as np
import pytest

import hrl_envs

SPEED = {
    "walker_speed": lambda physics: float(physics.horizontal_velocity()),
    "quadruped_speed": lambda physics: float(physics.torso_velocity()[0]),
}


@pytest.mark.parametrize("name,mode,params", [
    ("walker_speed", "train", {}),
    ("walker_speed", "eval", {"v_target": 5.0}),
    ("quadruped_speed", "train", {}),
    ("quadruped_speed", "eval", {"v_target": 0.5}),
])
def test_reward_is_one_minus_speed_error(name, mode, params):
    env = hrl_envs.make(name, mode=mode, seed=3, **params)
    obs = env.reset()
    assert obs["reward"] == 0.0
    v_target = obs["task"]["params"]["v_target"]
    if params:
        assert v_target == params["v_target"]
    rng = np.random.default_rng(0)
    rewards, errors = [], []
    for _ in range(50):
        obs = env.step(rng.uniform(-1, 1, env.action_size).astype(np.float32))
        v = SPEED[name](env.physics)  # measured after the physics step
        expected = 1.0 - abs(v - v_target)
        assert obs["reward"] == pytest.approx(expected, abs=1e-6)
        assert obs["task"]["params"]["v_target"] == v_target
        rewards.append(expected)
        errors.append(abs(v - v_target))
    m = obs["metrics"]
    assert m["return"] == pytest.approx(sum(rewards), abs=1e-6)
    assert m["mean_reward"] == pytest.approx(np.mean(rewards), abs=1e-6)
    assert m["mean_abs_speed_error"] == pytest.approx(np.mean(errors), abs=1e-6)
    # the body actually moves: not every speed is zero
    assert max(errors) - min(errors) > 1e-3


def test_action_repeat_sums_rewards():
    a = hrl_envs.make("walker_speed", mode="eval", seed=1, action_repeat=1, v_target=2.0)
    b = hrl_envs.make("walker_speed", mode="eval", seed=1, action_repeat=3, v_target=2.0)
    oa, ob = a.reset(), b.reset()
    assert oa["image"].tobytes() == ob["image"].tobytes()
    rng = np.random.default_rng(1)
    for _ in range(4):
        act = rng.uniform(-1, 1, 6).astype(np.float32)
        total = sum(a.step(act)["reward"] for _ in range(3))
        ob = b.step(act)
        assert ob["reward"] == pytest.approx(total, abs=1e-9)
    assert np.array_equal(a.physics.data.qpos, b.physics.data.qpos)


@pytest.mark.parametrize("name,lo,hi", [("walker_speed", 1.0, 3.0),
                                        ("quadruped_speed", 0.5, 1.5)])
def test_train_targets_sampled_in_range(name, lo, hi):
    env = hrl_envs.make(name, mode="train", seed=7)
    vs = np.array([env.reset()["task"]["params"]["v_target"] for _ in range(60)])
    assert np.all(vs >= lo) and np.all(vs <= hi)
    # spread over the range: both ends reachable-ish, distinct per episode
    assert vs.min() < lo + 0.15 * (hi - lo)
    assert vs.max() > hi - 0.15 * (hi - lo)
    assert len(set(vs.tolist())) == len(vs)
    # same seed, same sequence; another seed, another sequence
    again = hrl_envs.make(name, mode="train", seed=7)
    assert [again.reset()["task"]["params"]["v_target"] for _ in range(5)] == vs[:5].tolist()
    other = hrl_envs.make(name, mode="train", seed=8)
    assert other.reset()["task"]["params"]["v_target"] != vs[0]


def test_train_target_can_be_fixed():
    env = hrl_envs.make("walker_speed", mode="train", seed=0, v_target=2.5)
    assert [env.reset()["task"]["params"]["v_target"] for _ in range(3)] == [2.5] * 3


@pytest.mark.parametrize("name", ["walker_speed", "quadruped_speed"])
def test_same_seed_same_first_observation(name):
    first = [hrl_envs.make(name, seed=s).reset()["image"].tobytes() for s in (11, 11, 12)]
    assert first[0] == first[1]
    assert first[0] != first[2]


def test_episode_protocol_walker():
    env = hrl_envs.make("walker_speed", mode="eval", seed=0, action_repeat=50, v_target=1.0)
    assert env.name == "walker_speed" and env.mode == "eval"
    assert env.action_size == 6 and env.proprio_size == 0
    assert env.image_shape == (64, 64, 3)
    assert env.episode_length == 20  # 1000 env steps / 50
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.zeros(6, np.float32))
    obs = env.reset()
    keys = {"image", "proprio", "reward", "is_first", "is_last", "is_terminal", "task", "metrics"}
    assert set(obs) == keys
    assert obs["is_first"] is True and obs["is_last"] is False and obs["is_terminal"] is False
    assert obs["proprio"].dtype == np.float32 and obs["proprio"].shape == (0,)
    assert obs["task"] == {"name": "walker_speed", "params": {"v_target": 1.0}}
    with pytest.raises(ValueError, match="length 6"):
        env.step(np.zeros(5, np.float32))
    with pytest.raises(ValueError, match="length 6"):
        env.step(np.zeros((1, 6), np.float32))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.full(6, np.nan, np.float32))
    prev = obs["image"]
    for t in range(1, 21):
        obs = env.step(np.full(6, 5.0, np.float32))  # clipped to 1
        assert set(obs) == keys
        img = obs["image"]
        assert img.dtype == np.uint8 and img.shape == (64, 64, 3) and img.flags["C_CONTIGUOUS"]
        assert not np.shares_memory(img, prev)
        prev = img
        assert obs["proprio"].flags["C_CONTIGUOUS"]
        assert isinstance(obs["reward"], float)
        assert obs["is_first"] is False and obs["is_terminal"] is False
        assert obs["is_last"] is (t == 20)
        assert np.all(env.physics.data.ctrl == 1.0)
    assert set(obs["metrics"]) == {"mean_reward", "mean_abs_speed_error", "return"}
    assert obs["metrics"]["return"] == pytest.approx(obs["metrics"]["mean_reward"] * 1000)
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.zeros(6, np.float32))
    obs = env.reset()
    assert obs["is_first"] and obs["metrics"]["return"] == 0.0
    env.step(np.zeros(6, np.float32))


def test_full_walker_episode_at_action_repeat_1():
    env = hrl_envs.make("walker_speed", mode="train", seed=0)
    assert env.episode_length == 1000
    env.reset()
    lasts = [env.step(np.zeros(6, np.float32))["is_last"] for _ in range(1000)]
    assert lasts == [False] * 999 + [True]


def test_quadruped_actions_map_onto_control_ranges():
    env = hrl_envs.make("quadruped_speed", mode="eval", seed=0, v_target=1.0)
    env.reset()
    lo, hi = env.physics.model.actuator_ctrlrange.T
    env.step(np.ones(12, np.float32))
    assert np.allclose(env.physics.data.ctrl, hi)
    env.step(-np.ones(12, np.float32))
    assert np.allclose(env.physics.data.ctrl, lo)


def test_close():
    env = hrl_envs.make("walker_speed", seed=0)
    env.reset()
    env.close()
    env.close()  # idempotent
    with pytest.raises(RuntimeError, match="closed"):
        env.reset()
    with pytest.raises(RuntimeError, match="closed"):
        env.step(np.zeros(6, np.float32))
