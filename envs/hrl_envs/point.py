"""point_box5, point_box9, point_lmaze, point_smaze: a fast numpy proxy of the ant tasks.

A disc with inertia (specs.PointDynamics) in the ant tasks' arenas and world units, seen
through a ray-cast first-person view (raycast.py). The navigation rules (targets,
touching, rewards, metrics, layouts) are the ant tasks' own (navtask.py); no MuJoCo.

Collisions: the disc moves in sub-steps of at most `max_substep`, each split into an x
move and then a y move; each axis move stops where the disc would first touch a solid
cell (wall or void), found exactly (disc against square, corners included) among the
cells the move sweeps. So the disc never overlaps a wall and slides along it.
"""

from __future__ import annotations

import math

import numpy as np

from . import base, navtask, raycast, specs, topview

_BACK_OFF = 1e-9  # a stopped axis move ends this far short of the contact
_CONTACT_TOL = 1e-7  # a contact this far behind the start of a move still stops it


class PointEnv(navtask.NavTask):
    """The point body of the navigation rules."""

    def __init__(self, spec, mode, seed, action_repeat, params):
        super().__init__(spec, mode, seed, action_repeat, params)
        self.dynamics = specs.POINT_DYNAMICS
        lay = self.layout
        self._solid = [[(r, c) not in lay.free for c in range(lay.width)]
                       for r in range(lay.height)]
        s = self._scale
        self._x_edges = [(c - lay.width / 2.0) * s for c in range(lay.width + 1)]
        self._y_edges = [(lay.height / 2.0 - r) * s for r in range(lay.height + 1)]
        self._view = raycast.FirstPersonView(lay, base.IMAGE_SIZE, s)
        self.x = self.y = self.heading = 0.0
        self.speed = self.turn_rate = 0.0
        self._vel_body = (0.0, 0.0)
        self._wall_touch = False

    @property
    def physics(self):
        return None  # no physics engine: the state is x, y, heading, speed, turn_rate

    def _xy_pair(self):
        return (self.x, self.y)

    def set_pose(self, xy, heading, speed=0.0, turn_rate=0.0):
        """Put the disc at xy, for tests and pictures; ValueError if it overlaps a wall."""
        x, y = float(xy[0]), float(xy[1])
        radius = self.dynamics.agent_radius
        for r in self._row_range(y - radius, y + radius):
            for c in self._col_range(x - radius, x + radius):
                if self._solid[r][c] and math.hypot(
                        max(self._x_edges[c] - x, x - self._x_edges[c + 1], 0.0),
                        max(self._y_edges[r + 1] - y, y - self._y_edges[r], 0.0)) < radius:
                    raise ValueError(f"{self.name}: a disc at {(x, y)} overlaps the wall cell "
                                     f"at row {r}, column {c} (0-based)")
        self.x, self.y = x, y
        self.heading = float(heading)
        self.speed, self.turn_rate = float(speed), float(turn_rate)
        self._vel_body = (0.0, 0.0)
        self._wall_touch = False

    def _start_body(self, xy, yaw, target_xy):
        self.set_pose(xy, yaw)

    def _show_target(self, xy):
        pass  # the view reads target_xy at every render

    # -- dynamics -----------------------------------------------------------
    def _move_body(self, action):
        d = self.dynamics
        thrust, torque = float(action[0]), float(action[1])
        self.speed += d.dt * (d.thrust * thrust - d.linear_damping * self.speed)
        self.turn_rate += d.dt * (d.torque * torque - d.angular_damping * self.turn_rate)
        self.heading = math.remainder(self.heading + d.dt * self.turn_rate, 2 * math.pi)
        ux, uy = math.cos(self.heading), math.sin(self.heading)
        distance = self.speed * d.dt
        n = max(1, math.ceil(abs(distance) / d.max_substep))
        step = distance / n
        x0, y0 = x, y = self.x, self.y
        touched = False
        for _ in range(n):
            x, hit_x = self._move_axis(x, y, step * ux, 0)
            y, hit_y = self._move_axis(x, y, step * uy, 1)
            touched = touched or hit_x or hit_y
        self.x, self.y = x, y
        moved_x, moved_y = x - x0, y - y0
        forward = (moved_x * ux + moved_y * uy) / d.dt
        left = (-moved_x * uy + moved_y * ux) / d.dt
        self.speed = forward  # a wall takes the blocked part of the motion away
        self._vel_body = (forward, left)
        self._wall_touch = touched

    def _move_axis(self, x, y, delta, axis):
        """(new coordinate along `axis` (0: x, 1: y), stopped by a wall?) after moving
        `delta` along it from (x, y)."""
        if delta == 0.0:
            return (x, y)[axis], False
        radius = self.dynamics.agent_radius
        a, b = (x, y) if axis == 0 else (y, x)
        goal = a + delta
        lo, hi = min(a, goal) - radius, max(a, goal) + radius
        if axis == 0:
            cols = self._col_range(lo, hi)
            rows = self._row_range(b - radius, b + radius)
        else:
            rows = self._row_range(lo, hi)
            cols = self._col_range(b - radius, b + radius)
        limit = goal
        for r in rows:
            solid_row = self._solid[r]
            y_lo, y_hi = self._y_edges[r + 1], self._y_edges[r]
            for c in cols:
                if not solid_row[c]:
                    continue
                x_lo, x_hi = self._x_edges[c], self._x_edges[c + 1]
                a_lo, a_hi, b_lo, b_hi = ((x_lo, x_hi, y_lo, y_hi) if axis == 0
                                          else (y_lo, y_hi, x_lo, x_hi))
                gap = max(b_lo - b, b - b_hi, 0.0)
                if gap >= radius:
                    continue
                reach = math.sqrt(radius * radius - gap * gap)
                if delta > 0:
                    edge = a_lo - reach
                    if a - _CONTACT_TOL <= edge < limit:
                        limit = edge
                else:
                    edge = a_hi + reach
                    if limit < edge <= a + _CONTACT_TOL:
                        limit = edge
        if limit == goal:
            return goal, False
        if delta > 0:
            return max(a, limit - _BACK_OFF), True
        return min(a, limit + _BACK_OFF), True

    def _col_range(self, x_lo, x_hi):
        w, s = self.layout.width, self._scale
        c0 = max(0, int(math.floor(x_lo / s + w / 2.0)))
        c1 = min(w - 1, int(math.floor(x_hi / s + w / 2.0)))
        return range(c0, c1 + 1)

    def _row_range(self, y_lo, y_hi):
        h, s = self.layout.height, self._scale
        r0 = max(0, int(math.floor(-y_hi / s + h / 2.0)))
        r1 = min(h - 1, int(math.floor(-y_lo / s + h / 2.0)))
        return range(r0, r1 + 1)

    # -- observation --------------------------------------------------------
    def _render(self):
        return self._view.render(self.x, self.y, self.heading, self.target_xy)

    def render_view(self, size):
        view = raycast.FirstPersonView(self.layout, size, self._scale)
        return base.to_image(view.render(self.x, self.y, self.heading, self.target_xy))

    def render_top(self, size):
        return topview.draw_top(self.layout, size, (self.x, self.y), self.heading,
                                self.target_xy, self.dynamics.agent_radius, self._scale)

    def _proprio(self):
        forward, left = self._vel_body
        return np.array([forward, left, self.turn_rate, float(self._wall_touch)], np.float32)
