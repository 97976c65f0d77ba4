"""A top view of a point task for people (the pictures tool), drawn with numpy.

The same framing as the ant tasks' orthographic top camera (the arena centred, the
picture `1.04 x cell x max(rows, columns)` world units wide): void black, walls in their
palette colour, the floor a grey checker of one square per cell, the target a green disc
with a thin ring at the touching distance, the agent a white disc with a dark heading
line and the edges of its field of view, up to the walls, in light grey.
"""

from __future__ import annotations

import math

import numpy as np

from . import grid, raycast, specs

_FLOOR_DARK, _FLOOR_LIGHT = (77, 77, 77), (128, 128, 128)  # the ant floor's checker
_AGENT_RGB = (245, 245, 245)
_HEADING_RGB = (30, 30, 30)
_FOV_RGB = (230, 230, 230)


def picture_width(layout: grid.Layout, scale: float = grid.CELL_SIZE) -> float:
    """World units across the picture (as the ant's top camera)."""
    return 1.04 * scale * max(layout.width, layout.height)


def draw_top(layout: grid.Layout, size: int, agent_xy, heading: float, target_xy,
             agent_radius: float, scale: float = grid.CELL_SIZE) -> np.ndarray:
    width = picture_width(layout, scale)
    px = (np.arange(size) + 0.5) / size * width - width / 2  # world x of pixel columns
    py = width / 2 - (np.arange(size) + 0.5) / size * width  # world y of pixel rows
    wx, wy = np.meshgrid(px, py)
    col = np.floor(wx / scale + layout.width / 2).astype(int)
    row = np.floor(-wy / scale + layout.height / 2).astype(int)
    inside = (col >= 0) & (col < layout.width) & (row >= 0) & (row < layout.height)
    lut = np.zeros((layout.height, layout.width, 3), np.uint8)  # void stays black
    for r, line in enumerate(layout.rows):
        for c, ch in enumerate(line):
            if ch in grid.WALL_CHARS:
                lut[r, c] = np.round(np.array(grid.PALETTE[ch]) * 255)
            elif ch in grid.FLOOR_CHARS:
                lut[r, c] = _FLOOR_DARK if (r + c) % 2 == 0 else _FLOOR_LIGHT
    image = np.zeros((size, size, 3), np.uint8)
    image[inside] = lut[row[inside], col[inside]]
    pixel = width / size

    def dist_to(xy):
        return np.hypot(wx - xy[0], wy - xy[1])

    d_target = dist_to(target_xy)
    image[np.abs(d_target - specs.TARGET_EPSILON) < 0.6 * pixel] = raycast.TARGET_RGB
    image[d_target <= specs.TARGET_RADIUS] = raycast.TARGET_RGB
    half_fov = math.radians(raycast.FOV_DEG) / 2
    edges = np.array([heading - half_fov, heading + half_fov])
    view = raycast.FirstPersonView(layout, 1, scale)
    lengths, _ = view.cast(agent_xy[0], agent_xy[1], np.stack([np.cos(edges), np.sin(edges)], 1))
    for angle, length in zip(edges, lengths):  # the field of view's edges, up to the walls
        _segment(image, wx, wy, agent_xy, angle, length, 0.8 * pixel, _FOV_RGB)
    image[dist_to(agent_xy) <= agent_radius] = _AGENT_RGB
    _segment(image, wx, wy, agent_xy, heading, 2 * agent_radius, 1.5 * pixel, _HEADING_RGB)
    return image


def _segment(image, wx, wy, start, angle, length, half_width, rgb):
    """Paint the pixels within half_width of the segment from start along angle."""
    ux, uy = math.cos(angle), math.sin(angle)
    rx, ry = wx - start[0], wy - start[1]
    along = np.clip(rx * ux + ry * uy, 0.0, length)
    off = np.hypot(rx - along * ux, ry - along * uy)
    image[off <= half_width] = rgb
