"""Ant navigation tasks: dm_control.locomotion Ant in walled text-grid arenas.

The arena is built here (not with labmaze): one solid-coloured box geom per
merged run of wall cells, a checkered ground plane (one square per cell),
black slabs over void cells, a non-colliding green target sphere on a
mocap body, and a top-down camera for the pictures. The env drives the
compiled physics directly (no composer.Environment): set the ant's controls,
step the physics 4 x 5 ms, then measure. Targets, touching, rewards and metrics
are the shared navigation rules (navtask.py).
"""

from __future__ import annotations

import math

import numpy as np

from . import base, grid, navtask, specs

_TOP_CAMERA_HEIGHT = 40.0
_N_SUB_STEPS = int(round(specs.NAV_CONTROL_TIMESTEP / specs.NAV_PHYSICS_TIMESTEP))


def _build_arena(layout, scale=grid.CELL_SIZE):
    """A composer Arena entity for `layout`, plus the target's mocap body."""
    from dm_control import composer

    class GridArena(composer.Arena):
        def _build(self, name="arena"):
            super()._build(name=name)
            root = self._mjcf_root
            root.visual.map.znear = 0.005  # times the model extent
            root.asset.add("texture", type="skybox", name="skybox", builtin="gradient",
                           rgb1=[0.4, 0.6, 0.8], rgb2=[0.0, 0.0, 0.0],
                           width=100, height=100)
            # Lighting kept below saturation so that the wall colours stay
            # distinct (top faces: ambient + headlight + sun < 1).
            root.visual.headlight.ambient = [0.35, 0.35, 0.35]
            root.visual.headlight.diffuse = [0.45, 0.45, 0.45]
            root.visual.headlight.specular = [0.0, 0.0, 0.0]
            root.worldbody.add("light", name="sun", directional=True, castshadow=False,
                               pos=[0, 0, 20], dir=[0.3, 0.5, -1],
                               diffuse=[0.2, 0.2, 0.2], specular=[0, 0, 0])
            w, h = layout.width * scale, layout.height * scale
            # The ground: one plane over the whole grid, collision and floor in
            # one, with a checker of one square per cell (a 2x2 checker texture
            # repeated width/2 x height/2 times, edge to edge).
            floor_tex = root.asset.add(
                "texture", name="floor", type="2d", builtin="checker",
                rgb1=[0.30, 0.30, 0.30], rgb2=[0.50, 0.50, 0.50], width=64, height=64)
            floor_mat = root.asset.add("material", name="floor", texture=floor_tex,
                                       texrepeat=[layout.width / 2, layout.height / 2],
                                       specular=0.0)
            root.worldbody.add("geom", name="ground", type="plane", material=floor_mat,
                               size=[w / 2, h / 2, 0.5])
            # Void cells (outside the arena, never reachable or visible to the
            # ant) get a thin black non-colliding slab: black in the top view.
            for i, (r, c0, c1) in enumerate(grid.void_runs(layout)):
                x0, y = layout.cell_to_xy((r, c0), scale)
                x1, _ = layout.cell_to_xy((r, c1), scale)
                root.worldbody.add(
                    "geom", name=f"void_{i}", type="box", rgba=[0, 0, 0, 1],
                    pos=[(x0 + x1) / 2, y, 0.01],
                    size=[(x1 - x0 + scale) / 2, scale / 2, 0.01],
                    contype=0, conaffinity=0)
            mats = {}
            for digit in sorted(layout.wall_colours):
                mats[digit] = root.asset.add(
                    "material", name=f"wall_{digit}",
                    rgba=list(grid.PALETTE[digit]) + [1.0], specular=0.0)
            for i, (digit, r0, c0, r1, c1) in enumerate(grid.wall_boxes(layout)):
                xa, ya = layout.cell_to_xy((r0, c0), scale)
                xb, yb = layout.cell_to_xy((r1, c1), scale)
                root.worldbody.add(
                    "geom", name=f"wall{digit}_{i}", type="box", material=mats[digit],
                    pos=[(xa + xb) / 2, (ya + yb) / 2, grid.WALL_HEIGHT / 2],
                    size=[(abs(xb - xa) + scale) / 2, (abs(yb - ya) + scale) / 2,
                          grid.WALL_HEIGHT / 2])
            target = root.worldbody.add("body", name="target", mocap=True,
                                        pos=[0, 0, specs.TARGET_RADIUS])
            target.add("geom", name="target", type="sphere", size=[specs.TARGET_RADIUS],
                       rgba=[0.05, 0.75, 0.05, 1.0], contype=0, conaffinity=0)
            # Top view (made orthographic after compiling: dm_control's MJCF
            # schema lacks the attribute).
            root.worldbody.add("camera", name="top", pos=[0, 0, _TOP_CAMERA_HEIGHT],
                               xyaxes=[1, 0, 0, 0, 1, 0], fovy=30)
            root.option.timestep = specs.NAV_PHYSICS_TIMESTEP

    return GridArena()


class NavEnv(navtask.NavTask):
    """The ant body of the navigation rules (navtask.py)."""

    def __init__(self, spec, mode, seed, action_repeat, params, render_size=base.IMAGE_SIZE):
        super().__init__(spec, mode, seed, action_repeat, params)
        from dm_control import mjcf
        from dm_control.locomotion.walkers import ant

        self._arena = _build_arena(self.layout, self._scale)
        self._walker = ant.Ant()
        frame = self._arena.attach(self._walker)
        self._walker.create_root_joints(frame)
        self._physics = mjcf.Physics.from_mjcf_model(self._arena.mjcf_model)
        base.fast_render_settings(self._physics, render_size)
        p = self._physics
        self._torso = p.bind(self._walker.root_body)
        self._actuators = p.bind(self._walker.actuators)
        self._ego_cam = p.model.name2id(self._walker.egocentric_camera.full_identifier, "camera")
        self._top_cam = p.model.name2id("top", "camera")
        # orthographic: fovy is then the visible height in world units
        if hasattr(p.model, "cam_projection"):  # mujoco >= 3.3
            p.model.cam_projection[self._top_cam] = 1  # mjPROJ_ORTHOGRAPHIC
        else:
            p.model.cam_orthographic[self._top_cam] = 1
        p.model.cam_fovy[self._top_cam] = 1.04 * self._scale * max(
            self.layout.width, self.layout.height)
        self._mocap = p.model.body_mocapid[p.model.name2id("target", "body")]
        obs = self._walker.observables
        self._proprio_fns = []
        obs_rng = np.random.RandomState(0)  # only the touch corruptor takes one; it ignores it
        for o in obs.proprioception + obs.kinematic_sensors + obs.dynamic_sensors:
            fn = o.observation_callable(p, obs_rng)
            if np.size(fn()) > 0:
                self._proprio_fns.append(fn)
        size = sum(np.size(fn()) for fn in self._proprio_fns)
        assert size == self.proprio_size, (size, self.proprio_size)

    @property
    def physics(self):
        return self._physics

    @property
    def walker(self):
        return self._walker

    def torso_xy(self) -> np.ndarray:
        return np.array(self._torso.xpos[:2])

    def _xy_pair(self):
        x, y = self._torso.xpos[:2]
        return (float(x), float(y))

    def _write_mocap(self, xy):
        self._physics.data.mocap_pos[self._mocap] = [xy[0], xy[1], specs.TARGET_RADIUS]

    def _start_body(self, xy, yaw, target_xy):
        quat = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
        p = self._physics
        with p.reset_context():  # mj_resetData on entry, mj_forward on exit
            self._walker.set_pose(p, position=[xy[0], xy[1], 0.0], quaternion=quat)
            self._write_mocap(target_xy)

    def _show_target(self, xy):
        self._write_mocap(xy)
        self._physics.forward()

    def _move_body(self, action):
        self._actuators.ctrl = action
        self._physics.step(_N_SUB_STEPS)

    def _render(self):
        return self._physics.render(base.IMAGE_SIZE, base.IMAGE_SIZE, camera_id=self._ego_cam)

    def render_view(self, size):
        return base.to_image(self._physics.render(size, size, camera_id=self._ego_cam))

    def render_top(self, size):
        return base.to_image(self._physics.render(size, size, camera_id=self._top_cam))

    def _proprio(self):
        return np.concatenate([np.ravel(fn()) for fn in self._proprio_fns]).astype(np.float32)
