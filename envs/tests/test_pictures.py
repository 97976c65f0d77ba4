"""The pictures tool: files, sizes, and that the top views show the layouts (ant: MuJoCo's
top camera; point: drawn with numpy in the same framing)."""

import numpy as np
from PIL import Image

import hrl_envs
from hrl_envs import grid, pictures, specs


def _nearest_palette(rgb):
    cands = dict(grid.PALETTE)
    cands["green"] = (0.05, 0.75, 0.05)
    rgb = np.asarray(rgb, float) / 255.0
    # compare chromaticity-ish: normalise brightness away
    def norm(c):
        c = np.asarray(c, float)
        return c / (np.linalg.norm(c) + 1e-9)
    return min(cands, key=lambda k: np.linalg.norm(norm(cands[k]) - norm(rgb)))


def test_pictures(tmp_path):
    written = pictures.draw(str(tmp_path))
    names = {p.split("/")[-1] for p in written}
    for name in hrl_envs.TASK_NAMES:
        assert f"{name}_view.png" in names
        view = np.asarray(Image.open(tmp_path / f"{name}_view.png"))
        assert view.shape == (256, 256, 3)
        # nearest-neighbour x4 of the 64x64 agent view after reset
        small = view[::4, ::4]
        assert np.array_equal(np.repeat(np.repeat(small, 4, 0), 4, 1), view)
        mode, params = pictures._first_mode_and_params(name)  # pylint: disable=protected-access
        obs = hrl_envs.make(name, mode=mode, seed=0, **params).reset()
        assert np.array_equal(obs["image"], small)
    for name in ("ant_box5", "ant_box9", "ant_lmaze", "ant_smaze",
                 "point_box5", "point_box9", "point_lmaze", "point_smaze"):
        assert f"{name}_top.png" in names
        top = np.asarray(Image.open(tmp_path / f"{name}_top.png"))
        assert top.shape == (512, 512, 3)
        lay = grid.load_layout(specs.get_spec(name).layout)
        fov = 1.04 * grid.CELL_SIZE * max(lay.width, lay.height)

        def pixel(xy):
            u = int((xy[0] / fov + 0.5) * 512)
            v = int((0.5 - xy[1] / fov) * 512)
            return top[v, u]

        # every wall cell shows its palette colour from above
        for cell, digit in lay.walls.items():
            assert _nearest_palette(pixel(lay.cell_to_xy(cell))) == digit, (name, cell)
        # the green target is drawn (seed 0 state after reset)
        env = hrl_envs.make(name, mode="eval", seed=0)
        env.reset()
        assert _nearest_palette(pixel(env.target_xy)) == "green"
        # void cells are black
        for r, row in enumerate(lay.rows):
            for c, ch in enumerate(row):
                if ch == grid.VOID_CHAR:
                    assert pixel(lay.cell_to_xy((r, c))).max() < 30
        if name.startswith("point_"):  # the agent: a white disc at the start (a dark heading line)
            x0, y0 = lay.cell_to_xy(lay.start)
            ring = [pixel((x0 + 0.15 * np.cos(a), y0 + 0.15 * np.sin(a)))
                    for a in np.linspace(0, 2 * np.pi, 8, endpoint=False)]
            assert sum(p.min() > 200 for p in ring) >= 6
