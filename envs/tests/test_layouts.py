"""The committed text grids: sizes, shapes, colours, goals; parser checks."""

import pytest

from hrl_envs import grid


def _free_bbox(layout):
    rows = [r for r, _ in layout.free]
    cols = [c for _, c in layout.free]
    return (max(rows) - min(rows) + 1, max(cols) - min(cols) + 1)


def _centre_path_turns(layout):
    """Turns along the corridor centre line from the start to the goal."""
    centre = layout.centre_cells()
    assert layout.start in centre and layout.goal in centre
    # BFS over centre cells only (a 1-cell-wide line in 3-wide corridors)
    prev = {layout.start: None}
    frontier = [layout.start]
    while frontier:
        nxt = []
        for r, c in frontier:
            for nb in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
                if nb in centre and nb not in prev:
                    prev[nb] = (r, c)
                    nxt.append(nb)
        frontier = nxt
    path = [layout.goal]
    while prev[path[-1]] is not None:
        path.append(prev[path[-1]])
    path.reverse()
    dirs = [(b[0] - a[0], b[1] - a[1]) for a, b in zip(path, path[1:])]
    return sum(1 for d0, d1 in zip(dirs, dirs[1:]) if d0 != d1), dirs


def test_boxes():
    for name, n in (("box5", 5), ("box9", 9)):
        lay = grid.load_layout(name)
        assert len(lay.free) == n * n
        assert _free_bbox(lay) == (n, n)
        assert (lay.height, lay.width) == (n + 2, n + 2)
        assert lay.start == (n // 2 + 1, n // 2 + 1)  # the centre
        assert lay.cell_to_xy(lay.start) == (0.0, 0.0)
        assert lay.goal is None
        # one colour per side
        top = {lay.walls[(0, c)] for c in range(1, n + 1)}
        bottom = {lay.walls[(n + 1, c)] for c in range(1, n + 1)}
        left = {lay.walls[(r, 0)] for r in range(1, n + 1)}
        right = {lay.walls[(r, n + 1)] for r in range(1, n + 1)}
        sides = [top, bottom, left, right]
        assert all(len(s) == 1 for s in sides)
        assert len(set().union(*sides)) == 4
    assert grid.load_layout("box5").wall_colours == grid.load_layout("box9").wall_colours


def test_wall_colours_increase():
    n_box = len(grid.load_layout("box5").wall_colours)
    n_l = len(grid.load_layout("lmaze").wall_colours)
    n_s = len(grid.load_layout("smaze").wall_colours)
    assert (n_box, n_l, n_s) == (4, 6, 8)
    assert all(c in grid.PALETTE for c in grid.load_layout("smaze").wall_colours)
    # no green wall: the target is green
    for rgb in grid.PALETTE.values():
        assert not (rgb[1] > 0.5 and rgb[0] < 0.3 and rgb[2] < 0.3)


def test_maze_corners_and_goals():
    lmaze, smaze = grid.load_layout("lmaze"), grid.load_layout("smaze")
    turns, dirs = _centre_path_turns(lmaze)
    assert turns == 1, dirs
    turns, dirs = _centre_path_turns(smaze)
    assert turns == 2, dirs
    # S: right, up, then back left
    assert [d for i, d in enumerate(dirs) if i == 0 or d != dirs[i - 1]] == [(0, 1), (-1, 0), (0, -1)]
    for lay, goal, dist in ((lmaze, (2, 9), 13), (smaze, (2, 2), 14)):
        assert lay.goal == goal == lay.furthest_cell()
        d = lay.path_distances()
        assert d[goal] == dist
        assert max(d[c] for c in lay.centre_cells()) == dist


def test_cell_xy_roundtrip():
    lay = grid.load_layout("smaze")
    for cell in lay.free:
        assert lay.xy_to_cell(lay.cell_to_xy(cell)) == cell
    # row 0 is +y (top of the picture), column 0 is -x
    x0, y0 = lay.cell_to_xy((0, 0))
    x1, y1 = lay.cell_to_xy((1, 1))
    assert x1 - x0 == pytest.approx(grid.CELL_SIZE) and y0 - y1 == pytest.approx(grid.CELL_SIZE)


def test_wall_boxes_cover_walls_once():
    for name in ("box5", "box9", "lmaze", "smaze"):
        lay = grid.load_layout(name)
        covered = []
        for digit, r0, c0, r1, c1 in grid.wall_boxes(lay):
            for r in range(r0, r1 + 1):
                for c in range(c0, c1 + 1):
                    assert lay.walls[(r, c)] == digit
                    covered.append((r, c))
        assert sorted(covered) == sorted(lay.walls)


def test_parser_errors():
    with pytest.raises(ValueError, match="exactly one 'P'"):
        grid.parse_layout("111\n1.1\n111\n")
    with pytest.raises(ValueError, match="not enclosed"):
        grid.parse_layout("111\n1P.\n111\n")
    with pytest.raises(ValueError, match="unknown character 'x'"):
        grid.parse_layout("111\n1Px\n111\n")
    with pytest.raises(ValueError, match="not the corridor-centre cell furthest"):
        grid.parse_layout("11111\n1...1\n1.P.1\n1...1\n1...1\n1G..1\n11111\n")
    lay = grid.parse_layout("# comment\n11111\n1...1\n1.P.1\n1...1\n1...1\n1...1\n11111\n")
    assert lay.start == (2, 2) and lay.furthest_cell() == (4, 2)
