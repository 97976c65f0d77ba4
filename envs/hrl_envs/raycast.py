"""The point tasks' first-person view: one ray per image column cast against the wall faces.

The look (see envs/README.md, "Point navigation proxy"): a square image, horizontal and
vertical field of view `FOV_DEG`, an eye `EYE_HEIGHT` above the floor looking level.
Each column shows a constant sky above, the floor below (shaded darker with distance)
and one wall slice: the wall's `grid.PALETTE` colour, darker on faces that look along
x (so corners show) and with distance, spanning the wall's height (floor to
`grid.WALL_HEIGHT`) at the ray's perpendicular distance (no fish-eye). The target is a
flat green disc of the target's radius standing on the floor (its centre at the
radius), always facing the eye, drawn in the columns where it is nearer than the wall.

The wall faces (edges between a wall cell and an open cell) are merged into maximal
segments of one colour once per layout; each render intersects all rays with all
segments in a few numpy array operations.
"""

from __future__ import annotations

import math
from typing import Dict, List, Tuple

import numpy as np

from . import grid, specs

FOV_DEG = 90.0
EYE_HEIGHT = 0.7  # the ant's egocentric camera is about this high when it stands
NEAR = 0.05  # nothing nearer than this is drawn
SKY_RGB = (102, 153, 204)  # the ant arena's skybox colour at the horizon
FLOOR_RGB = (120, 120, 120)  # at the agent's feet; darker with distance
TARGET_RGB = (40, 220, 40)
X_FACE_SHADE = 0.7  # faces whose normal is +-x; +-y faces keep their full colour
FADE_PER_UNIT = 0.04  # walls and floor lose this much brightness per unit of distance ...
MIN_SHADE = 0.5  # ... down to this (from 12.5 units on)


def distance_shade(distance):
    """Brightness factor of walls and floor at a distance."""
    return np.maximum(1.0 - FADE_PER_UNIT * np.asarray(distance), MIN_SHADE)


def wall_faces(layout: grid.Layout) -> Dict[str, List[Tuple[int, int, int, str]]]:
    """The wall faces of a layout on the grid's cell edges, merged where collinear.

    Returns {"h": [...], "v": [...]}: "h" faces lie on the horizontal edge line k (between
    rows k-1 and k) from column edge c0 to c1; "v" faces on the vertical edge line k
    (between columns k-1 and k) from row edge r0 to r1. Each item is (k, lo, hi, digit)
    with lo < hi; adjacent faces of the same line and colour are one item.
    """
    cells = {"h": {}, "v": {}}  # (k, digit) -> set of unit-face starts
    for r, c in layout.free:
        for (wr, wc), axis, k, start in (((r - 1, c), "h", r, c), ((r + 1, c), "h", r + 1, c),
                                         ((r, c - 1), "v", c, r), ((r, c + 1), "v", c + 1, r)):
            digit = layout.walls.get((wr, wc))
            if digit is not None:  # the loader guarantees open cells border only walls or floor
                cells[axis].setdefault((k, digit), set()).add(start)
    out = {"h": [], "v": []}
    for axis, groups in cells.items():
        for (k, digit), starts in sorted(groups.items()):
            run = sorted(starts)
            lo = prev = run[0]
            for s in run[1:] + [None]:
                if s is not None and s == prev + 1:
                    prev = s
                    continue
                out[axis].append((k, lo, prev + 1, digit))
                if s is not None:
                    lo = prev = s
    return out


class FirstPersonView:
    """Renders the first-person view of one layout (uint8 (size, size, 3)).

    A column's look depends only on its wall face and that face's perpendicular depth,
    so both are tabulated once: depths fall into bins (a new bin wherever the wall slice
    gains or loses a pixel row, and every `SHADE_STEP` of distance), each with its
    column pattern and its shaded face colours. Every pixel is then an entry of a colour
    table: the background of its image row (sky or floor), the wall colour of its
    column, or the target's green; one `take` fills the image.
    """

    SHADE_STEP = 0.25  # distance shading changes in steps of at most this (world units)

    def __init__(self, layout: grid.Layout, size: int = 64, scale: float = grid.CELL_SIZE):
        self.size = size
        faces = wall_faces(layout)
        half_w, half_h = layout.width / 2.0, layout.height / 2.0

        def x_of(col_edge):
            return (col_edge - half_w) * scale

        def y_of(row_edge):
            return (half_h - row_edge) * scale

        # Each face: the axis its normal points along (1: an "h" face on y = const,
        # 0: a "v" face on x = const), that constant, and its extent along the other axis.
        normal, const, lo, hi, rgb = [], [], [], [], []
        for k, a, b, digit in faces["h"]:
            normal.append(1)
            const.append(y_of(k))
            lo.append(x_of(a))
            hi.append(x_of(b))
            rgb.append(np.array(grid.PALETTE[digit]) * 255.0)
        for k, a, b, digit in faces["v"]:
            normal.append(0)
            const.append(x_of(k))
            lo.append(y_of(b))  # row edges grow downwards
            hi.append(y_of(a))
            rgb.append(np.array(grid.PALETTE[digit]) * 255.0 * X_FACE_SHADE)
        self._normal = np.array(normal, np.intp)
        self._along = 1 - self._normal
        self._const = np.array(const)
        self._lo = np.array(lo) - 1e-9  # a ray through a shared corner hits a face
        self._hi = np.array(hi) + 1e-9
        face_rgb = np.array(rgb).reshape(-1, 3)

        tan_half = math.tan(math.radians(FOV_DEG) / 2)
        self._focal = size / 2.0 / tan_half  # pixels; the same vertically (square pixels)
        self._horizon = size / 2.0
        centres = np.arange(size) + 0.5  # pixel centres, rows and columns alike
        self._centres = centres
        self._u = (centres / size * 2.0 - 1.0) * tan_half  # column ray = forward + u * right

        # Depth bins, by inverse perpendicular depth. Pixel row r (centre r + 0.5) is wall
        # where horizon - above * inv <= r + 0.5 < horizon + below * inv.
        above = self._focal * (grid.WALL_HEIGHT - EYE_HEIGHT)
        below = self._focal * EYE_HEIGHT
        rows = np.arange(size + 1)
        edges = np.concatenate([
            (self._horizon - 0.5 - rows) / above,  # the slice's top crosses a row
            (rows - self._horizon + 0.5) / below,  # its bottom crosses a row
            1.0 / np.arange(self.SHADE_STEP, (1.0 - MIN_SHADE) / FADE_PER_UNIT + self.SHADE_STEP,
                            self.SHADE_STEP),  # the shade changes
        ])
        self._inv_edges = np.unique(edges[edges > 0])
        mids = np.concatenate([[0.0], (self._inv_edges[:-1] + self._inv_edges[1:]) / 2,
                               [self._inv_edges[-1] * 2]])  # one per bin
        top = np.clip(np.ceil(self._horizon - 0.5 - above * mids), 0, size)
        bottom = np.clip(np.ceil(self._horizon - 0.5 + below * mids), 0, size)
        r = np.arange(size)
        wall = (r[None, :] >= top[:, None]) & (r[None, :] < bottom[:, None])
        # Colour table, one block of `size + 2` entries per image column: the background
        # of each image row, then the column's wall (set per render), then the target.
        self._block = size + 2
        wall_entry, self._target_entry = size, size + 1
        self._patterns = np.where(wall, wall_entry, r[None, :]).astype(np.intp)  # (bins, rows)
        with np.errstate(divide="ignore"):
            shade = distance_shade(1.0 / mids)
        self._face_colours = np.round(  # (faces, bins, 3)
            face_rgb[:, None, :] * shade[None, :, None]).astype(np.uint8)

        floor_dist = np.where(centres > self._horizon,
                              below / np.maximum(centres - self._horizon, 1e-9), np.inf)
        floor = np.array(FLOOR_RGB, float)[None, :] * distance_shade(floor_dist)[:, None]
        row_rgb = np.where((centres > self._horizon)[:, None], floor,
                           np.array(SKY_RGB, float)[None, :])
        block = np.zeros((self._block, 3), np.uint8)
        block[:size] = np.round(row_rgb)
        block[self._target_entry] = TARGET_RGB
        self._table = np.tile(block, (size, 1))
        self._column_base = (np.arange(size) * self._block)[None, :]
        self._wall_rows = self._column_base[0] + wall_entry

    def wall_depths(self, x: float, y: float, heading: float):
        """Per column: the perpendicular distance to the nearest wall face and its index."""
        c, s = math.cos(heading), math.sin(heading)
        # forward (c, s) + u * right (s, -c): the ray parameter is the perpendicular depth
        dirs = np.empty((self.size, 2))
        dirs[:, 0] = c + self._u * s
        dirs[:, 1] = s - self._u * c
        return self.cast(x, y, dirs)

    def cast(self, x: float, y: float, dirs: np.ndarray):
        """Rays from (x, y) along dirs (n, 2): for each, the ray parameter t of the nearest
        wall face (the hit is (x, y) + t dir) and that face's index."""
        origin = np.array([x, y])
        with np.errstate(divide="ignore", invalid="ignore"):  # rays parallel to a face
            t = (self._const - origin[self._normal]) / dirs[:, self._normal]  # (rays, faces)
            hit = origin[self._along] + t * dirs[:, self._along]
            t[~((t > 1e-9) & (hit >= self._lo) & (hit <= self._hi))] = np.inf
        face = t.argmin(axis=1)
        return t[np.arange(len(face)), face], face

    def render(self, x: float, y: float, heading: float, target_xy) -> np.ndarray:
        depth, face = self.wall_depths(x, y, heading)
        bins = np.searchsorted(self._inv_edges, 1.0 / depth)
        self._table[self._wall_rows] = self._face_colours[face, bins]
        entry = self._patterns[bins].T + self._column_base  # (rows, columns)
        self._mark_target(entry, x, y, heading, target_xy, depth)
        return self._table.take(entry, axis=0)  # (rows, columns, 3), C-contiguous

    def _mark_target(self, entry, x, y, heading, target_xy, depth):
        c, s = math.cos(heading), math.sin(heading)
        vx, vy = float(target_xy[0]) - x, float(target_xy[1]) - y
        ahead = vx * c + vy * s
        if ahead <= NEAR:
            return
        right = vx * s - vy * c
        radius = specs.TARGET_RADIUS
        cx = self.size / 2.0 + self._focal * right / ahead
        cy = self._horizon - self._focal * (radius - EYE_HEIGHT) / ahead
        rp = self._focal * radius / ahead
        c0, c1 = max(0, int(cx - rp)), min(self.size, int(math.ceil(cx + rp)) + 1)
        r0, r1 = max(0, int(cy - rp)), min(self.size, int(math.ceil(cy + rp)) + 1)
        if c0 >= c1 or r0 >= r1:
            return
        cols, rows = self._centres[c0:c1], self._centres[r0:r1]
        disc = (cols[None, :] - cx) ** 2 + (rows[:, None] - cy) ** 2 <= rp * rp
        disc &= (ahead < depth[c0:c1])[None, :]
        np.copyto(entry[r0:r1, c0:c1], self._column_base[:, c0:c1] + self._target_entry,
                  where=disc)
