"""The rules every navigation task shares, whatever its body (the ant, the point disc).

A layout (committed file or the `layout` parameter), the start pose (the layout's `P`,
a uniformly random heading), the target (the maze's `G`, or a random free spot that
re-spawns when touched), touching, the rewards, the metrics and the top-down record of
the episode. A body subclass implements four hooks: `_xy_pair`, `_start_body`,
`_move_body` and `_show_target`, plus the rendering and proprio of `base.Env`.
"""

from __future__ import annotations

import math
from abc import abstractmethod
from typing import Tuple

import numpy as np

from . import base, grid, specs

# A (re-)spawned box target: its disc clear of the walls by 0.15 ...
SPAWN_WALL_MARGIN = specs.TARGET_RADIUS + 0.15
# ... and at least this far from the agent's centre.
SPAWN_MIN_DIST = 2.0
_SPAWN_TRIES = 10000
_SPAWN_CHECK_LATTICE = 8  # points per cell side when checking a custom box can spawn


def _box_distances(xy: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Distance from each point (N, 2) to the nearest of the boxes (B, 4: cx, cy, hx, hy)."""
    d = np.abs(xy[:, None, :] - boxes[None, :, :2]) - boxes[None, :, 2:]
    return np.linalg.norm(np.maximum(d, 0.0), axis=-1).min(axis=1)


class NavTask(base.Env):
    """Targets, touching, rewards and metrics of the navigation tasks."""

    def __init__(self, spec, mode, seed, action_repeat, params):
        super().__init__(spec, mode, seed, action_repeat, params)
        self.layout = grid.task_layout(spec.layout, params.get("layout"), not spec.respawn)
        self._scale = grid.CELL_SIZE
        self._respawn = spec.respawn
        self._eval_reward = not (mode == "train" and spec.respawn)
        self._touch_bonus = 0.0 if self._eval_reward else spec.touch_bonus
        self._wall_boxes = grid.world_wall_boxes(self.layout, self._scale)
        self._wall_box_array = np.array(self._wall_boxes, dtype=np.float64)
        self._free_cells = sorted(self.layout.free)
        self.start_xy = np.array(self.layout.cell_to_xy(self.layout.start, self._scale))
        self.target_xy = np.zeros(2)
        if self._respawn:
            self._check_spawnable()
        self._reset_counters()

    # -- body hooks ---------------------------------------------------------
    @abstractmethod
    def _xy_pair(self) -> Tuple[float, float]:
        """The body's centre (x, y) (the ant's torso, the point's disc)."""

    @abstractmethod
    def _start_body(self, xy, yaw: float, target_xy) -> None:
        """Put the body at rest at `xy` facing `yaw`, with the target at `target_xy`."""

    @abstractmethod
    def _move_body(self, action: np.ndarray) -> None:
        """Advance the body one env step under `action`."""

    @abstractmethod
    def _show_target(self, xy) -> None:
        """The target moved to `xy` during an episode (a re-spawn)."""

    # -- rules --------------------------------------------------------------
    def agent_xy(self) -> np.ndarray:
        return np.array(self._xy_pair())

    def target_distance(self) -> float:
        x, y = self._xy_pair()
        return math.hypot(x - self.target_xy[0], y - self.target_xy[1])

    def _top_down(self):
        return {
            "path": list(self._path),
            "targets": list(self._targets),
            "walls": [tuple(float(v) for v in box) for box in self._wall_boxes],
        }

    def _reset_counters(self):
        self._return = 0.0
        self._reached = 0
        self._first_reach = -1
        self._touching = False
        self._n = 0

    def _spawn_ok(self, x, y, avoid_xy) -> bool:
        if math.hypot(x - avoid_xy[0], y - avoid_xy[1]) < SPAWN_MIN_DIST:
            return False
        return _box_distances(np.array([[x, y]]), self._wall_box_array)[0] >= SPAWN_WALL_MARGIN

    def _sample_target(self, avoid_xy):
        """A uniform random point on open floor, clear of walls and of `avoid_xy`."""
        half = self._scale / 2
        for _ in range(_SPAWN_TRIES):
            cell = self._free_cells[self._rng.randint(len(self._free_cells))]
            cx, cy = self.layout.cell_to_xy(cell, self._scale)
            x = cx + self._rng.uniform(-half, half)
            y = cy + self._rng.uniform(-half, half)
            if self._spawn_ok(x, y, avoid_xy):
                return (x, y)
        raise RuntimeError(
            f"{self.name}: could not place a target {SPAWN_MIN_DIST} from the agent at "
            f"{tuple(avoid_xy)} and {SPAWN_WALL_MARGIN} from the walls in "
            f"{_SPAWN_TRIES} tries; the layout is too narrow there")

    def _check_spawnable(self):
        """Refuse (ValueError) a box layout where no target can spawn for the start."""
        half = self._scale / 2
        offsets = (np.arange(_SPAWN_CHECK_LATTICE) + 0.5) / _SPAWN_CHECK_LATTICE * 2 - 1
        ox, oy = np.meshgrid(offsets * half, offsets * half)
        centres = np.array([self.layout.cell_to_xy(c, self._scale) for c in self._free_cells])
        pts = (centres[:, None, :] + np.stack([ox.ravel(), oy.ravel()], -1)[None]).reshape(-1, 2)
        ok = ((np.linalg.norm(pts - self.start_xy, axis=1) >= SPAWN_MIN_DIST)
              & (_box_distances(pts, self._wall_box_array) >= SPAWN_WALL_MARGIN))
        if not ok.any():
            source = ("parameter 'layout' of " if "layout" in self.params else "") + "task"
            raise ValueError(
                f"{source} {self.name!r}: layout {self.layout.name!r} leaves no place for a "
                f"target at least {SPAWN_MIN_DIST} from the start 'P' at row "
                f"{self.layout.start[0]}, column {self.layout.start[1]} (0-based) and "
                f"{SPAWN_WALL_MARGIN} from the walls; make the box larger")

    def _reset_episode(self):
        yaw = self._rng.uniform(0.0, 2 * math.pi)
        if self.layout.goal is not None:
            target = self.layout.cell_to_xy(self.layout.goal, self._scale)
        else:
            target = self._sample_target(self.start_xy)
        self.target_xy = np.array(target, dtype=np.float64)
        self._start_body(self.start_xy, yaw, self.target_xy)
        self._reset_counters()
        self._path = [self._xy_pair()]
        self._targets = [(float(target[0]), float(target[1]))]

    def _env_step(self, action):
        self._move_body(action)
        self._n += 1
        x, y = self._xy_pair()
        self._path.append((x, y))
        dist = math.hypot(x - self.target_xy[0], y - self.target_xy[1])
        touching = dist < specs.TARGET_EPSILON
        if self._eval_reward:
            reward = specs.NAV_EVAL_NEAR_REWARD if touching else specs.NAV_EVAL_FAR_REWARD
        else:
            reward = -dist + (self._touch_bonus if touching else 0.0)
        self._return += reward
        if touching:
            if self._first_reach < 0:
                self._first_reach = self._n
            if self._respawn:
                self._reached += 1
                self.target_xy = np.array(self._sample_target((x, y)), np.float64)
                self._show_target(self.target_xy)
                self._targets.append((float(self.target_xy[0]), float(self.target_xy[1])))
                touching = False
            elif not self._touching:
                self._reached += 1  # mazes: arrivals (entries into the epsilon disc)
        self._touching = touching
        return reward

    def _task_params(self):
        return {"target_x": float(self.target_xy[0]), "target_y": float(self.target_xy[1])}

    def _metrics(self):
        return {
            "return": self._return,
            "targets_reached": float(self._reached),
            "success": 1.0 if self._first_reach >= 0 else 0.0,
            "steps_to_first_reach": float(self._first_reach),
        }
