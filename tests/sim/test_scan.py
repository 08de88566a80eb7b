"""The 18-bin scan (SPEC §3): static table lookups, thin obstacles, other robots."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sim.bank import World
from sim.env import MAX_RANGE
from sim.layout import Layout, Obstacle, box_walls
from sim.world import N_BINS

from simtest_helpers import ROOM, make_env, place, pole, room_ray_range, square_room

TOL = 0.03  # the table is on a 0.1 m grid, float16, bilinear between cells


def expected_room_scan(p, heading_deg: int) -> np.ndarray:
    """Bin b (robot frame -180 + 20 b .. -180 + 20 (b + 1) degrees): the minimum over its 20
    one-degree rays at +0.5, +1.5, ... +19.5 degrees of the distance to the room's walls."""
    out = np.empty(N_BINS)
    for b in range(N_BINS):
        rays = [math.radians(heading_deg - 180 + 20 * b + j + 0.5) for j in range(20)]
        out[b] = min(room_ray_range(p, a) for a in rays)
    return out


@pytest.mark.parametrize("p, heading", [
    ((1.0, 1.0), 0), ((1.0, 1.0), 45), ((0.6, 4.0), 90), ((2.2, 6.9), -120), ((4.0, 4.0), 17),
    ((7.3, 0.55), 163),
])
def test_scan_in_empty_square_room(room_world, p, heading):
    env = make_env(room_world)
    place(env, [p], [math.radians(heading)])
    # Within 0.15 m of the 3 m cap a cell's capped neighbours pull the blend down by a few cm
    # more, so compare below 2.85 m.
    np.testing.assert_allclose(np.minimum(env.clean_scan[0, 0], 2.85),
                               np.minimum(expected_room_scan(p, heading), 2.85), atol=TOL)


def test_scan_bins_are_robot_relative(room_world):
    # Facing a wall 1 m away, the two bins either side of straight ahead (8: -20..0 deg,
    # 9: 0..20 deg) read ~1 m, and the bins straight behind (0 and 17) read 3 m.
    env = make_env(room_world)
    place(env, [(ROOM - 1.0, 4.0)], [0.0])
    s = env.clean_scan[0, 0]
    assert s[8] == pytest.approx(1.0, abs=TOL) and s[9] == pytest.approx(1.0, abs=TOL)
    assert s[0] == pytest.approx(MAX_RANGE) and s[17] == pytest.approx(MAX_RANGE)


def test_thin_pole_inside_one_bin_is_seen():
    # Robot at the centre of the room (walls 4 m away: every bin reads 3 m), a 6 cm pole 1.5 m
    # away at +10 degrees, the middle of bin 9 (0 .. 20 degrees).
    c = (ROOM / 2, ROOM / 2)
    px, py = c[0] + 1.5 * math.cos(math.radians(10)), c[1] + 1.5 * math.sin(math.radians(10))
    world = World.build(square_room(obstacles=[pole(px, py)]))
    env = make_env(world)
    place(env, [c], [0.0])
    s = env.clean_scan[0, 0]
    # Rays at 9.5 and 10.5 degrees hit the pole's near face x = px - 0.03.
    face = min((px - 0.03 - c[0]) / math.cos(math.radians(a)) for a in (9.5, 10.5))
    assert s[9] == pytest.approx(face, abs=TOL)
    others = np.delete(s, 9)
    np.testing.assert_allclose(others, MAX_RANGE, atol=1e-6)


def test_pole_on_a_bin_border_is_seen_by_both_bins():
    # The pole straddles the 20-degree border of bins 9 and 10, 1 m away: both bins see it,
    # whatever the four table cells around the robot say (they disagree there).
    c = (ROOM / 2 + 0.03, ROOM / 2 + 0.04)
    px, py = c[0] + math.cos(math.radians(20)), c[1] + math.sin(math.radians(20))
    world = World.build(square_room(obstacles=[pole(px, py)]))
    env = make_env(world)
    place(env, [c], [0.0])
    s = env.clean_scan[0, 0]
    assert s[9] < 1.0 and s[10] < 1.0
    assert s[9] == pytest.approx(0.97, abs=0.04) and s[10] == pytest.approx(0.97, abs=0.04)


def test_wall_end_close_ahead_is_seen():
    # A wall x = x0 + 0.274 that starts 0.154 m to the robot's left and runs away from it (a door
    # jamb seen end-on, 0.31 m away at +29 degrees): bin 10 (20..40 deg) must see it at ~0.315 m
    # (its ray at 29.5 deg is the first to hit), bin 9 (0..20 deg) looks past it.
    x0, y0 = 3.0, 3.0
    jamb = [(x0 + 0.274, y0 + 0.154, x0 + 0.274, y0 + 3.0)]
    walls = np.asarray(box_walls(0, 0, ROOM, ROOM) + jamb, dtype=np.float64)
    world = World.build(Layout("jamb", 0, (0.0, 0.0, ROOM, ROOM), walls))
    env = make_env(world)
    for dx, dy in ((0.0, 0.0), (0.03, 0.0), (0.0, 0.05), (0.07, 0.02)):  # anywhere between cells
        p = (x0 + dx, y0 + dy)
        jx, jy = 0.274 - dx, 0.154 - dy
        place(env, [p], [0.0])
        s = env.clean_scan[0, 0]
        first = math.atan2(jy, jx)
        ray = math.radians(math.ceil(math.degrees(first) - 0.5) + 0.5)  # first 1-degree ray past the end
        assert s[10] == pytest.approx(jx / math.cos(ray), abs=TOL), (dx, dy)
        assert s[9] > 1.0


def test_other_robot_is_seen_at_its_near_face(room_world):
    # Robot B 2 m from A at +10 degrees (middle of A's bin 9), turned to face A: A sees B's near
    # face at 2 - 0.25 m, in bin 9 only (the face subtends +-8 degrees). B sees A's nearest
    # corner (A is turned 10 degrees from the line of sight) near its bin 0 / bin 17 border.
    env = make_env(room_world, n_agents=2)
    a = np.array([ROOM / 2 - 0.7, ROOM / 2])
    bearing = math.radians(10)
    b = a + 2.0 * np.array([math.cos(bearing), math.sin(bearing)])
    place(env, [a, b], [0.0, bearing])
    s = env.clean_scan[0]
    assert s[0, 9] == pytest.approx(1.75, abs=0.01)
    np.testing.assert_allclose(np.delete(s[0], 9), MAX_RANGE)
    corner = math.hypot(2.0 * math.cos(bearing) - 0.25, 2.0 * math.sin(bearing) - 0.25)  # A's frame
    assert min(s[1, 0], s[1, 17]) == pytest.approx(corner, abs=0.02)


def test_other_robot_beyond_range_is_not_seen(room_world):
    # B 3.3 m ahead of A: its face is beyond the 3 m cap, so the bins ahead read 3 m.
    env = make_env(room_world, n_agents=2)
    place(env, [(2.3, 4.0), (2.3 + 3.3, 4.0)], [0.0, 0.0])
    np.testing.assert_allclose(env.clean_scan[0, 0, 7:11], MAX_RANGE)


def test_observation_scan_is_noisy_clean_scan(room_world):
    env = make_env(room_world, n_agents=4)
    obs = env.step(np.zeros((1, 4, 2))).obs
    diff = obs[0, :, :N_BINS] - env.clean_scan[0]
    inside = (env.clean_scan[0] > 0.2) & (env.clean_scan[0] < MAX_RANGE - 0.2)  # not clipped
    assert np.all(np.abs(diff[inside]) < 0.3)
    assert 0.02 < np.std(diff[inside]) < 0.08  # N(0, 0.05)
