"""Text-grid layouts of the navigation arenas (the files in `layouts/`).

Pure Python (no physics): parsing, checks, path distances and the cell <->
world coordinate mapping. The legend is in `layouts/README.md`.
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


def parse_layout(text: str, name: str = "<layout>") -> Layout:
    lines = [ln.rstrip("\n").rstrip("\r") for ln in text.splitlines()]
    lines = [ln for ln in lines if not ln.startswith("#")]
    while lines and not lines[-1].strip():
        lines.pop()
    while lines and not lines[0].strip():
        lines.pop(0)
    if not lines:
        raise ValueError(f"layout {name!r} is empty")
    width = max(len(ln) for ln in lines)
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
                    f"layout {name!r}: unknown character {ch!r} at row {r}, "
                    f"column {c}; allowed: '.', 'P', 'G', '1'-'9', space")
    if len(starts) != 1:
        raise ValueError(f"layout {name!r} needs exactly one 'P', has {len(starts)}")
    if len(goals) > 1:
        raise ValueError(f"layout {name!r} has {len(goals)} 'G' cells, at most 1 allowed")
    for r, c in free:
        for nb in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
            if nb not in free and nb not in walls:
                raise ValueError(
                    f"layout {name!r}: open cell {(r, c)} is not enclosed "
                    f"(neighbour {nb} is void or outside the grid)")
    layout = Layout(name=name, rows=rows, start=starts[0], goal=None,
                    free=frozenset(free), walls=walls)
    if goals:
        furthest = layout.furthest_cell()
        if goals[0] != furthest:
            raise ValueError(
                f"layout {name!r}: 'G' at {goals[0]} is not the corridor-centre "
                f"cell furthest from 'P' by path ({furthest})")
        layout = dataclasses.replace(layout, goal=goals[0])
    return layout


@functools.lru_cache(maxsize=None)
def load_layout(name: str) -> Layout:
    path = os.path.join(LAYOUT_DIR, name + ".txt")
    with open(path, "r", encoding="utf-8") as f:
        return parse_layout(f.read(), name=name)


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
