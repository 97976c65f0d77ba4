"""The point navigation proxy: dynamics, walls, rewards, targets, view, protocol, seeds."""

import math

import numpy as np
import pytest

import hrl_envs
from hrl_envs import grid, navtask, raycast, specs

POINT = ("point_box5", "point_box9", "point_lmaze", "point_smaze")
EPS = specs.TARGET_EPSILON
DYN = specs.POINT_DYNAMICS
KEYS = {"image", "proprio", "reward", "is_first", "is_last", "is_terminal", "task", "metrics"}


def wrap(angle):
    return math.remainder(angle, 2 * math.pi)


def steer(env, xy):
    """A scripted controller: turn towards xy, thrust when roughly facing it."""
    d = np.asarray(xy) - env.agent_xy()
    angle = wrap(math.atan2(d[1], d[0]) - env.heading)
    turn = float(np.clip(3.0 * angle - 0.5 * env.turn_rate, -1, 1))
    thrust = float(np.clip(math.cos(angle), 0, 1)) if abs(angle) < 1.0 else -0.2
    return np.array([thrust, turn], np.float32)


def green_mask(image):
    img = image.astype(int)
    return (img[..., 1] > 150) & (img[..., 0] < 100) & (img[..., 2] < 100)


def green_pixels(image):
    return int(green_mask(image).sum())


def wall_clearance(layout, xy):
    """Distance from xy to the nearest cell that is not open floor (walls and void)."""
    solid = [(r, c) for r in range(layout.height) for c in range(layout.width)
             if (r, c) not in layout.free]
    centres = np.array([layout.cell_to_xy(cell) for cell in solid])
    d = np.maximum(np.abs(np.asarray(xy)[None, :] - centres) - grid.CELL_SIZE / 2, 0.0)
    return float(np.linalg.norm(d, axis=1).min())


def face(env, xy):
    d = np.asarray(xy) - env.agent_xy()
    return math.atan2(d[1], d[0])


@pytest.mark.parametrize("name", POINT)
def test_same_seed_same_first_image_and_target_sequence(name):
    def run(seed):
        env = hrl_envs.make(name, mode="eval", seed=seed)
        obs = [env.reset()]
        rng = np.random.default_rng(0)
        for _ in range(30):
            obs.append(env.step(rng.uniform(-1, 1, 2)))
        obs.append(env.reset())
        return env, obs

    env_a, a = run(5)
    _, b = run(5)
    _, c = run(6)
    assert a[0]["image"].tobytes() == b[0]["image"].tobytes()
    assert [o["image"].tobytes() for o in a] == [o["image"].tobytes() for o in b]
    assert [o["task"] for o in a] == [o["task"] for o in b]
    assert [o["reward"] for o in a] == [o["reward"] for o in b]
    assert a[0]["image"].tobytes() != c[0]["image"].tobytes()  # another start heading
    assert a[0]["image"].tobytes() != a[-1]["image"].tobytes()  # the RNG continues
    if env_a.layout.goal is None:
        assert a[0]["task"] != c[0]["task"]  # boxes: another first target


def test_box_target_sequence_follows_the_seed():
    def targets(seed):
        env = hrl_envs.make("point_box9", mode="eval", seed=seed)
        out = []
        for _ in range(4):
            env.reset()
            out.append(tuple(env.target_xy))
            env.set_pose(env.target_xy, 0.0)  # touch it: it re-spawns
            env.step(np.zeros(2))
            out.append(tuple(env.target_xy))
        return out

    assert targets(3) == targets(3)
    assert targets(3) != targets(4)
    assert len(set(targets(3))) == 8


@pytest.mark.parametrize("name", ["point_box5", "point_lmaze", "point_smaze"])
def test_never_inside_a_wall_at_full_thrust(name):
    env = hrl_envs.make(name, mode="eval", seed=1)
    env.reset()
    rng = np.random.default_rng(1)
    touches, min_clear = 0, np.inf
    for t in range(2000):
        turn = rng.choice([-1.0, 0.0, 1.0]) if t % 20 < 10 else 0.0
        obs = env.step(np.array([1.0, turn]))  # full thrust, straight runs into walls
        clear = wall_clearance(env.layout, env.agent_xy())
        min_clear = min(min_clear, clear)
        assert clear >= DYN.agent_radius - 1e-6, (t, env.agent_xy())
        touches += obs["proprio"][3] == 1.0
        if obs["is_last"]:
            env.reset()
    assert touches > 50  # it did hit walls, and slid along them
    assert min_clear < DYN.agent_radius + 1e-3


def test_wall_contact_stops_a_head_on_run_and_slides_a_glancing_one():
    env = hrl_envs.make("point_box5", mode="eval", seed=0)
    env.reset()
    inner = 2.5 * grid.CELL_SIZE  # the open floor is [-3, 3] in x and y
    env.set_pose((0.0, 0.0), 0.0, speed=DYN.top_speed)  # towards the +x wall
    for _ in range(30):
        obs = env.step(np.array([1.0, 0.0]))
    assert env.agent_xy()[0] == pytest.approx(inner - DYN.agent_radius, abs=1e-6)
    assert env.agent_xy()[1] == pytest.approx(0.0, abs=1e-9)
    assert obs["proprio"][0] == pytest.approx(0.0, abs=1e-6)  # forward speed
    assert obs["proprio"][3] == 1.0  # wall touch
    env.set_pose((0.0, 0.0), math.radians(30), speed=DYN.top_speed)  # a glancing run
    ys = []
    for _ in range(30):
        obs = env.step(np.array([1.0, 0.0]))
        ys.append(env.agent_xy()[1])
    assert env.agent_xy()[0] == pytest.approx(inner - DYN.agent_radius, abs=1e-6)
    assert ys[-1] > ys[-10] + 0.05  # still moving along the wall (+y)
    assert obs["proprio"][1] > 0.0  # sliding: a leftward body velocity
    # into the corner: stops with the disc touching both walls
    for _ in range(200):
        env.step(np.array([1.0, 0.0]))
    assert np.allclose(env.agent_xy(), inner - DYN.agent_radius, atol=1e-6)


def test_dynamics_inertia_crossing_and_stopping():
    env = hrl_envs.make("point_box5", mode="eval", seed=0)
    env.reset()
    env.set_pose((-2.5, 0.0), 0.0)
    obs = env.step(np.array([1.0, 0.0]))
    # one step from rest: v = dt * thrust, then the move
    assert obs["proprio"][0] == pytest.approx(DYN.dt * DYN.thrust, rel=1e-6)
    assert env.agent_xy()[0] == pytest.approx(-2.5 + DYN.dt * DYN.dt * DYN.thrust, rel=1e-6)
    steps = 1
    while env.agent_xy()[0] < 2.5:
        env.step(np.array([1.0, 0.0]))
        steps += 1
    assert 20 <= steps <= 40  # crossing the 5-cell box takes a few dozen steps
    assert env.speed == pytest.approx(DYN.top_speed, rel=0.05)
    # coasting from top speed: not an instant stop
    env.set_pose((-2.5, 0.0), 0.0, speed=DYN.top_speed)
    for _ in range(5):
        obs = env.step(np.zeros(2))
    assert obs["proprio"][0] == pytest.approx(DYN.top_speed * (1 - DYN.dt * DYN.linear_damping) ** 5)
    assert env.agent_xy()[0] > -2.5 + 0.8
    # full reverse thrust stops it within a few steps, not one
    env.set_pose((-2.5, 0.0), 0.0, speed=DYN.top_speed)
    speeds = [env.step(np.array([-1.0, 0.0]))["proprio"][0] for _ in range(6)]
    assert speeds[0] > 1.0 and speeds[-1] < 0.0
    # turning: one step of full torque from rest, then the top turn rate
    env.set_pose((0.0, 0.0), 0.0)
    obs = env.step(np.array([0.0, 1.0]))
    assert obs["proprio"][2] == pytest.approx(DYN.dt * DYN.torque, rel=1e-6)
    assert env.heading == pytest.approx(DYN.dt * DYN.dt * DYN.torque, rel=1e-6)
    for _ in range(40):
        obs = env.step(np.array([0.0, -1.0]))
    assert obs["proprio"][2] == pytest.approx(-DYN.top_turn_rate, rel=1e-3)


def test_train_reward_is_minus_the_distance():
    env = hrl_envs.make("point_box5", mode="train", seed=2)
    assert env.episode_length == 200
    obs = env.reset()
    rng = np.random.default_rng(2)
    checked = 0
    for _ in range(100):
        target = np.array([obs["task"]["params"]["target_x"], obs["task"]["params"]["target_y"]])
        reached = obs["metrics"]["targets_reached"]
        obs = env.step(rng.uniform(-1, 1, 2))
        if obs["metrics"]["targets_reached"] == reached:
            assert obs["reward"] == pytest.approx(-np.linalg.norm(env.agent_xy() - target), abs=1e-9)
            checked += 1
    assert checked > 90


def test_box_target_respawns_when_the_scripted_controller_touches_it():
    env = hrl_envs.make("point_box5", mode="train", seed=0)
    obs = env.reset()
    lay = env.layout
    assert np.allclose(env.agent_xy(), lay.cell_to_xy(lay.start)) and lay.start == (3, 3)
    targets = [env.target_xy.copy()]
    first = None
    for t in range(1, env.episode_length + 1):
        before = env.target_xy.copy()
        obs = env.step(steer(env, env.target_xy))
        if not np.array_equal(env.target_xy, before):  # touched: re-spawned
            assert np.linalg.norm(env.agent_xy() - before) < EPS
            assert obs["reward"] == pytest.approx(-np.linalg.norm(env.agent_xy() - before))
            assert obs["metrics"]["targets_reached"] == len(targets)
            new = env.target_xy
            assert np.linalg.norm(new - env.agent_xy()) >= navtask.SPAWN_MIN_DIST
            assert np.all(np.abs(new) <= 2.5 * grid.CELL_SIZE - navtask.SPAWN_WALL_MARGIN)
            assert obs["task"]["params"] == {"target_x": new[0], "target_y": new[1]}
            targets.append(new.copy())
            first = first or t
        else:
            assert np.linalg.norm(env.agent_xy() - env.target_xy) >= EPS
    assert len(targets) >= 4  # several touches in one episode
    m = obs["metrics"]
    assert m["targets_reached"] == len(targets) - 1
    assert m["success"] == 1.0 and m["steps_to_first_reach"] == first
    assert obs["is_last"]
    assert [tuple(p) for p in obs["top_down"]["targets"]] == [tuple(p) for p in targets]


@pytest.mark.parametrize("repeat", [1, 2])
def test_touch_variant_pays_the_bonus_per_touch_and_is_point_box5_otherwise(repeat):
    """point_box5_touch = point_box5 plus NAV_TOUCH_BONUS on each touching env step in train
    mode: same targets, path and metrics under the same actions; eval mode unchanged."""
    plain = hrl_envs.make("point_box5", mode="train", seed=3, action_repeat=repeat)
    touch = hrl_envs.make("point_box5_touch", mode="train", seed=3, action_repeat=repeat)
    plain.reset(), touch.reset()
    bonus_steps = 0
    while True:
        act = steer(plain, plain.target_xy)
        a, b = plain.step(act), touch.step(act)
        assert np.array_equal(plain.agent_xy(), touch.agent_xy())
        assert a["task"]["params"] == b["task"]["params"]
        assert np.array_equal(a["image"], b["image"])
        extra = b["reward"] - a["reward"]
        n = round(extra / specs.NAV_TOUCH_BONUS)
        assert extra == pytest.approx(n * specs.NAV_TOUCH_BONUS, abs=1e-9)
        bonus_steps += n
        if a["is_last"]:
            break
    assert a["metrics"]["targets_reached"] == b["metrics"]["targets_reached"] >= 4
    assert bonus_steps == b["metrics"]["targets_reached"]  # one bonus per touch, no more
    assert b["metrics"]["return"] == pytest.approx(
        a["metrics"]["return"] + specs.NAV_TOUCH_BONUS * bonus_steps)
    ev_plain = hrl_envs.make("point_box5", mode="eval", seed=3)
    ev_touch = hrl_envs.make("point_box5_touch", mode="eval", seed=3)
    ev_plain.reset(), ev_touch.reset()
    touched_eval = 0
    for _ in range(300):
        act = steer(ev_plain, ev_plain.target_xy)
        a, b = ev_plain.step(act), ev_touch.step(act)
        assert a["reward"] == b["reward"] and a["metrics"] == b["metrics"]
        touched_eval = b["metrics"]["targets_reached"]
    assert touched_eval >= 4  # the eval comparison did cover touches
    assert "plus 50 on each env step that touches" in hrl_envs.describe(
        "point_box5_touch")["reward"]["train"]
    assert hrl_envs.describe("point_box5_touch")["train_touch_bonus"] == 50.0
    assert hrl_envs.describe("point_box5")["train_touch_bonus"] == 0.0


@pytest.mark.parametrize("name,mode", [("point_lmaze", "eval"), ("point_smaze", "eval"),
                                       ("point_smaze", "train")])
def test_maze_goal_is_fixed_and_success_is_measured(name, mode):
    env = hrl_envs.make(name, mode=mode, seed=0)
    assert env.episode_length == 500
    lay = env.layout
    goal = np.array(lay.cell_to_xy(lay.goal))
    obs = env.reset()
    assert lay.goal == lay.furthest_cell()
    assert np.allclose(env.agent_xy(), lay.cell_to_xy(lay.start))
    assert obs["task"]["params"] == {"target_x": goal[0], "target_y": goal[1]}
    assert obs["metrics"] == {"return": 0.0, "targets_reached": 0.0, "success": 0.0,
                              "steps_to_first_reach": -1.0}
    # drive along the corridor centre line: corner(s), then the goal
    if name == "point_lmaze":
        waypoints = [lay.cell_to_xy((8, 9)), goal]
    else:
        waypoints = [lay.cell_to_xy((8, 6)), lay.cell_to_xy((2, 6)), goal]
    first, rewards = None, []
    for t in range(1, env.episode_length + 1):
        if len(waypoints) > 1 and np.linalg.norm(env.agent_xy() - waypoints[0]) < 0.8:
            waypoints.pop(0)
        obs = env.step(steer(env, waypoints[0]))
        near = np.linalg.norm(env.agent_xy() - goal) < EPS
        assert obs["reward"] == (-0.5 if near else -8.0)  # eval reward in both modes
        rewards.append(obs["reward"])
        assert np.allclose(env.target_xy, goal)  # does not re-spawn
        if near and first is None:
            first = t
    assert first is not None and first < 200
    m = obs["metrics"]
    assert m["success"] == 1.0 and m["steps_to_first_reach"] == first
    assert m["targets_reached"] >= 1.0
    assert m["return"] == pytest.approx(sum(rewards))


def test_eval_reward_far_and_touching():
    env = hrl_envs.make("point_box9", mode="eval", seed=1)
    env.reset()
    obs = env.step(np.zeros(2))
    assert env.target_distance() > EPS and obs["reward"] == -8.0
    env.set_pose(env.target_xy + [0.5, 0.0], 0.0)
    obs = env.step(np.zeros(2))
    assert obs["reward"] == -0.5
    assert obs["metrics"]["targets_reached"] == 1.0 and obs["metrics"]["return"] == -8.5
    assert obs["metrics"]["steps_to_first_reach"] == 2.0
    obs = env.step(np.zeros(2))  # re-spawned at least 2.0 away
    assert obs["reward"] == -8.0


def test_touching_epsilon_boundary():
    env = hrl_envs.make("point_lmaze", mode="eval", seed=0)
    env.reset()
    goal = env.target_xy.copy()
    env.set_pose(goal - [EPS + 1e-3, 0.0], 0.0)
    assert env.step(np.zeros(2))["reward"] == -8.0
    env.set_pose(goal - [EPS - 1e-3, 0.0], 0.0)
    assert env.step(np.zeros(2))["reward"] == -0.5


def test_target_visible_when_faced_and_hidden_when_not():
    env = hrl_envs.make("point_box5", mode="eval", seed=0)
    env.reset()
    d = env.target_xy - env.agent_xy()
    pos = env.target_xy - 2.0 * d / np.linalg.norm(d)
    env.set_pose(pos, math.atan2(d[1], d[0]))
    facing = env._render()  # pylint: disable=protected-access
    assert green_pixels(facing) > 100
    # centred: the disc's columns straddle the middle of the image
    cols = np.nonzero(green_mask(facing).any(axis=0))[0]
    assert cols.min() < 32 < cols.max()
    env.set_pose(pos, math.atan2(d[1], d[0]) + math.pi)  # facing away
    assert green_pixels(env._render()) == 0  # pylint: disable=protected-access
    # a wall between: the L maze's start faces the goal through the inner wall
    maze = hrl_envs.make("point_lmaze", mode="eval", seed=0)
    maze.reset()
    maze.set_pose(maze.agent_xy(), face(maze, maze.target_xy))
    assert green_pixels(maze._render()) == 0  # pylint: disable=protected-access
    # the same line of sight with the wall further than the target shows it
    maze.set_pose(maze.target_xy + [0.0, -2.5], math.pi / 2)  # 2.5 below it, facing up
    assert green_pixels(maze._render()) > 100  # pylint: disable=protected-access


def test_view_depends_on_pose_and_shows_wall_colours():
    env = hrl_envs.make("point_box5", mode="eval", seed=0)
    env.reset()
    views = {}
    for heading, digit in ((math.pi / 2, "1"), (0.0, "2"), (-math.pi / 2, "3"), (math.pi, "4")):
        env.set_pose((0.0, 0.0), heading)
        img = env._render()  # pylint: disable=protected-access
        views[digit] = img
        centre = img[32, 32].astype(float)  # the wall straight ahead, at the horizon
        rgb = np.array(grid.PALETTE[digit]) * 255
        shade = centre.sum() / rgb.sum()
        assert np.allclose(centre, rgb * shade, atol=2.0), (digit, centre)
        assert tuple(img[0, 32]) == raycast.SKY_RGB
        assert img[63, 32, 0] == img[63, 32, 1] == img[63, 32, 2]  # grey floor
    assert len({v.tobytes() for v in views.values()}) == 4
    # a wall slice's height is proportional to 1 / distance
    def wall_rows(x):
        env.set_pose((x, 0.0), 0.0)
        img = env._render()  # pylint: disable=protected-access
        return int(np.all(img[:, 32] == img[32, 32], axis=1).sum())

    focal = 32.0  # pixels: 64 / 2 / tan(45 degrees)
    for x in (1.5, 0.0, -1.5):  # 1.5, 3.0 and 4.5 from the wall
        assert wall_rows(x) == pytest.approx(focal * grid.WALL_HEIGHT / (3.0 - x), abs=1)
    # the depth is the perpendicular one (no fish-eye): a flat wall ahead has one depth
    depth, _ = env._view.wall_depths(0.0, 0.0, 0.0)  # pylint: disable=protected-access
    assert np.allclose(depth[16:48], 3.0)


def test_observation_protocol_and_episode_end():
    env = hrl_envs.make("point_box5", mode="train", seed=0, action_repeat=3)
    assert (env.action_size, env.proprio_size, env.image_shape) == (2, 4, (64, 64, 3))
    assert env.physics is None
    assert env.episode_env_steps == 200 and env.episode_length == 67
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.zeros(2))
    obs = env.reset()
    assert set(obs) == KEYS
    assert obs["is_first"] is True and obs["reward"] == 0.0
    assert obs["proprio"].dtype == np.float32 and obs["proprio"].shape == (4,)
    assert np.array_equal(obs["proprio"], np.zeros(4, np.float32))
    prev = obs["image"]
    rng = np.random.default_rng(0)
    for t in range(1, 68):
        obs = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        img = obs["image"]
        assert img.dtype == np.uint8 and img.shape == (64, 64, 3) and img.flags["C_CONTIGUOUS"]
        assert not np.shares_memory(img, prev)
        prev = img
        assert obs["proprio"].dtype == np.float32 and obs["proprio"].flags["C_CONTIGUOUS"]
        assert isinstance(obs["reward"], float) and obs["reward"] < 0.0
        assert obs["is_first"] is False and obs["is_terminal"] is False
        assert obs["is_last"] is (t == 67)
        assert set(obs["task"]["params"]) == {"target_x", "target_y"}
        assert all(isinstance(v, float) for v in obs["task"]["params"].values())
        assert set(obs) == (KEYS | {"top_down"} if t == 67 else KEYS)
    top = obs["top_down"]
    assert len(top["path"]) == 1 + 200  # after reset + after every env step
    assert np.allclose(top["path"][-1], env.agent_xy())
    assert len(top["walls"]) == 4
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.zeros(2))
    assert env.reset()["is_first"] is True
    env.close()
    env.close()
    with pytest.raises(RuntimeError, match="closed"):
        env.reset()


def test_action_repeat_sums_rewards_and_matches_single_steps():
    a = hrl_envs.make("point_box9", mode="eval", seed=4, action_repeat=1)
    b = hrl_envs.make("point_box9", mode="eval", seed=4, action_repeat=4)
    oa, ob = a.reset(), b.reset()
    assert oa["image"].tobytes() == ob["image"].tobytes()
    a_train = hrl_envs.make("point_box5", mode="train", seed=4, action_repeat=1)
    b_train = hrl_envs.make("point_box5", mode="train", seed=4, action_repeat=4)
    a_train.reset(), b_train.reset()
    rng = np.random.default_rng(4)
    for _ in range(10):
        act = rng.uniform(-1, 1, 2).astype(np.float32)
        for x, y in ((a, b), (a_train, b_train)):
            total = sum(x.step(act)["reward"] for _ in range(4))
            oy = y.step(act)
            assert oy["reward"] == pytest.approx(total, abs=1e-9)
            assert np.array_equal(x.agent_xy(), y.agent_xy()) and x.heading == y.heading
            assert oy["image"].tobytes() == x._render().tobytes()  # pylint: disable=protected-access


def test_action_validation():
    env = hrl_envs.make("point_smaze", mode="eval", seed=0)
    env.reset()
    for bad, match in ((np.zeros(3), "length 2"), (np.zeros((1, 2)), "length 2"),
                       (np.array([np.nan, 0.0]), "NaN"), (np.array([np.inf, 0.0]), "NaN"),
                       (np.array(["a", "b"]), "real numbers"), (np.zeros(1), "length 2")):
        with pytest.raises(ValueError, match=match):
            env.step(bad)
    env.step([5.0, -5.0])  # clipped to [-1, 1]
    assert env.turn_rate == pytest.approx(-DYN.dt * DYN.torque)
    assert env.step(np.array([1, 0], np.int64))["proprio"].dtype == np.float32


def test_proprio_has_no_position_or_target():
    a = hrl_envs.make("point_box5", mode="eval", seed=0)
    b = hrl_envs.make("point_box5", mode="eval", seed=0)
    a.reset(), b.reset()
    a.set_pose((-1.0, 1.0), 0.3, speed=1.0, turn_rate=0.5)
    b.set_pose((1.5, -0.5), 0.3, speed=1.0, turn_rate=0.5)
    oa, ob = a.step(np.array([0.5, 0.5])), b.step(np.array([0.5, 0.5]))
    assert np.allclose(oa["proprio"], ob["proprio"])  # the same motion, anywhere
    assert oa["proprio"][0] == pytest.approx(a.speed) and oa["proprio"][2] == pytest.approx(a.turn_rate)
    assert oa["proprio"][1] == pytest.approx(0.0, abs=1e-9) and oa["proprio"][3] == 0.0


def test_describe_and_eval_suite():
    for name in POINT:
        d = hrl_envs.describe(name)
        assert d["action_size"] == 2 and d["proprio_size"] == 4
        assert d["control_timestep"] == DYN.dt
        assert d["target_epsilon"] == EPS and d["target_radius"] == specs.TARGET_RADIUS
        assert d["dynamics"]["agent_radius"] == DYN.agent_radius
        assert [k for k, _ in d["proprio_layout"]] == ["velocimeter_forward", "velocimeter_left",
                                                       "gyro_yaw", "wall_touch"]
        assert hrl_envs.eval_suite(name) == [{}]
        assert d["layout"] == name.split("_")[1]
        assert all(p["layout"]["type"] == "layout" for p in d["params"].values())
    assert hrl_envs.describe("point_box5")["episode_env_steps"] == {"train": 200, "eval": 500}
    assert hrl_envs.describe("point_box9")["modes"] == ["eval"]
    assert hrl_envs.describe("point_smaze")["episode_env_steps"] == {"eval": 500, "train": 500}
    assert "-||xy - xy_target||" in hrl_envs.describe("point_box5")["reward"]["train"]
    assert "fine-tun" in hrl_envs.describe("point_smaze")["reward"]["train"]


TINY_BOX = """\
# a 5x5 box, all walls white
7777777
7.....7
7.....7
7..P..7
7.....7
7.....7
7777777
"""

TINY_MAZE = """\
# a straight corridor; 'G' must be the corridor-centre cell furthest from 'P'
99999
9...9
9.G.9
9...9
9...9
9...9
9.P.9
99999
"""


def test_custom_box_layout_is_used():
    default = hrl_envs.make("point_box5", mode="eval", seed=0)
    custom = hrl_envs.make("point_box5", mode="eval", seed=0, layout=TINY_BOX)
    assert custom.params["layout"] == TINY_BOX
    od, oc = default.reset(), custom.reset()
    assert od["image"].tobytes() != oc["image"].tobytes()
    white = np.round(np.array(grid.PALETTE["7"]) * 255)
    for heading in (0.0, math.pi / 2, math.pi, -math.pi / 2):
        custom.set_pose((0.0, 0.0), heading)
        centre = custom._render()[32, 32].astype(float)  # pylint: disable=protected-access
        assert np.allclose(centre / centre.max(), white / white.max(), atol=0.02)
    assert custom.layout.wall_colours == frozenset("7")
    assert set(oc["task"]["params"]) == {"target_x", "target_y"}  # floats only


def test_custom_maze_layout_is_used():
    env = hrl_envs.make("point_lmaze", mode="eval", seed=0, layout=TINY_MAZE)
    obs = env.reset()
    assert env.layout.goal == (2, 2) and env.layout.start == (6, 2)
    assert np.allclose(env.target_xy, env.layout.cell_to_xy((2, 2)))
    assert obs["task"]["params"]["target_x"] == pytest.approx(0.0)
    env.set_pose(env.agent_xy(), math.pi / 2)  # straight up the corridor at the goal
    assert green_pixels(env._render()) > 10  # pylint: disable=protected-access


@pytest.mark.parametrize("name,text,match", [
    ("point_box5", "111\n1P.\n111\n",
     r"open cell at row 1, column 2 \(0-based\) is not enclosed: its neighbour at row 1, column 3"),
    ("point_box5", "1111\n1PP1\n1111\n", r"exactly one 'P'.*row 1, column 1; row 1, column 2"),
    ("point_lmaze", TINY_MAZE.replace("G", "."), r"maze task.*'G'.*has none.*row 2, column 2"),
    ("point_box5", TINY_BOX.replace("7.....7\n7..P", "7..G..7\n7..P", 1),
     r"box task.*must have no 'G'.*row 2, column 3"),
    ("point_box5", TINY_BOX.replace("7..P..7", "7..Px.7"), r"unknown character 'x' at row 3, column 4"),
    ("point_box5", "1" * 40 + "\n1" + "." * 38 + "1\n1P" + "." * 37 + "1\n" + "1" * 40,
     r"too big: 40 columns, at most 32.*columns 32 to 39"),
    ("point_box5", 3.0, r"must be the text of a grid"),
])
def test_layout_errors_name_the_place(name, text, match):
    with pytest.raises(ValueError, match=match) as err:
        hrl_envs.make(name, mode="eval", layout=text)
    assert f"parameter 'layout' of task {name!r}" in str(err.value)


def test_custom_box_needs_room_for_a_target():
    with pytest.raises(ValueError, match=r"parameter 'layout' of task 'point_box5': layout "
                                         r"'custom' leaves no place for a target"):
        hrl_envs.make("point_box5", mode="eval", layout="11111\n1...1\n1.P.1\n1...1\n11111\n")
    box4 = "111111\n1....1\n1....1\n1..P.1\n1....1\n111111\n"  # 4x4 open cells: room enough
    env = hrl_envs.make("point_box5", mode="eval", layout=box4)
    env.reset()
    assert np.linalg.norm(env.target_xy - env.agent_xy()) >= navtask.SPAWN_MIN_DIST


def test_set_pose_refuses_a_disc_in_a_wall():
    env = hrl_envs.make("point_box5", mode="eval", seed=0)
    env.reset()
    edge = 2.5 * grid.CELL_SIZE
    env.set_pose((edge - DYN.agent_radius, 0.0), 0.0)  # touching is fine
    with pytest.raises(ValueError, match="overlaps the wall cell at row 3, column 6"):
        env.set_pose((edge - DYN.agent_radius + 0.01, 0.0), 0.0)


def test_wall_faces_are_merged_where_collinear():
    faces = raycast.wall_faces(grid.load_layout("box5"))
    # one face per side, each 5 cells long, on the box's edge lines
    assert sorted(faces["h"]) == [(1, 1, 6, "1"), (6, 1, 6, "3")]
    assert sorted(faces["v"]) == [(1, 1, 6, "4"), (6, 1, 6, "2")]
    lmaze = grid.load_layout("lmaze")
    faces = raycast.wall_faces(lmaze)
    unit_faces = sum(1 for r, c in lmaze.free
                     for nb in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)) if nb in lmaze.walls)
    merged = faces["h"] + faces["v"]
    assert sum(hi - lo for _, lo, hi, _ in merged) == unit_faces
    assert len(merged) < unit_faces / 3
