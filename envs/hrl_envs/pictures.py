"""Draw every task so a person can see it.

    MUJOCO_GL=egl PYTHONPATH=envs python -m hrl_envs.pictures docs/tasks [TASK ...]

Writes, for every task, `<task>_view.png`: the 64x64 agent view right after
reset (seed 0, first allowed mode), upscaled x4 (nearest); and for every
navigation task `<task>_top.png`: a 512x512 top view of the arena (start pose
and first target, seed 0). The ant tasks' is rendered by MuJoCo from an
orthographic camera above the arena, by a separate instance with a 512-pixel
offscreen buffer; the point tasks' is drawn with numpy (topview.py) in the
same framing, with the agent's heading and field of view marked.
"""

from __future__ import annotations

import os
import sys

import numpy as np

VIEW_SCALE = 4
TOP_SIZE = 512


def _first_mode_and_params(name):
    from . import specs
    spec = specs.get_spec(name)
    mode = spec.modes[0]
    params = {}
    if mode == "eval":
        params = dict(spec.eval_suite[len(spec.eval_suite) // 2])
    return mode, params


def draw(outdir, names=None, seed=0):
    from PIL import Image

    import hrl_envs

    os.makedirs(outdir, exist_ok=True)
    written = []
    for name in names or hrl_envs.TASK_NAMES:
        mode, params = _first_mode_and_params(name)
        env = hrl_envs.make(name, mode=mode, seed=seed, **params)
        obs = env.reset()
        view = np.repeat(np.repeat(obs["image"], VIEW_SCALE, axis=0), VIEW_SCALE, axis=1)
        path = os.path.join(outdir, f"{name}_view.png")
        Image.fromarray(view).save(path)
        written.append(path)
        env.close()
        if hrl_envs.specs.get_spec(name).layout is not None:
            big = hrl_envs._make(name, mode, seed, 1, params, render_size=TOP_SIZE)  # pylint: disable=protected-access
            big.reset()
            path = os.path.join(outdir, f"{name}_top.png")
            Image.fromarray(big.render_top(TOP_SIZE)).save(path)
            written.append(path)
            big.close()
    return written


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if not argv:
        print("usage: python -m hrl_envs.pictures OUTDIR [TASK ...] (default: every task)",
              file=sys.stderr)
        return 2
    for path in draw(argv[0], argv[1:] or None):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
