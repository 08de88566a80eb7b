"""Layouts: deterministic geometry from (name, seed); the cafe as the issue describes it."""
from __future__ import annotations

import hashlib

import numpy as np
import pytest

from sim.errors import LayoutError
from sim.geometry import point_segment_distance, points_in_polygon
from sim.layout import LAYOUT_NAMES, box_walls, cafe, make_layout, maze


def same_layout(a, b) -> bool:
    return (a.bounds == b.bounds and np.array_equal(a.walls, b.walls)
            and len(a.obstacles) == len(b.obstacles)
            and all(x.kind == y.kind and np.array_equal(x.polygon, y.polygon)
                    for x, y in zip(a.obstacles, b.obstacles)))


@pytest.mark.parametrize("name", LAYOUT_NAMES)
@pytest.mark.parametrize("seed", [0, 3])
def test_layouts_are_deterministic_from_their_seed(name, seed):
    a, b = make_layout(name, seed), make_layout(name, seed)
    assert a.name == name and a.seed == seed
    assert same_layout(a, b)


@pytest.mark.parametrize("name", LAYOUT_NAMES)
def test_obstacles_lie_inside_the_walls(name):
    lay = make_layout(name, 1)
    x0, y0, x1, y1 = lay.bounds
    for ob in lay.obstacles:
        p = ob.polygon
        assert p.shape[1] == 2 and len(p) >= 3
        assert np.all(p[:, 0] >= x0 - 0.05) and np.all(p[:, 0] <= x1) and np.all(p[:, 1] >= y0 - 0.05)
        assert np.all(p[:, 1] <= y1)
    segs = lay.segments()
    assert segs.shape == (len(lay.walls) + sum(len(o.polygon) for o in lay.obstacles), 4)


def test_mazes_vary_with_the_seed():
    sizes = set()
    for seed in range(8):
        m = maze(seed)
        w, h = m.bounds[2], m.bounds[3]
        assert 3 * 2.2 - 1e-9 <= w <= 6 * 3.0 + 1e-9 and 3 * 2.2 - 1e-9 <= h <= 5 * 3.0 + 1e-9
        sizes.add((round(w, 3), round(h, 3), len(m.walls), len(m.obstacles)))
    assert len(sizes) == 8
    assert not same_layout(maze(0), maze(1))


def test_unknown_layout_is_refused_with_the_choices():
    with pytest.raises(LayoutError, match="unknown layout 'kitchen'.*cafe.*maze"):
        make_layout("kitchen")


def test_box_walls_leave_the_door_gaps():
    segs = np.array(box_walls(0, 0, 4, 3, doors=[("b", 1.0, 2.0), ("l", 0.5, 1.0)]))
    bottom = segs[(segs[:, 1] == 0) & (segs[:, 3] == 0)]
    np.testing.assert_allclose(sorted(map(tuple, bottom)), [(0, 0, 1, 0), (2, 0, 4, 0)])
    left = segs[(segs[:, 0] == 0) & (segs[:, 2] == 0)]
    np.testing.assert_allclose(sorted(map(tuple, left)), [(0, 0, 0, 0.5), (0, 1, 0, 3)])


# ---------------------------------------------------------------- the cafe

@pytest.mark.parametrize("seed", [0, 1, 2])
def test_cafe_has_tables_chairs_counter_and_a_closed_entrance(seed):
    c = cafe(seed)
    kinds = [o.kind for o in c.obstacles]
    assert c.bounds == (0.0, 0.0, 14.0, 10.0)
    assert 8 <= kinds.count("table") <= 10
    assert kinds.count("chair") >= 2 * kinds.count("table")
    assert kinds.count("counter") == 1
    # The entrance: a gap in the bottom wall, closed by a door so robots stay inside.
    bottom = c.walls[(c.walls[:, 1] == 0) & (c.walls[:, 3] == 0)]
    covered = sum(abs(s[2] - s[0]) for s in bottom)
    assert covered == pytest.approx(14.0 - 1.4)
    door = [o for o in c.obstacles if o.kind == "door"]
    assert len(door) == 1 and np.ptp(door[0].polygon[:, 0]) == pytest.approx(1.4)


def _polygon_gap(a: np.ndarray, b: np.ndarray) -> float:
    ea = np.concatenate([a, np.roll(a, -1, axis=0)], axis=1)
    eb = np.concatenate([b, np.roll(b, -1, axis=0)], axis=1)
    return min(point_segment_distance(a, eb).min(), point_segment_distance(b, ea).min())


@pytest.mark.parametrize("seed", [0, 1])
def test_cafe_aisles_are_at_least_1_2_m(seed):
    c = cafe(seed)
    group, g = [], -1  # a table and the chairs listed after it form one cluster
    for ob in c.obstacles:
        g += ob.kind == "table"
        group.append(g if ob.kind in ("table", "chair") else -1 - len(group))
    furniture = [(i, o) for i, o in enumerate(c.obstacles) if o.kind != "door"]
    gaps = [_polygon_gap(a.polygon, b.polygon) for i, a in furniture for j, b in furniture
            if i < j and group[i] != group[j]]
    assert min(gaps) >= 1.2
    walls_gap = min(point_segment_distance(o.polygon, c.walls).min() for _, o in furniture)
    assert walls_gap >= 0.6


def test_cafe_goals_are_at_the_counter_and_tables_in_free_space():
    c = cafe(0)
    counter, tables = c.goal_groups
    assert len(counter) == 3 and len(tables) == 9
    assert np.all(c.goals[counter, 0] > 11.5)  # in front of the counter (x 12.5 .. 13.3)
    segs = c.segments()
    assert point_segment_distance(c.goals, segs).min() >= 0.4
    for ob in c.obstacles:
        assert not points_in_polygon(c.goals, ob.polygon).any()


#: digests of seeds 0-3 from the generator before layout growth existed (commit 85c6af4): the
#: shipped policy was trained on these layouts, so growth 1 must keep them bit for bit
BEFORE_GROWTH = {"maze": ["751df57c03ca2986", "17c017ee185bfc65", "08a8c931d00583fb", "9084fe75c002429e"],
                 "room": ["d6c148bb481dec23", "a99713b2230506bb", "066dab50513dee83", "650cb89ecd757aec"]}


def _digest(lay) -> str:
    raw = np.asarray(lay.bounds, float).tobytes() + np.ascontiguousarray(lay.segments()).tobytes()
    return hashlib.sha256(raw).hexdigest()[:16]


@pytest.mark.parametrize("name", ["maze", "room"])
def test_growth_one_keeps_every_training_layout_and_growth_enlarges_the_largest(name):
    assert [_digest(make_layout(name, seed, 1.0)) for seed in range(4)] == BEFORE_GROWTH[name]
    area = lambda lay: (lay.bounds[2] - lay.bounds[0]) * (lay.bounds[3] - lay.bounds[1])  # noqa: E731
    plain = [area(make_layout(name, s)) for s in range(24)]
    grown = [area(make_layout(name, s, 1.6)) for s in range(24)]
    # the default ranges top out at 6 x 5 cells of 3 m (270 m²) and 15 x 11 m (165 m²)
    assert max(plain) <= {"maze": 270.0, "room": 165.0}[name] + 1e-9
    assert max(grown) > 1.3 * max(plain) and np.median(grown) > 1.3 * np.median(plain)


def test_a_grown_room_is_furnished_in_proportion():
    plain = [len(make_layout("room", s).obstacles) for s in range(24)]
    grown = [len(make_layout("room", s, 1.6).obstacles) for s in range(24)]
    assert np.mean(grown) > 1.3 * np.mean(plain)


@pytest.mark.parametrize("name, growth, message", [("maze", 0.5, "growth must be a finite number in"),
                                                   ("room", float("nan"), "growth must be a finite number in"),
                                                   ("room", 2.5, "growth must be a finite number in"),
                                                   ("cafe", 1.6, "'cafe' has a fixed size")])
def test_bad_growth_is_refused(name, growth, message):
    with pytest.raises(LayoutError, match=message):
        make_layout(name, 0, growth)
