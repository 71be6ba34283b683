"""Room centres and doorways (planner/places.py) on grids whose rooms are known."""

import numpy as np
import pytest

from hfnav.planner.places import PlaceSettings, find_places

RES_M = 0.1


def rooms_in_a_row(widths_cells, height=40, door=(17, 23)):
    """Rooms side by side, walls one cell thick, each with a doorway of rows ``door`` (0.6 m: a C-space
    doorway, the chair's width already taken off)."""
    total = sum(widths_cells) + len(widths_cells) + 1
    occ = np.zeros((height + 2, total), bool)
    occ[0], occ[-1], occ[:, 0], occ[:, -1] = True, True, True, True
    walls, x = [], 0
    for w in widths_cells[:-1]:
        x += w + 1
        occ[:, x] = True
        occ[1 + door[0] : 1 + door[1], x] = False
        walls.append(x)
    return occ, walls


def test_two_rooms_and_their_doorway():
    occ, (wall,) = rooms_in_a_row([30, 30])
    places = find_places(occ, RES_M)
    assert places.kind == ("room", "room", "door")
    rooms, door = places.ij[:2], places.ij[2]
    assert sorted(np.sign(rooms[:, 1] - wall)) == [-1, 1]  # one centre on each side of the wall
    assert abs(door[1] - wall) <= 1 and 18 <= door[0] <= 23  # in the doorway
    # Every free cell belongs to one of the two rooms.
    assert set(np.unique(places.room_labels[~occ])) == {1, 2}


def test_three_rooms_give_two_doorways_and_largest_room_first():
    occ, walls = rooms_in_a_row([20, 40, 25])
    places = find_places(occ, RES_M)
    assert places.kind.count("room") == 3 and places.kind.count("door") == 2
    assert walls[0] < places.ij[0, 1] < walls[1]  # the 40-cell room is the largest
    doors = places.ij[np.array(places.kind) == "door"]
    assert sorted(int(np.argmin([abs(d[1] - w) for w in walls])) for d in doors) == [0, 1]  # one per wall
    assert all(min(abs(d[1] - w) for w in walls) <= 1 for d in doors)


def test_places_turn_with_the_map():
    occ, _ = rooms_in_a_row([30, 22, 26])
    a = find_places(occ, RES_M)
    b = find_places(occ.T.copy(), RES_M)
    assert a.kind == b.kind
    np.testing.assert_array_equal(a.ij[:, ::-1], b.ij)


def test_open_and_closed_grids():
    open_grid = find_places(np.zeros((30, 30), bool), RES_M)
    assert open_grid.kind == ("room",)
    assert tuple(open_grid.ij[0]) in {(14, 14), (14, 15), (15, 14), (15, 15)}
    closed = find_places(np.ones((10, 10), bool), RES_M)
    assert closed.ij.shape == (0, 2) and closed.kind == ()
    # Patches too small to be rooms (between furniture) are not places.
    small = find_places(np.zeros((8, 8), bool), RES_M, PlaceSettings(min_room_area_m2=1.0))
    assert small.kind == ()


def test_bad_arguments():
    with pytest.raises(ValueError, match="2D"):
        find_places(np.zeros(5, bool), RES_M)
    with pytest.raises(ValueError, match="resolution_m"):
        find_places(np.zeros((5, 5), bool), 0.0)
    with pytest.raises(ValueError, match="max_places"):
        PlaceSettings(max_places=0)


def test_route_directions_follow_the_corridor_round_its_corner():
    from hfnav.planner.places import route_directions

    # An L corridor three cells wide: east along the bottom, then north up the right side.
    occ = np.ones((30, 30), bool)
    occ[1:4, 1:28] = False
    occ[1:28, 25:28] = False
    goal = np.zeros_like(occ)
    goal[27, 26] = True
    d = route_directions(occ, goal, lookahead_cells=4)
    norm = np.hypot(d[0], d[1])
    free = ~occ & ~goal
    np.testing.assert_allclose(norm[free], 1.0, atol=1e-12)
    assert (norm[occ | goal] == 0).all()
    assert (d[0, 2, 2:18] > 0.95).all()  # along the bottom: east
    assert (d[1, 10:22, 26] > 0.95).all()  # up the side: north
    # A cell no goal reaches has no heading.
    occ2 = occ.copy()
    occ2[1:4, 10] = True
    d2 = route_directions(occ2, goal, lookahead_cells=4)
    assert (np.hypot(d2[0], d2[1])[2, 2:10] == 0).all()
    with pytest.raises(ValueError, match="lookahead_cells"):
        route_directions(occ, goal, lookahead_cells=0)
