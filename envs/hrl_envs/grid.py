"""Text-grid layouts of the navigation arenas (the files in `layouts/`).

Pure Python (no physics): parsing and validation (of the committed files and of
a task's `layout` parameter alike), path distances, the cell <-> world
coordinate mapping and merged wall boxes. The legend and the rules are in
`layouts/README.md`.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import os
from typing import Dict, FrozenSet, Optional, Tuple

LAYOUT_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "layouts")

CELL_SIZE = 1.2  # world units (metres) per grid cell
WALL_HEIGHT = 2.0

FLOOR_CHARS = ".PG"
VOID_CHAR = " "
WALL_CHARS = "123456789"
MIN_SIZE = 3  # rows and columns of a layout, each (an open cell and its walls)
MAX_SIZE = 32

# Wall palette, indexed by the wall digit. No green: the target is green.
PALETTE: Dict[str, Tuple[float, float, float]] = {
    "1": (0.85, 0.15, 0.15),  # red
    "2": (0.15, 0.35, 0.95),  # blue
    "3": (0.95, 0.85, 0.10),  # yellow
    "4": (0.60, 0.20, 0.80),  # purple
    "5": (1.00, 0.55, 0.00),  # orange
    "6": (0.10, 0.80, 0.90),  # cyan
    "7": (0.95, 0.95, 0.95),  # white
    "8": (1.00, 0.55, 0.75),  # pink
    "9": (0.10, 0.10, 0.10),  # black
}

Cell = Tuple[int, int]  # (row, col)


@dataclasses.dataclass(frozen=True)
class Layout:
    name: str
    rows: Tuple[str, ...]  # padded to equal width
    start: Cell
    goal: Optional[Cell]  # mazes: furthest corridor-centre cell; boxes: None
    free: FrozenSet[Cell]
    walls: Dict[Cell, str]  # cell -> wall digit

    @property
    def height(self) -> int:
        return len(self.rows)

    @property
    def width(self) -> int:
        return len(self.rows[0])

    @property
    def wall_colours(self) -> FrozenSet[str]:
        return frozenset(self.walls.values())

    def cell_to_xy(self, cell: Cell, scale: float = CELL_SIZE) -> Tuple[float, float]:
        """World xy of a cell's centre. The grid's centre is the world origin."""
        r, c = cell
        x = (c - (self.width - 1) / 2.0) * scale
        y = -(r - (self.height - 1) / 2.0) * scale
        return (x, y)

    def xy_to_cell(self, xy, scale: float = CELL_SIZE) -> Cell:
        x, y = float(xy[0]), float(xy[1])
        c = int(round(x / scale + (self.width - 1) / 2.0))
        r = int(round(-y / scale + (self.height - 1) / 2.0))
        return (r, c)

    def path_distances(self, source: Optional[Cell] = None) -> Dict[Cell, int]:
        """4-connected breadth-first search distances over open floor."""
        source = self.start if source is None else source
        dist = {source: 0}
        queue = collections.deque([source])
        while queue:
            r, c = queue.popleft()
            for nb in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
                if nb in self.free and nb not in dist:
                    dist[nb] = dist[(r, c)] + 1
                    queue.append(nb)
        return dist

    def centre_cells(self) -> FrozenSet[Cell]:
        """Open cells whose 8 neighbours are all open (corridor centre lines)."""
        out = set()
        for r, c in self.free:
            if all((r + dr, c + dc) in self.free
                   for dr in (-1, 0, 1) for dc in (-1, 0, 1)):
                out.add((r, c))
        return frozenset(out)

    def furthest_cell(self) -> Cell:
        """The corridor-centre cell furthest from the start by path.

        Ties go to the smallest (row, col).
        """
        dist = self.path_distances()
        cands = [cell for cell in self.centre_cells() if cell in dist]
        if not cands:
            cands = list(dist)
        return min(cands, key=lambda cell: (-dist[cell], cell))


def _at(cell: Cell) -> str:
    """A cell's place in error messages: 0-based, row 0 = the grid's first line."""
    return f"row {cell[0]}, column {cell[1]}"


def parse_layout(text: str, name: str = "<layout>", maze: Optional[bool] = None) -> Layout:
    """Parse and check a text grid (legend in `layouts/README.md`).

    `maze`: True for a maze task (exactly one 'G' required), False for a box task
    (no 'G' allowed), None to accept either (at most one 'G').

    Raises ValueError naming the rule and, where there is one, the place: rows and
    columns are 0-based, row 0 is the grid's first line once comment lines (starting
    with '#') and leading blank lines are dropped.
    """
    if not isinstance(text, str):
        raise ValueError(f"layout {name!r} must be text (str), got {type(text).__name__}")
    lines = [ln.rstrip("\n").rstrip("\r") for ln in text.splitlines()]
    lines = [ln for ln in lines if not ln.startswith("#")]
    while lines and not lines[-1].strip():
        lines.pop()
    while lines and not lines[0].strip():
        lines.pop(0)
    if not lines:
        raise ValueError(f"layout {name!r} is empty")
    width = max(len(ln) for ln in lines)
    height = len(lines)
    for what, n in (("rows", height), ("columns", width)):
        if n > MAX_SIZE:
            raise ValueError(
                f"layout {name!r} is too big: {n} {what}, at most {MAX_SIZE} allowed "
                f"({what} {MAX_SIZE} to {n - 1}, 0-based, are beyond the limit)")
        if n < MIN_SIZE:
            raise ValueError(
                f"layout {name!r} is too small: {n} {what}, at least {MIN_SIZE} needed "
                "(an open cell and the walls around it)")
    rows = tuple(ln.ljust(width, VOID_CHAR) for ln in lines)
    free, walls = set(), {}
    starts, goals = [], []
    for r, row in enumerate(rows):
        for c, ch in enumerate(row):
            if ch in FLOOR_CHARS:
                free.add((r, c))
                if ch == "P":
                    starts.append((r, c))
                elif ch == "G":
                    goals.append((r, c))
            elif ch in WALL_CHARS:
                walls[(r, c)] = ch
            elif ch != VOID_CHAR:
                raise ValueError(
                    f"layout {name!r}: unknown character {ch!r} at {_at((r, c))} (0-based); "
                    "allowed: '.', 'P', 'G', '1'-'9', space")
    if len(starts) != 1:
        places = "; ".join(_at(s) for s in starts)
        raise ValueError(
            f"layout {name!r} needs exactly one 'P' (the start), has {len(starts)}"
            + (f": at {places} (0-based)" if starts else ""))
    if len(goals) > 1:
        places = "; ".join(_at(g) for g in goals)
        raise ValueError(
            f"layout {name!r} has {len(goals)} 'G' cells, at most 1 allowed: at {places} "
            "(0-based)")
    for r, c in sorted(free):
        for nb in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
            if nb not in free and nb not in walls:
                outside = not (0 <= nb[0] < height and 0 <= nb[1] < width)
                raise ValueError(
                    f"layout {name!r}: open cell at {_at((r, c))} (0-based) is not enclosed: "
                    f"its neighbour at {_at(nb)} is "
                    f"{'outside the grid' if outside else 'void'}; close the wall there")
    layout = Layout(name=name, rows=rows, start=starts[0], goal=None,
                    free=frozenset(free), walls=walls)
    reachable = layout.path_distances()
    for cell in sorted(free):
        if cell not in reachable:
            raise ValueError(
                f"layout {name!r}: open cell at {_at(cell)} (0-based) cannot be reached "
                f"from 'P' at {_at(layout.start)}; wall it off or connect it")
    furthest = layout.furthest_cell()
    if maze is True and not goals:
        where = (f"put it on the corridor-centre cell furthest from 'P': {_at(furthest)} "
                 "(0-based)" if furthest != layout.start else
                 "and no cell can hold it: the corridor-centre cell furthest from 'P' is "
                 "P's own; make the corridor longer")
        raise ValueError(
            f"layout {name!r} is for a maze task and needs exactly one 'G' (the fixed goal), "
            f"has none; {where}")
    if maze is False and goals:
        raise ValueError(
            f"layout {name!r} is for a box task (the target re-spawns at random) and must "
            f"have no 'G', has one at {_at(goals[0])} (0-based); make it '.'")
    if goals:
        if goals[0] != furthest:
            raise ValueError(
                f"layout {name!r}: 'G' at {_at(goals[0])} (0-based) is not the "
                f"corridor-centre cell furthest from 'P' by path ({_at(furthest)})")
        layout = dataclasses.replace(layout, goal=goals[0])
    return layout


@functools.lru_cache(maxsize=None)
def load_layout(name: str, maze: Optional[bool] = None) -> Layout:
    """A committed layout, `layouts/<name>.txt`."""
    path = os.path.join(LAYOUT_DIR, name + ".txt")
    with open(path, "r", encoding="utf-8") as f:
        return parse_layout(f.read(), name=name, maze=maze)


CUSTOM_NAME = "custom"  # what error messages call a layout given as a task parameter


@functools.lru_cache(maxsize=64)
def task_layout(file_name: str, text: Optional[str], maze: bool) -> Layout:
    """A navigation task's layout: the text of its `layout` parameter if given, else
    its committed file. `maze`: the task's target is a fixed 'G' (else it re-spawns)."""
    if text is None:
        return load_layout(file_name, maze)
    return parse_layout(text, name=CUSTOM_NAME, maze=maze)


def world_wall_boxes(layout: Layout, scale: float = CELL_SIZE):
    """`wall_boxes` in world units: (centre_x, centre_y, half_x, half_y) per merged box."""
    out = []
    for (_, r0, c0, r1, c1) in wall_boxes(layout):
        xa, ya = layout.cell_to_xy((r0, c0), scale)
        xb, yb = layout.cell_to_xy((r1, c1), scale)
        out.append(((xa + xb) / 2, (ya + yb) / 2,
                    (abs(xb - xa) + scale) / 2, (abs(yb - ya) + scale) / 2))
    return out


def wall_boxes(layout: Layout):
    """Merge wall cells into axis-aligned rectangles of one colour.

    Returns a list of (digit, r0, c0, r1, c1), inclusive cell bounds. Horizontal
    runs of two or more cells first, then the remaining cells in vertical runs.
    """
    claimed = set()
    boxes = []
    for r in range(layout.height):
        c = 0
        while c < layout.width:
            ch = layout.walls.get((r, c))
            if ch is None:
                c += 1
                continue
            c1 = c
            while layout.walls.get((r, c1 + 1)) == ch:
                c1 += 1
            if c1 > c:
                boxes.append((ch, r, c, r, c1))
                claimed.update((r, cc) for cc in range(c, c1 + 1))
            c = c1 + 1
    for c in range(layout.width):
        r = 0
        while r < layout.height:
            ch = layout.walls.get((r, c))
            if ch is None or (r, c) in claimed:
                r += 1
                continue
            r1 = r
            while (layout.walls.get((r1 + 1, c)) == ch
                   and (r1 + 1, c) not in claimed):
                r1 += 1
            boxes.append((ch, r, c, r1, c))
            claimed.update((rr, c) for rr in range(r, r1 + 1))
            r = r1 + 1
    return boxes


def void_runs(layout: Layout):
    """Horizontal runs of void cells, (r, c0, c1) inclusive."""
    runs = []
    for r, row in enumerate(layout.rows):
        c = 0
        while c < layout.width:
            if row[c] != VOID_CHAR:
                c += 1
                continue
            c1 = c
            while c1 + 1 < layout.width and row[c1 + 1] == VOID_CHAR:
                c1 += 1
            runs.append((r, c, c1))
            c = c1 + 1
    return runs
