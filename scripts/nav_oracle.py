"""What reaching targets is worth on a navigation box task: scripted policies, one of them
privileged (it reads the target's position), scored by the task's own reward.

usage: nav_oracle.py [--task point_box5] [--episodes 20] [--mode train|eval]
                     [--action-repeat 2] [--spawn-min-dist D] [--target-stays]
                     [--touch-bonus B ...]

Prints a Markdown table: policy, return (mean ± std over episodes), targets reached, and for
each `--touch-bonus B` the return if every touch also paid B (exact: a bonus does not change
a scripted policy's path). What-ifs that change nothing on disk:
- `--spawn-min-dist D`: how far from the agent a touched target re-spawns
  (navtask.SPAWN_MIN_DIST, 2.0 m);
- `--target-stays`: a touched target stays where it is ("targets reached" then counts the
  env steps spent touching it).
"""

import argparse
import math
import statistics
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "envs"))
import hrl_envs  # noqa: E402
from hrl_envs import navtask  # noqa: E402


def toward(env, goal):
    """Turn to face `goal`, thrust as much as the heading allows, brake on arrival."""
    dx, dy = goal[0] - env.x, goal[1] - env.y
    err = math.remainder(math.atan2(dy, dx) - env.heading, 2 * math.pi)
    torque = max(-1.0, min(1.0, 3.0 * err - 0.5 * env.turn_rate))
    thrust = max(0.0, math.cos(err)) if math.hypot(dx, dy) > 0.2 else -0.3 * env.speed
    return [thrust, torque]


def beside(env, goal, stop_at):
    """Come to rest `stop_at` from `goal`: a speed that falls to 0 there (top speed 3 m/s)."""
    dx, dy = goal[0] - env.x, goal[1] - env.y
    err = math.remainder(math.atan2(dy, dx) - env.heading, 2 * math.pi)
    torque = max(-1.0, min(1.0, 3.0 * err - 0.5 * env.turn_rate))
    wanted = max(0.0, min(3.0, (math.hypot(dx, dy) - stop_at) / 0.5))
    thrust = max(-1.0, min(1.0, wanted * math.cos(err) - env.speed + wanted / 3.0))
    return [thrust, torque]


def start_xy(env):
    return np.array(env.layout.cell_to_xy(env.layout.start, env._scale))


POLICIES = {
    "oracle: steer to the target (privileged)": lambda env, rng: toward(env, env.target_xy),
    "oracle: wait beside the target, never touch it (privileged)": lambda env, rng: beside(
        env, env.target_xy, navtask.specs.TARGET_EPSILON + 0.1),
    "stay at the start (the centre)": lambda env, rng: [0.0, 0.0],
    "random actions": lambda env, rng: list(rng.uniform(-1, 1, 2)),
}


def run(task, policy, episodes, mode, repeat, target_stays=False):
    rng = np.random.default_rng(0)
    returns, targets = [], []
    for episode in range(episodes):
        env = hrl_envs.make(task, mode=mode, seed=100 + episode, action_repeat=repeat)
        env.reset()
        if target_stays:
            env._sample_target = lambda xy, env=env: tuple(env.target_xy)
        while not env.step(np.array(policy(env, rng), np.float32))["is_last"]:
            pass
        metrics = env._metrics()
        returns.append(metrics["return"])
        targets.append(metrics["targets_reached"])
        env.close()
    return returns, targets


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--task", default="point_box5")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--mode", default="train")
    p.add_argument("--action-repeat", type=int, default=2)
    p.add_argument("--spawn-min-dist", type=float)
    p.add_argument("--target-stays", action="store_true")
    p.add_argument("--touch-bonus", type=float, action="append", default=[])
    a = p.parse_args()
    if a.spawn_min_dist is not None:
        navtask.SPAWN_MIN_DIST = a.spawn_min_dist
    where = ("a touched target stays" if a.target_stays
             else f"re-spawn at least {navtask.SPAWN_MIN_DIST} m from the agent")
    print(f"{a.task}, mode {a.mode}, action repeat {a.action_repeat}, {a.episodes} episodes, "
          f"{where}\n")
    bonus_heads = "".join(f" return with {b:g} per touch |" for b in a.touch_bonus)
    print(f"| policy | return (mean ± std) | targets reached |{bonus_heads}")
    print("|---|---|---|" + "---|" * len(a.touch_bonus))
    for name, policy in POLICIES.items():
        returns, targets = run(a.task, policy, a.episodes, a.mode, a.action_repeat,
                               a.target_stays)
        bonus = "".join(
            f" {statistics.mean(r + b * t for r, t in zip(returns, targets)):.1f} |"
            for b in a.touch_bonus)
        print(f"| {name} | {statistics.mean(returns):.1f} ± {statistics.stdev(returns):.1f} "
              f"| {statistics.mean(targets):.2f} |{bonus}")


if __name__ == "__main__":
    main()
