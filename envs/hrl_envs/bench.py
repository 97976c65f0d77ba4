"""Steps per second of each task in one Python process (one env, random actions).

    MUJOCO_GL=egl PYTHONPATH=envs python -m hrl_envs.bench [--steps 300] [--action-repeat 1] [TASK ...]

Prints agent steps/s (each with one 64x64 render) and env steps/s, and the
bare render rate of the same camera; all by wall clock. `cpu st/s` is agent
steps per second of this process's CPU time: the rate per core, which a busy
machine (other processes on the same cores) does not lower as much.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def bench(name, steps=300, action_repeat=1, seed=0):
    import hrl_envs
    from hrl_envs import specs

    spec = specs.get_spec(name)
    mode = "eval" if "eval" in spec.modes else spec.modes[0]
    params = dict(spec.eval_suite[len(spec.eval_suite) // 2]) if mode == "eval" else {}
    env = hrl_envs.make(name, mode=mode, seed=seed, action_repeat=action_repeat, **params)
    rng = np.random.default_rng(seed)
    env.reset()
    actions = rng.uniform(-1, 1, (steps, env.action_size)).astype(np.float32)
    done = 0
    t0, c0 = time.perf_counter(), time.process_time()
    for a in actions:
        obs = env.step(a)
        done += 1
        if obs["is_last"]:
            env.reset()
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    t1 = time.perf_counter()
    for _ in range(steps):
        env._render()  # pylint: disable=protected-access
    render_dt = time.perf_counter() - t1
    return {"task": name, "mode": mode, "action_repeat": action_repeat,
            "agent_steps_per_s": done / dt, "env_steps_per_s": done * action_repeat / dt,
            "agent_steps_per_cpu_s": done / max(cpu, 1e-9),
            "renders_per_s": steps / render_dt}


def main(argv=None):
    import hrl_envs

    p = argparse.ArgumentParser()
    p.add_argument("tasks", nargs="*", default=list(hrl_envs.TASK_NAMES))
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--action-repeat", type=int, default=1)
    args = p.parse_args(argv)
    print(f"{'task':18s} {'mode':5s} {'ar':>3s} {'agent st/s':>10s} {'env st/s':>9s} "
          f"{'render/s':>9s} {'cpu st/s':>9s}")
    for name in args.tasks:
        r = bench(name, args.steps, args.action_repeat)
        print(f"{r['task']:18s} {r['mode']:5s} {r['action_repeat']:3d} "
              f"{r['agent_steps_per_s']:10.1f} {r['env_steps_per_s']:9.1f} {r['renders_per_s']:9.1f} "
              f"{r['agent_steps_per_cpu_s']:9.1f}")


if __name__ == "__main__":
    main()
