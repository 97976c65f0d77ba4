"""walker_speed and quadruped_speed: DMC bodies rewarded for a target speed."""

from __future__ import annotations

import numpy as np

from . import base

# task name -> (suite domain, suite task, camera id)
_SUITE = {
    "walker_speed": ("walker", "walk", 0),
    "quadruped_speed": ("quadruped", "run", 2),
}


def _speed_fn(name):
    if name == "walker_speed":
        return lambda physics: float(physics.horizontal_velocity())
    return lambda physics: float(physics.torso_velocity()[0])


class SpeedEnv(base.Env):
    """Reward per env step: 1 - |v - v_target|, v measured after the physics step."""

    def __init__(self, spec, mode, seed, action_repeat, params, render_size=base.IMAGE_SIZE):
        super().__init__(spec, mode, seed, action_repeat, params)
        from dm_control import suite

        domain, task, camera = _SUITE[spec.name]
        self._camera = camera
        physics_seed = int(self._rng.randint(2**31 - 1))
        # The time limit is ours (episode_env_steps), so the suite env never
        # ends an episode by itself.
        self._dm_env = suite.load(
            domain, task,
            task_kwargs={"random": physics_seed, "time_limit": float("inf")})
        self._task = self._dm_env.task
        self._physics = self._dm_env.physics
        self._n_sub_steps = self._dm_env._n_sub_steps  # pylint: disable=protected-access
        base.fast_render_settings(self._physics, render_size)
        aspec = self._dm_env.action_spec()
        lo = np.asarray(aspec.minimum, np.float64)
        hi = np.asarray(aspec.maximum, np.float64)
        assert lo.shape == (self.action_size,), (lo.shape, self.action_size)
        self._act_mid = (hi + lo) / 2.0
        self._act_half = (hi - lo) / 2.0
        self._speed = _speed_fn(spec.name)
        self._fixed_v = params.get("v_target")
        self.v_target = float("nan")
        self._sum_reward = 0.0
        self._sum_abs_err = 0.0
        self._n = 0

    @property
    def physics(self):
        return self._physics

    def speed(self) -> float:
        """The measured speed v the reward uses, from the current physics state."""
        return self._speed(self._physics)

    def _reset_episode(self):
        lo_hi = self.spec.params[self.mode]["v_target"]
        if self._fixed_v is not None:
            self.v_target = float(self._fixed_v)
        else:
            self.v_target = float(self._rng.uniform(lo_hi.lo, lo_hi.hi))
        self._dm_env.reset()
        self._sum_reward = 0.0
        self._sum_abs_err = 0.0
        self._n = 0

    def _env_step(self, action):
        ctrl = self._act_mid + self._act_half * action.astype(np.float64)
        self._task.before_step(ctrl, self._physics)
        self._physics.step(self._n_sub_steps)
        self._task.after_step(self._physics)
        err = abs(self._speed(self._physics) - self.v_target)
        reward = 1.0 - err
        self._sum_reward += reward
        self._sum_abs_err += err
        self._n += 1
        return reward

    def _render(self):
        return self._physics.render(base.IMAGE_SIZE, base.IMAGE_SIZE, camera_id=self._camera)

    def render_view(self, size):
        return base.to_image(self._physics.render(size, size, camera_id=self._camera))

    def _task_params(self):
        return {"v_target": self.v_target}

    def _metrics(self):
        n = max(self._n, 1)
        return {
            "mean_reward": self._sum_reward / n,
            "mean_abs_speed_error": self._sum_abs_err / n,
            "return": self._sum_reward,
        }
