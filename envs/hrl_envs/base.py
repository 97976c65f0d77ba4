"""The Env protocol shared by all tasks (the Rust actor calls exactly this)."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Dict, Optional

import numpy as np

from . import specs

IMAGE_SIZE = 64


def fast_render_settings(physics, size: int = IMAGE_SIZE) -> None:
    """Cheap visuals; must run before the physics' first render.

    No shadows, no multisampling, and an offscreen buffer of the image size.
    `size` larger than 64 is for the pictures tool only.
    """
    physics.model.vis.quality.shadowsize = 0
    physics.model.vis.quality.offsamples = 0
    physics.model.vis.global_.offwidth = size
    physics.model.vis.global_.offheight = size


def to_image(pixels) -> np.ndarray:
    """A fresh, C-contiguous uint8 (64, 64, 3) copy of a render."""
    return np.array(pixels, dtype=np.uint8, order="C", copy=True)


class Env(ABC):
    """One task instance. See `hrl_envs.make`.

    Attributes: name, mode, action_size, proprio_size, image_shape,
    episode_length (agent steps), action_repeat, seed, physics.
    A task subclass implements the abstract hooks below; Python refuses to
    build one that misses any.
    """

    def __init__(self, spec: specs.TaskSpec, mode: str, seed: int,
                 action_repeat: int, params: Dict[str, float]):
        self.spec = spec
        self.name = spec.name
        self.mode = mode
        self.seed = seed
        self.action_repeat = action_repeat
        self.action_size = spec.action_size
        self.proprio_size = spec.proprio_size
        self.image_shape = specs.IMAGE_SHAPE
        self.episode_env_steps = spec.episode_env_steps[mode]
        self.episode_length = specs.episode_length(spec, mode, action_repeat)
        self.params = dict(params)
        # One generator per env for everything the task samples (targets,
        # start heading); the physics' own initial-state noise gets a seed
        # drawn from it once.
        self._rng = np.random.RandomState(specs.generator_seed(seed))
        self._started = False
        self._done = False
        self._closed = False
        self._env_steps = 0
        self._agent_steps = 0

    # -- subclass hooks ----------------------------------------------------
    @abstractmethod
    def _reset_episode(self) -> None:
        ...

    @abstractmethod
    def _env_step(self, action: np.ndarray) -> float:
        """Advance one env (control) step; return its reward."""

    @abstractmethod
    def _render(self) -> np.ndarray:
        ...

    def _proprio(self) -> np.ndarray:
        return np.zeros((0,), np.float32)

    @abstractmethod
    def _task_params(self) -> Dict[str, float]:
        ...

    @abstractmethod
    def _metrics(self) -> Dict[str, float]:
        ...

    def _top_down(self) -> Optional[dict]:
        """What a top-down plot of the finished episode needs, for tasks that have a floor
        plan (navigation): `path` ([x, y] of the torso (ant) or disc (point) after reset
        and after every env step), `targets` (each target's [x, y], in the order they
        appeared) and `walls` ([cx, cy, half_x, half_y] boxes). None for tasks without
        one."""
        return None

    @property
    @abstractmethod
    def physics(self):
        """The dm_control physics of this task; None for the point tasks (numpy only)."""

    # -- protocol ------------------------------------------------------------
    def reset(self) -> dict:
        if self._closed:
            raise RuntimeError(f"{self.name}: the env is closed")
        self._reset_episode()
        self._started = True
        self._done = False
        self._env_steps = 0
        self._agent_steps = 0
        return self._obs(0.0, is_first=True, is_last=False, is_terminal=False)

    def step(self, action) -> dict:
        if self._closed:
            raise RuntimeError(f"{self.name}: the env is closed")
        if not self._started:
            raise RuntimeError(f"{self.name}: step() called before reset(); call reset() first")
        if self._done:
            raise RuntimeError(
                f"{self.name}: the episode is over (the last step had is_last=True); "
                "call reset() before step()")
        a = np.asarray(action)
        if a.shape != (self.action_size,):
            raise ValueError(
                f"{self.name}: action must be a 1-D array of length {self.action_size}, "
                f"got shape {a.shape}")
        if a.dtype.kind not in "iuf":  # signed, unsigned, floating: the real numbers
            raise ValueError(f"{self.name}: action must be real numbers, got dtype {a.dtype}")
        a = a.astype(np.float32)
        if not np.isfinite(a).all():
            raise ValueError(f"{self.name}: action contains NaN or infinity: {a}")
        a = np.minimum(np.maximum(a, -1.0, dtype=np.float32), 1.0, dtype=np.float32)
        reward = 0.0
        n = min(self.action_repeat, self.episode_env_steps - self._env_steps)
        for _ in range(n):
            reward += float(self._env_step(a))
            self._env_steps += 1
        self._agent_steps += 1
        is_last = self._env_steps >= self.episode_env_steps
        self._done = is_last
        return self._obs(reward, is_first=False, is_last=is_last, is_terminal=False)

    def _obs(self, reward, is_first, is_last, is_terminal) -> dict:
        image = to_image(self._render())
        assert image.shape == self.image_shape, image.shape
        proprio = np.ascontiguousarray(self._proprio(), dtype=np.float32)
        obs = {
            "image": image,
            "proprio": proprio,
            "reward": float(reward),
            "is_first": bool(is_first),
            "is_last": bool(is_last),
            "is_terminal": bool(is_terminal),
            "task": {"name": self.name, "params": dict(self._task_params())},
            "metrics": {k: float(v) for k, v in self._metrics().items()},
        }
        if is_last:
            top_down = self._top_down()
            if top_down is not None:
                obs["top_down"] = top_down
        return obs

    def close(self) -> None:
        """Free the physics and its rendering context (if any); the env is unusable after."""
        if not self._closed:
            self._closed = True
            free = getattr(self.physics, "free", None)
            if free is not None:
                free()

    def __repr__(self) -> str:
        return (f"<hrl_envs.Env {self.name} mode={self.mode} seed={self.seed} "
                f"action_repeat={self.action_repeat} params={self.params}>")
