"""Task table: names, modes, parameters, sizes, episode lengths, eval suites.

Pure Python, no physics: `describe`, `eval_suite` and argument checks use only
this module (and the layout loader, grid.py), so they are cheap.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from typing import Dict, Mapping, Optional, Tuple

from . import grid

MODES = ("train", "eval")
IMAGE_SHAPE = (64, 64, 3)

# Navigation constants (world units = metres; a grid cell is 1.2).
TARGET_RADIUS = 0.6  # green sphere, resting on the floor (centre at z = radius)
# "Touching": the torso centre's xy within TARGET_EPSILON of the sphere centre's
# xy. 0.9 = sphere radius 0.6 + ant torso radius 0.25 + 0.05 slack, so the
# torso itself reaches the sphere (the legs, about 1 unit long, overlap it).
TARGET_EPSILON = 0.9
NAV_EVAL_FAR_REWARD = -8.0
NAV_EVAL_NEAR_REWARD = -0.5
# The `*_box5_touch` variants' training reward adds this once per touch (each touch
# re-spawns the target). Under the plain -distance reward, touching a target is punished:
# it re-spawns at least 2 m away and the distance closed is given back, so the best policy
# waits beside the target (docs/learning/point_box5_oracle/). With 50 per touch the
# reaching oracle scores +75 per point_box5 episode against -210 for waiting beside it
# and -482 for staying at the centre (scripts/nav_oracle.py --touch-bonus 50).
NAV_TOUCH_BONUS = 50.0
NAV_PHYSICS_TIMESTEP = 0.005
NAV_CONTROL_TIMESTEP = 0.02  # 50 Hz; 3000 env steps = 60 s

# Ant proprio: the walker's proprioception + kinematic + dynamic sensor
# observables, concatenated in this order (what dm_control's maze tasks enable):
ANT_PROPRIO_LAYOUT = (
    ("joints_pos", 8), ("joints_vel", 8), ("body_height", 1),
    ("end_effectors_pos", 12), ("appendages_pos", 12), ("world_zaxis", 3),
    ("bodies_quats", 52), ("bodies_pos", 39),
    ("sensors_gyro", 3), ("sensors_velocimeter", 3),
    ("sensors_accelerometer", 3), ("sensors_touch", 9),
)
ANT_PROPRIO_SIZE = sum(n for _, n in ANT_PROPRIO_LAYOUT)


@dataclasses.dataclass(frozen=True)
class Param:
    lo: float
    hi: float
    required: bool
    default: str = ""  # what happens when it is not given (optional params)


@dataclasses.dataclass(frozen=True)
class LayoutParam:
    """The `layout` parameter of every navigation task: the text of a grid in the
    `layouts/*.txt` format. The one non-float parameter: it is checked by the
    layout loader (grid.parse_layout) and never appears in task['params']."""
    file: str  # the committed layout used when it is not given
    maze: bool  # the grid needs exactly one 'G' (maze) or none (box)
    required: bool = False

    @property
    def default(self) -> str:
        return f"layouts/{self.file}.txt"


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    name: str
    kind: str  # "speed", "nav" (the ant) or "point" (the point proxy)
    modes: Tuple[str, ...]
    params: Mapping[str, Mapping[str, object]]  # mode -> name -> Param | LayoutParam
    action_size: int
    proprio_size: int
    episode_env_steps: Mapping[str, int]  # mode -> env steps per episode
    control_timestep: float
    eval_suite: Tuple[Mapping[str, float], ...]
    reward: Mapping[str, str]  # mode -> description
    observation: str
    notes: str = ""
    layout: Optional[str] = None  # nav: layout file name
    respawn: bool = False  # nav: target re-spawns when touched
    touch_bonus: float = 0.0  # nav train mode: added to the reward on each touch


def _speed_spec(name, body, camera_desc, v_expr, train, evalr, step, suite,
                action_size, control_timestep):
    reward = (f"1 - abs(v - v_target) per env step, v = {v_expr} after the "
              f"physics step; summed over action_repeat")
    return TaskSpec(
        name=name, kind="speed", modes=("train", "eval"),
        params={
            "train": {"v_target": Param(train[0], train[1], False,
                                        f"sampled per episode from U[{train[0]}, {train[1]}] "
                                        "with the env's RNG; if given, fixed for all episodes")},
            "eval": {"v_target": Param(evalr[0], evalr[1], True)},
        },
        action_size=action_size, proprio_size=0,
        episode_env_steps={"train": 1000, "eval": 1000},
        control_timestep=control_timestep,
        eval_suite=tuple({"v_target": float(round(i * step, 10))} for i in range(suite)),
        reward={"train": reward, "eval": reward},
        observation=f"64x64 RGB from {camera_desc}; no proprio",
        notes=(f"dm_control suite {body}; actions in [-1, 1] are mapped affinely "
               "onto the actuators' control ranges; never terminates "
               "(episodes end on the time limit). Metrics: mean_reward, "
               "mean_abs_speed_error, return."),
    )


@dataclasses.dataclass(frozen=True)
class NavBody:
    """What differs between the navigation families (ant, point): the body, its
    sizes, its clock and its episode lengths; the rules (targets, touching,
    rewards, metrics, layouts) are shared (navtask.py)."""
    kind: str  # TaskSpec.kind
    action_size: int
    proprio_size: int
    control_timestep: float
    train_steps: int  # env steps of a box train episode
    eval_steps: int  # env steps of an eval (and of a fine-tuning train) episode
    xy_name: str  # what "xy" is in the reward text
    observation: str
    notes: str


_ANT_BODY = NavBody(
    kind="nav", action_size=8, proprio_size=ANT_PROPRIO_SIZE,
    control_timestep=NAV_CONTROL_TIMESTEP, train_steps=1000, eval_steps=3000,
    xy_name="torso xy",
    observation=("64x64 RGB from the ant's egocentric camera + proprio "
                 f"float32[{ANT_PROPRIO_SIZE}]: " +
                 ", ".join(f"{k}[{n}]" for k, n in ANT_PROPRIO_LAYOUT)),
    notes=("dm_control.locomotion Ant in a walled arena built from "
           "layouts/{layout}.txt (cell 1.2 units); 50 Hz control "
           f"(physics {NAV_PHYSICS_TIMESTEP} s x 4); never terminates."),
)


@dataclasses.dataclass(frozen=True)
class PointDynamics:
    """The point proxy's body: a disc with inertia (units: metres, seconds, radians).

    Per env step of `dt`: v += dt * (thrust * a[0] - linear_damping * v),
    w += dt * (torque * a[1] - angular_damping * w), heading += dt * w, then the disc
    moves dt * v along the heading in sub-steps of at most `max_substep`, each
    resolved per axis against the wall cells (it slides along them); v becomes the
    achieved displacement along the heading / dt (a head-on bump stops it).
    """
    dt: float = 0.1  # s per env step (10 Hz)
    agent_radius: float = 0.25  # the ant torso's radius
    thrust: float = 6.0  # m/s^2 at a[0] = 1
    linear_damping: float = 2.0  # 1/s: top speed thrust / damping = 3 m/s (0.3 m per step)
    torque: float = 12.0  # rad/s^2 at a[1] = 1 (positive: turn left, counter-clockwise)
    angular_damping: float = 4.0  # 1/s: top turn rate 3 rad/s (0.3 rad per step)
    max_substep: float = 0.1  # m: collision sub-step length

    @property
    def top_speed(self) -> float:
        return self.thrust / self.linear_damping

    @property
    def top_turn_rate(self) -> float:
        return self.torque / self.angular_damping


POINT_DYNAMICS = PointDynamics()
# Point proprio: what the ant's velocimeter, gyro and touch sensors would say.
POINT_PROPRIO_LAYOUT = (
    ("velocimeter_forward", 1),  # achieved velocity over the last env step, body frame, m/s
    ("velocimeter_left", 1),  # (non-zero while sliding along a wall)
    ("gyro_yaw", 1),  # turn rate, rad/s, counter-clockwise positive
    ("wall_touch", 1),  # 1.0 if a wall stopped the disc during the last env step
)
POINT_PROPRIO_SIZE = sum(n for _, n in POINT_PROPRIO_LAYOUT)

_POINT_BODY = NavBody(
    kind="point", action_size=2, proprio_size=POINT_PROPRIO_SIZE,
    control_timestep=POINT_DYNAMICS.dt, train_steps=200, eval_steps=500,
    xy_name="disc centre xy",
    observation=("64x64 RGB first-person ray-cast view (64 rays, 90 degree field of "
                 "view, eye 0.7 above the floor) + proprio "
                 f"float32[{POINT_PROPRIO_SIZE}]: " +
                 ", ".join(f"{k}[{n}]" for k, n in POINT_PROPRIO_LAYOUT)),
    notes=("numpy point proxy of the ant task (no MuJoCo): a disc of radius "
           f"{POINT_DYNAMICS.agent_radius} with inertia in the arena of "
           "layouts/{layout}.txt (cell 1.2 units, the ant's world); "
           f"action = (forward thrust, turn torque) in [-1, 1]; {POINT_DYNAMICS.dt} s "
           f"per env step; top speed {POINT_DYNAMICS.top_speed:g} m/s, top turn rate "
           f"{POINT_DYNAMICS.top_turn_rate:g} rad/s; never terminates."),
)


def _nav_spec(name, layout, modes, respawn, desc, body: NavBody, touch_bonus=0.0):
    far, near, eps = NAV_EVAL_FAR_REWARD, NAV_EVAL_NEAR_REWARD, TARGET_EPSILON
    eval_reward = (f"{far} per env step unless touching the target "
                   f"({body.xy_name} within {eps} of the target xy), then {near}")
    rewards = {"eval": eval_reward}
    steps = {"eval": body.eval_steps}
    notes = (body.notes.format(layout=layout) + " "
             "Start heading is random (uniform yaw) every episode. "
             "Metrics: return, targets_reached, success, steps_to_first_reach "
             "(env steps; -1 while not reached). task['params'] carries the "
             "current target's target_x, target_y (not settable). Optional "
             "parameter `layout`: the text of a grid in the layouts/*.txt format "
             "(a string, the one non-float parameter) replacing the committed one.")
    if "train" in modes:
        if respawn:
            rewards["train"] = f"-||xy - xy_target|| per env step ({body.xy_name})"
            if touch_bonus:
                rewards["train"] += (f", plus {touch_bonus:g} on each env step that "
                                     "touches the target (which then re-spawns)")
            steps["train"] = body.train_steps
        else:
            rewards["train"] = eval_reward + " (train mode is for fine-tuning: it uses the eval reward)"
            steps["train"] = body.eval_steps
            notes += (" Train mode exists for fine-tuning and uses the eval reward "
                      f"({far} / {near}) and {body.eval_steps}-step episodes.")
    return TaskSpec(
        name=name, kind=body.kind, modes=modes,
        params={m: {"layout": LayoutParam(layout, maze=not respawn)} for m in modes},
        action_size=body.action_size, proprio_size=body.proprio_size,
        episode_env_steps=steps, control_timestep=body.control_timestep,
        eval_suite=({},), reward=rewards, observation=body.observation,
        notes=desc + " " + notes, layout=layout, respawn=respawn,
        touch_bonus=touch_bonus,
    )


_BOX5 = ("5x5 open box, four wall colours; start at the centre; a green "
         "target at a random free position re-spawns elsewhere when touched.")
_NAV_TASKS = (  # (suffix, layout, modes, target re-spawns, description)
    ("box5", "box5", ("train", "eval"), True, _BOX5),
    ("box9", "box9", ("eval",), True,
     "9x9 open box, the same four wall colours; start at the centre; "
     "the target re-spawns when touched."),
    ("lmaze", "lmaze", ("eval",), False,
     "L maze (one corner, six wall colours); fixed start at one end, "
     "fixed target at the corridor-centre cell furthest by path; the "
     "target does not re-spawn."),
    ("smaze", "smaze", ("eval", "train"), False,
     "S maze (two corners, eight wall colours); fixed start at one end, "
     "fixed target at the corridor-centre cell furthest by path; the "
     "target does not re-spawn."),
)
# box5 with a training reward that pays for reaching (NAV_TOUCH_BONUS per touch); the
# same layout, eval mode and metrics as box5.
_TOUCH_VARIANT = ("box5_touch", "box5", ("train", "eval"), True,
                  _BOX5 + f" Train reward: box5's plus {NAV_TOUCH_BONUS:g} per touch.")

_SPECS = (
    _speed_spec("walker_speed", "walker (walker-walk physics)", "camera 0 ('side')",
                "physics.horizontal_velocity()", (1.0, 3.0), (0.0, 8.0), 1.0, 9,
                action_size=6, control_timestep=0.025),
    _speed_spec("quadruped_speed", "quadruped (quadruped-run physics)",
                "camera 2 ('y', the zoomed DMC pixel camera)",
                "physics.torso_velocity()[0]", (0.5, 1.5), (0.0, 5.0), 0.5, 11,
                action_size=12, control_timestep=0.02),
    *(_nav_spec(f"ant_{suffix}", *rest, body=_ANT_BODY) for suffix, *rest in _NAV_TASKS),
    *(_nav_spec(f"point_{suffix}", *rest, body=_POINT_BODY) for suffix, *rest in _NAV_TASKS),
    *(_nav_spec(f"{family}_{_TOUCH_VARIANT[0]}", *_TOUCH_VARIANT[1:], body=body,
                touch_bonus=NAV_TOUCH_BONUS)
      for family, body in (("ant", _ANT_BODY), ("point", _POINT_BODY))),
)

SPECS: Dict[str, TaskSpec] = {s.name: s for s in _SPECS}
TASK_NAMES: Tuple[str, ...] = tuple(SPECS)


def get_spec(name) -> TaskSpec:
    if not isinstance(name, str) or name not in SPECS:
        raise ValueError(f"unknown task {name!r}; known: {', '.join(TASK_NAMES)}")
    return SPECS[name]


def check_mode(spec: TaskSpec, mode) -> str:
    if mode not in spec.modes:
        what = "mode" if mode in MODES else "unknown mode"
        raise ValueError(
            f"{what} {mode!r} is not allowed for task {spec.name!r}; "
            f"allowed modes: {', '.join(spec.modes)}")
    return mode


def _range(p: Param) -> str:
    return f"[{p.lo:g}, {p.hi:g}]"


def check_params(spec: TaskSpec, mode: str, params: Mapping) -> Dict[str, object]:
    """The checked parameters: floats, and the `layout` text as given (a str)."""
    allowed = spec.params[mode]
    names = ", ".join(allowed) if allowed else "none"
    out = {}
    for key, value in params.items():
        if key not in allowed:
            raise ValueError(
                f"unknown parameter {key!r} for task {spec.name!r} in {mode} mode; "
                f"allowed parameters: {names}")
        p = allowed[key]
        if isinstance(p, LayoutParam):
            out[key] = _check_layout(spec, p, value)
            continue
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise ValueError(
                f"parameter {key!r} must be a number in {_range(p)}, got {value!r}")
        v = float(value)
        if not math.isfinite(v) or not (p.lo <= v <= p.hi):
            raise ValueError(
                f"{key}={value!r} is outside the allowed range {_range(p)} "
                f"for task {spec.name!r} in {mode} mode")
        out[key] = v
    for key, p in allowed.items():
        if p.required and key not in out:
            raise ValueError(
                f"task {spec.name!r} in {mode} mode requires parameter {key!r} "
                f"(allowed range {_range(p)})")
    return out


def _check_layout(spec: TaskSpec, p: LayoutParam, value) -> str:
    if not isinstance(value, str):
        raise ValueError(
            f"parameter 'layout' of task {spec.name!r} must be the text of a grid in the "
            f"layouts/*.txt format (a str), got {type(value).__name__} {value!r}")
    try:
        grid.task_layout(p.file, value, p.maze)
    except ValueError as e:
        raise ValueError(f"parameter 'layout' of task {spec.name!r}: {e}") from None
    return value


def check_action_repeat(action_repeat) -> int:
    if (isinstance(action_repeat, bool) or not isinstance(action_repeat, numbers.Integral)
            or action_repeat < 1):
        raise ValueError(f"action_repeat must be an integer >= 1, got {action_repeat!r}")
    return int(action_repeat)


def check_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    return int(seed)


def generator_seed(seed: int):
    """What seeds an env's ``np.random.RandomState``: the seed itself below 2**32 (the
    Mersenne Twister's own seed range; every result so far used such seeds), else its
    little-endian 32-bit words (``init_by_array``), so that any seed a job may have (up to
    2**63 - 1, plus env and actor offsets) gives its own stream instead of numpy's
    "Seed must be between 0 and 2**32 - 1" in the actor."""
    if seed < 2**32:
        return seed
    words = []
    while seed:
        words.append(seed & 0xFFFFFFFF)
        seed >>= 32
    return words


def episode_length(spec: TaskSpec, mode: str, action_repeat: int) -> int:
    """Agent steps per episode: ceil(env steps / action_repeat)."""
    n = spec.episode_env_steps[mode]
    return -(-n // action_repeat)


def eval_suite(name) -> list:
    spec = get_spec(name)
    return [dict(p) for p in spec.eval_suite]


def _describe_param(p) -> dict:
    if isinstance(p, LayoutParam):
        return {"type": "layout", "required": p.required, "default": p.default,
                "maze": p.maze}
    return {"range": [p.lo, p.hi], "required": p.required,
            **({"default": p.default} if p.default else {})}


def describe(name) -> dict:
    spec = get_spec(name)
    params = {}
    for mode in spec.modes:
        params[mode] = {k: _describe_param(p) for k, p in spec.params[mode].items()}
    out = {
        "name": spec.name,
        "modes": list(spec.modes),
        "params": params,
        "action_size": spec.action_size,
        "proprio_size": spec.proprio_size,
        "image_shape": IMAGE_SHAPE,
        "episode_env_steps": dict(spec.episode_env_steps),
        "episode_length": {m: episode_length(spec, m, 1) for m in spec.modes},
        "control_timestep": spec.control_timestep,
        "reward": dict(spec.reward),
        "observation": spec.observation,
        "eval_suite": eval_suite(name),
        "notes": spec.notes,
    }
    if spec.layout is not None:
        out["target_epsilon"] = TARGET_EPSILON
        out["target_radius"] = TARGET_RADIUS
        out["layout"] = spec.layout
        out["target_respawns"] = spec.respawn
        out["train_touch_bonus"] = spec.touch_bonus
    if spec.kind == "point":
        out["dynamics"] = dataclasses.asdict(POINT_DYNAMICS)
        out["proprio_layout"] = [list(item) for item in POINT_PROPRIO_LAYOUT]
    return out
