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


BOX = "11111\n1...1\n1.P.1\n1...1\n11111\n"
# rows and columns in messages are 0-based; row 0 is the first line after comments
PLACE_ERRORS = [
    ("# comment\n111\n1P.\n111\n",
     r"open cell at row 1, column 2 \(0-based\) is not enclosed: its neighbour at row 1, "
     r"column 3 is outside the grid"),
    ("1111\n1P.1\n11.1\n1  1\n1111\n",
     r"open cell at row 2, column 2 \(0-based\) is not enclosed: its neighbour at row 3, "
     r"column 2 is void"),
    ("11111\n1P.P1\n11111\n", r"exactly one 'P' \(the start\), has 2: at row 1, column 1; row 1, column 3"),
    ("11111\n1.G.1\n1G..1\n1.P.1\n11111\n", r"2 'G' cells, at most 1 allowed: at row 1, column 2; row 2, column 1"),
    ("111\n1P\t1\n111\n", r"unknown character '\\t' at row 1, column 2 \(0-based\)"),
    ("\n".join(["1" * 5] + ["1P..1"] + ["1...1"] * 31 + ["1" * 5]),
     r"too big: 34 rows, at most 32 allowed \(rows 32 to 33, 0-based, are beyond the limit\)"),
    ("11\n1P\n", r"too small: 2 rows, at least 3 needed"),
    ("1111111\n1P.1..1\n1111111\n",
     r"open cell at row 1, column 4 \(0-based\) cannot be reached from 'P' at row 1, column 1"),
]


@pytest.mark.parametrize("text,match", PLACE_ERRORS)
def test_layout_errors_name_the_rule_and_place(text, match):
    with pytest.raises(ValueError, match=match):
        grid.parse_layout(text, name="custom")


def test_maze_and_box_goal_rules():
    corridor = "11111\n1...1\n1...1\n1...1\n1.P.1\n1...1\n11111\n"
    with pytest.raises(ValueError, match=r"is for a maze task and needs exactly one 'G'.*has none; "
                                         r"put it on the corridor-centre cell furthest from 'P': "
                                         r"row 2, column 2"):
        grid.parse_layout(corridor, maze=True)
    assert grid.parse_layout(corridor.replace("1...1\n1...1\n1...1\n1.P", "1...1\n1.G.1\n1...1\n1.P", 1),
                             maze=True).goal == (2, 2)
    with pytest.raises(ValueError, match=r"no cell can hold it"):
        grid.parse_layout(BOX, maze=True)
    goal_box = BOX.replace("1...1\n1.P", "1..G1\n1.P", 1)
    with pytest.raises(ValueError, match=r"is for a box task .* must have no 'G', has one at "
                                         r"row 1, column 3"):
        grid.parse_layout(goal_box, maze=False)
    assert grid.parse_layout(BOX, maze=False).goal is None
    assert grid.parse_layout(BOX).goal is None  # either, when not said
    # the committed files obey their tasks' rules
    for name in ("box5", "box9"):
        assert grid.load_layout(name, maze=False).goal is None
    for name in ("lmaze", "smaze"):
        assert grid.load_layout(name, maze=True).goal is not None
    with pytest.raises(ValueError, match="box task"):
        grid.load_layout("lmaze", maze=False)


def test_task_layout_prefers_the_parameter():
    assert grid.task_layout("box5", None, False) is grid.load_layout("box5", False)
    custom = grid.task_layout("box5", BOX, False)
    assert custom.name == grid.CUSTOM_NAME and (custom.height, custom.width) == (5, 5)
    assert grid.task_layout("box5", BOX, False) is custom  # parsed once per text


def test_largest_allowed_layout_parses():
    text = "\n".join(["1" * 32] + ["1P" + "." * 29 + "1"] + ["1" + "." * 30 + "1"] * 29 + ["1" * 32])
    lay = grid.parse_layout(text)
    assert (lay.height, lay.width) == (32, 32) and len(lay.free) == 30 * 30


def test_world_wall_boxes_match_the_wall_cells():
    lay = grid.load_layout("lmaze")
    boxes = grid.world_wall_boxes(lay)
    assert len(boxes) == len(grid.wall_boxes(lay))
    area = sum(4 * hx * hy for _, _, hx, hy in boxes)
    assert area == pytest.approx(len(lay.walls) * grid.CELL_SIZE ** 2)
