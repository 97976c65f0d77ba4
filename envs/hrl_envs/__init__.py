"""hrl_envs: the hrl task suite on dm_control, and its numpy point proxy (DESIGN.md section 6).

    env = hrl_envs.make("walker_speed", mode="eval", seed=0, action_repeat=2, v_target=4.0)
    obs = env.reset()            # dict, is_first=True, reward 0.0
    obs = env.step(action)       # action: float32[env.action_size] in [-1, 1]

Each observation is one flat dict with the keys image (uint8 64x64x3), proprio
(float32[P]), reward (float, received on arriving here; summed over
action_repeat), is_first, is_last, is_terminal, task ({"name", "params"}) and
metrics (running per-episode values; complete on is_last).

`TASK_NAMES`, `eval_suite(name)` and `describe(name)` need no physics.
"""

from __future__ import annotations

import os as _os

# Headless rendering by default; must be set before dm_control is imported.
_os.environ.setdefault("MUJOCO_GL", "egl")

from . import specs as _specs  # noqa: E402
from .base import Env  # noqa: E402
from .specs import TASK_NAMES, describe, eval_suite  # noqa: E402

__all__ = ["make", "Env", "TASK_NAMES", "describe", "eval_suite"]


def make(name, mode="train", seed=0, action_repeat=1, **params) -> Env:
    """Build one task env.

    Args:
      name: one of TASK_NAMES.
      mode: "train" or "eval" (see describe(name)["modes"]).
      seed: non-negative int; the same seed gives the same first observation
        and the same sequence of sampled task parameters.
      action_repeat: env steps per agent step (>= 1).
      **params: task parameters, e.g. v_target=2.0 (see describe(name)); floats,
        except a navigation task's optional `layout` (the text of a grid).

    Raises:
      ValueError: unknown name, mode, parameter, out-of-range value, or bad
        action_repeat / seed; the message names what is allowed.
    """
    return _make(name, mode, seed, action_repeat, params)


def _make(name, mode, seed, action_repeat, params, render_size=64) -> Env:
    spec = _specs.get_spec(name)
    mode = _specs.check_mode(spec, mode)
    action_repeat = _specs.check_action_repeat(action_repeat)
    seed = _specs.check_seed(seed)
    params = _specs.check_params(spec, mode, params)
    if spec.kind == "speed":
        from .locomotion import SpeedEnv
        return SpeedEnv(spec, mode, seed, action_repeat, params, render_size=render_size)
    if spec.kind == "point":
        from .point import PointEnv
        return PointEnv(spec, mode, seed, action_repeat, params)  # draws any size on request
    from .navigation import NavEnv
    return NavEnv(spec, mode, seed, action_repeat, params, render_size=render_size)
