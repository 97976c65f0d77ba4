"""Ant navigation: touching, re-spawning, rewards, metrics, episodes, seeds."""

import numpy as np
import pytest
from dm_control import mjcf

import hrl_envs
from hrl_envs import grid, specs

EPS = specs.TARGET_EPSILON


def teleport(env, xy):
    """Put the ant's torso at xy (through the free joint's qpos), at rest."""
    joint = mjcf.get_frame_freejoint(env.walker.mjcf_model)
    b = env.physics.bind(joint)
    qpos = np.array(b.qpos)
    qpos[:2] = xy
    b.qpos = qpos
    b.qvel = np.zeros(6)
    env.physics.forward()
    assert np.allclose(env.torso_xy(), xy)


def zero(env):
    return np.zeros(env.action_size, np.float32)


def test_box_touch_counts_one_reach_and_respawns():
    env = hrl_envs.make("ant_box5", mode="train", seed=0)
    obs = env.reset()
    target = np.array([obs["task"]["params"]["target_x"], obs["task"]["params"]["target_y"]])
    assert np.allclose(target, env.target_xy)
    assert np.linalg.norm(target - env.torso_xy()) >= 2.0  # not spawned on the ant
    assert np.allclose(env.physics.data.mocap_pos[0], [target[0], target[1], specs.TARGET_RADIUS])
    # a step away from the target: no reach, train reward = -distance
    obs = env.step(zero(env))
    assert obs["metrics"]["targets_reached"] == 0.0
    assert obs["reward"] == pytest.approx(-np.linalg.norm(env.torso_xy() - target), abs=1e-6)
    # onto the target
    teleport(env, target)
    obs = env.step(zero(env))
    torso = env.torso_xy()
    assert np.linalg.norm(torso - target) < EPS
    assert obs["reward"] == pytest.approx(-np.linalg.norm(torso - target), abs=1e-6)
    assert obs["metrics"]["targets_reached"] == 1.0
    assert obs["metrics"]["success"] == 1.0
    assert obs["metrics"]["steps_to_first_reach"] == 2.0
    new = np.array([obs["task"]["params"]["target_x"], obs["task"]["params"]["target_y"]])
    assert np.allclose(new, env.target_xy)
    assert np.linalg.norm(new - target) > 1.0  # moved elsewhere
    assert np.linalg.norm(new - torso) >= 2.0
    assert np.allclose(env.physics.data.mocap_pos[0][:2], new)
    assert np.allclose(env.physics.data.xpos[env.physics.model.name2id("target", "body")][:2], new)
    # inside the box, clear of the walls
    lay = grid.load_layout("box5")
    assert np.all(np.abs(new) <= 2.5 * grid.CELL_SIZE - specs.TARGET_RADIUS)
    assert lay.xy_to_cell(new) in lay.free
    # the next step is away from the new target: still one reach
    obs = env.step(zero(env))
    assert obs["metrics"]["targets_reached"] == 1.0
    # reach the new one too
    teleport(env, new)
    obs = env.step(zero(env))
    assert obs["metrics"]["targets_reached"] == 2.0
    assert obs["metrics"]["steps_to_first_reach"] == 2.0


def test_box_eval_reward_far_and_near():
    env = hrl_envs.make("ant_box9", mode="eval", seed=1)
    obs = env.reset()
    obs = env.step(zero(env))
    assert env.target_distance() > EPS
    assert obs["reward"] == -8.0
    teleport(env, env.target_xy)
    obs = env.step(zero(env))
    assert obs["reward"] == -0.5
    assert obs["metrics"]["targets_reached"] == 1.0
    assert obs["metrics"]["return"] == -8.5
    # respawned: away again
    obs = env.step(zero(env))
    assert obs["reward"] == -8.0


def test_box5_eval_mode_uses_eval_reward():
    env = hrl_envs.make("ant_box5", mode="eval", seed=0)
    assert env.episode_length == 3000
    env.reset()
    assert env.step(zero(env))["reward"] == -8.0


@pytest.mark.parametrize("name,mode", [("ant_lmaze", "eval"), ("ant_smaze", "eval"),
                                       ("ant_smaze", "train")])
def test_maze_fixed_target_success(name, mode):
    env = hrl_envs.make(name, mode=mode, seed=0)
    assert env.episode_length == 3000
    lay = env.layout
    obs = env.reset()
    goal = np.array(lay.cell_to_xy(lay.goal))
    assert lay.goal == lay.furthest_cell()
    assert np.allclose(env.target_xy, goal)
    assert np.allclose(env.torso_xy(), lay.cell_to_xy(lay.start))
    assert obs["task"]["params"] == {"target_x": goal[0], "target_y": goal[1]}
    assert obs["metrics"] == {"return": 0.0, "targets_reached": 0.0, "success": 0.0,
                              "steps_to_first_reach": -1.0}
    for _ in range(3):
        obs = env.step(zero(env))
        assert obs["reward"] == -8.0  # eval reward also in smaze train (fine-tuning) mode
    assert obs["metrics"]["success"] == 0.0 and obs["metrics"]["steps_to_first_reach"] == -1.0
    teleport(env, goal)
    for _ in range(2):
        obs = env.step(zero(env))
        assert obs["reward"] == -0.5
        assert np.allclose(env.target_xy, goal)  # does not re-spawn
    m = obs["metrics"]
    assert m["success"] == 1.0 and m["steps_to_first_reach"] == 4.0
    assert m["targets_reached"] == 1.0  # one arrival
    assert m["return"] == -8.0 * 3 - 0.5 * 2
    # leave and come back: a second arrival, first-reach time unchanged
    teleport(env, lay.cell_to_xy(lay.start))
    obs = env.step(zero(env))
    assert obs["reward"] == -8.0
    teleport(env, goal)
    obs = env.step(zero(env))
    assert obs["metrics"]["targets_reached"] == 2.0
    assert obs["metrics"]["steps_to_first_reach"] == 4.0
    # next episode: fixed start and target again
    obs = env.reset()
    assert np.allclose(env.target_xy, goal)
    assert obs["metrics"]["success"] == 0.0


def test_obs_protocol_and_episode_end():
    env = hrl_envs.make("ant_box5", mode="train", seed=0, action_repeat=100)
    assert (env.action_size, env.proprio_size, env.image_shape) == (8, 153, (64, 64, 3))
    assert env.episode_length == 10
    obs = env.reset()
    keys = {"image", "proprio", "reward", "is_first", "is_last", "is_terminal", "task", "metrics"}
    assert set(obs) == keys
    assert obs["is_first"] is True and obs["reward"] == 0.0
    assert obs["proprio"].shape == (153,) and obs["proprio"].dtype == np.float32
    assert np.all(np.isfinite(obs["proprio"]))
    # proprio starts with the 8 joint angles (all zero at the upright start)
    assert np.allclose(obs["proprio"][:8], 0.0)
    assert obs["task"]["name"] == "ant_box5"
    assert set(obs["task"]["params"]) == {"target_x", "target_y"}
    assert set(obs["metrics"]) == {"return", "targets_reached", "success", "steps_to_first_reach"}
    rng = np.random.default_rng(0)
    prev = obs
    for t in range(1, 11):
        obs = env.step(rng.uniform(-1, 1, 8).astype(np.float32))
        for k in ("image", "proprio"):
            assert obs[k].flags["C_CONTIGUOUS"] and not np.shares_memory(obs[k], prev[k])
        assert obs["image"].dtype == np.uint8 and obs["image"].shape == (64, 64, 3)
        assert obs["proprio"].dtype == np.float32 and obs["proprio"].shape == (153,)
        assert obs["is_first"] is False and obs["is_terminal"] is False
        assert obs["is_last"] is (t == 10)
        assert obs["reward"] < 0.0
        prev = obs
    # the joints moved under random actions
    assert np.abs(obs["proprio"][:8]).max() > 1e-3
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(zero(env))
    assert env.reset()["is_first"] is True


def test_same_seed_same_first_observation():
    def first(name, seed):
        env = hrl_envs.make(name, mode="eval", seed=seed)
        obs = env.reset()
        second = env.reset()  # the env's RNG continues: a new heading / target
        return obs, second

    for name in ("ant_box5", "ant_lmaze"):
        a, a2 = first(name, 5)
        b, _ = first(name, 5)
        c, _ = first(name, 6)
        assert a["image"].tobytes() == b["image"].tobytes()
        assert np.array_equal(a["proprio"], b["proprio"])
        assert a["task"] == b["task"]
        assert a["image"].tobytes() != c["image"].tobytes()
        assert a["image"].tobytes() != a2["image"].tobytes()
        if name == "ant_box5":
            assert a["task"] != c["task"] and a["task"] != a2["task"]


def test_target_visible_in_the_egocentric_view():
    env = hrl_envs.make("ant_box5", mode="eval", seed=0)
    env.reset()
    # face the target from 2 units away
    d = env.target_xy - env.torso_xy()
    yaw = np.arctan2(d[1], d[0])
    pos = env.target_xy - 2.0 * d / np.linalg.norm(d)
    env.walker.set_pose(env.physics, position=[pos[0], pos[1], 0.0],
                        quaternion=[np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
    env.physics.forward()
    img = env._render().astype(int)  # pylint: disable=protected-access
    green = (img[..., 1] > 120) & (img[..., 0] < 80) & (img[..., 2] < 80)
    assert green.sum() > 100


def test_proprio_layout():
    env = hrl_envs.make("ant_lmaze", mode="eval", seed=0)
    env.reset()
    obs = env.walker.observables
    by_id = {id(o): k for k, o in obs.as_dict().items()}
    got = []
    for o in obs.proprioception + obs.kinematic_sensors + obs.dynamic_sensors:
        n = np.size(o.observation_callable(env.physics, None)())
        if n:
            got.append((by_id[id(o)].split("/")[-1], n))
    assert got == list(specs.ANT_PROPRIO_LAYOUT)
    rng = np.random.default_rng(0)
    for _ in range(5):
        o = env.step(rng.uniform(-1, 1, 8).astype(np.float32))
    joints = env.physics.bind(env.walker.observable_joints)
    assert np.allclose(o["proprio"][:8], joints.qpos, atol=1e-6)
    assert np.allclose(o["proprio"][8:16], joints.qvel, atol=1e-5)
    assert o["proprio"][16] == pytest.approx(env.physics.bind(env.walker.root_body).xpos[2], abs=1e-6)


def test_last_step_carries_the_top_down_path_targets_and_walls():
    env = hrl_envs.make("ant_box5", mode="train", seed=0, action_repeat=100)
    obs = env.reset()
    start, first_target = env.torso_xy(), env.target_xy.copy()
    assert "top_down" not in obs
    teleport(env, first_target)  # reached on the first step: it re-spawns, a second appears
    start_after_teleport = env.torso_xy()
    rng = np.random.default_rng(0)
    for t in range(1, 10):
        obs = env.step(rng.uniform(-1, 1, 8).astype(np.float32))
        assert "top_down" not in obs
    obs = env.step(zero(env))
    assert obs["is_last"]
    top = obs["top_down"]
    assert set(top) == {"path", "targets", "walls"}
    path = np.array(top["path"])
    assert path.shape == (1 + env.episode_env_steps, 2)  # after reset + after every env step
    assert np.allclose(path[0], start) and not np.allclose(start, start_after_teleport)
    assert np.linalg.norm(path[1] - start_after_teleport) < 0.1
    assert np.allclose(path[-1], env.torso_xy())
    assert obs["metrics"]["targets_reached"] >= 1.0
    targets = np.array(top["targets"])
    assert len(targets) == 1 + obs["metrics"]["targets_reached"]
    assert np.allclose(targets[0], first_target) and np.allclose(targets[-1], env.target_xy)
    walls = np.array(top["walls"])
    assert walls.shape[1] == 4 and len(walls) >= 4 and np.all(walls[:, 2:] > 0)
    # the path stays inside the walls' bounding box
    lo = (walls[:, :2] - walls[:, 2:]).min(axis=0)
    hi = (walls[:, :2] + walls[:, 2:]).max(axis=0)
    assert np.all(path >= lo) and np.all(path <= hi)
    # a new episode starts a new path
    env.reset()
    for _ in range(10):
        obs = env.step(zero(env))
    assert len(obs["top_down"]["path"]) == 1 + env.episode_env_steps


def test_locomotion_has_no_top_down():
    env = hrl_envs.make("walker_speed", mode="train", seed=0, action_repeat=100)
    env.reset()
    obs = None
    while obs is None or not obs["is_last"]:
        obs = env.step(zero(env))
    assert "top_down" not in obs


CUSTOM_MAZE = """\
# a straight corridor: the ant starts at the bottom, the goal is at the top
66666
6...6
6.G.6
6...6
6...6
6...6
6.P.6
66666
"""


def test_custom_layout_builds_the_ant_arena():
    env = hrl_envs.make("ant_lmaze", mode="eval", seed=0, layout=CUSTOM_MAZE)
    assert env.params == {"layout": CUSTOM_MAZE}
    lay = env.layout
    assert (lay.height, lay.width, lay.start, lay.goal) == (8, 5, (6, 2), (2, 2))
    obs = env.reset()
    assert np.allclose(env.torso_xy(), lay.cell_to_xy(lay.start))
    assert np.allclose(env.target_xy, lay.cell_to_xy(lay.goal))
    assert obs["task"]["params"] == {"target_x": env.target_xy[0], "target_y": env.target_xy[1]}
    # the arena has this layout's walls: 2 + 2 merged boxes around a 3 x 6 corridor
    walls = [n for n in (env.physics.model.id2name(i, "geom")
                         for i in range(env.physics.model.ngeom)) if n and n.startswith("wall")]
    assert len(walls) == len(grid.wall_boxes(lay)) == 4
    teleport(env, env.target_xy)
    assert env.step(zero(env))["reward"] == -0.5


def test_layout_errors_for_the_ant_tasks():
    with pytest.raises(ValueError, match=r"parameter 'layout' of task 'ant_box5'.*must have no 'G'"):
        hrl_envs.make("ant_box5", layout=CUSTOM_MAZE)
    with pytest.raises(ValueError, match=r"parameter 'layout' of task 'ant_smaze'.*needs exactly one 'G'"):
        hrl_envs.make("ant_smaze", mode="eval", layout=CUSTOM_MAZE.replace("G", "."))
