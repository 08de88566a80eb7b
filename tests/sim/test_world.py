"""Compiled layouts: free space, Dijkstra waypoints (the ``ahead`` table), the scan table, banks."""
from __future__ import annotations

import math

import numpy as np
import pytest
from simtest_helpers import ROOM, room_ray_range, square_room

from sim.bank import World
from sim.env import NavEnv
from sim.geometry import point_segment_distance, points_in_polygon
from sim.world import CELL, FREE_CLEARANCE, N_ANGLES, WAYPOINT_SPACING


def follow(comp, g: int, node: int) -> list[int]:
    nodes = [node]
    for _ in range(10_000):
        if node == comp.goal_nodes[g]:
            return nodes
        node = int(comp.ahead[g, node])
        assert node >= 0
        nodes.append(node)
    raise AssertionError("the ahead table loops")


@pytest.mark.parametrize("world_name", ["cafe_world", "maze_world"])
def test_free_space_keeps_clear_of_everything(world_name, request):
    comp = request.getfixturevalue(world_name).layouts[0]
    free = comp.cell_center(comp.free_nodes)
    assert len(free) > 1000
    assert point_segment_distance(free, comp.segments).min() >= FREE_CLEARANCE - 1e-9
    for ob in comp.layout.obstacles:
        assert not points_in_polygon(free, ob.polygon).any()
    assert set(comp.goal_nodes.tolist()) <= set(comp.free_nodes.tolist())


@pytest.mark.parametrize("world_name", ["cafe_world", "maze_world"])
def test_waypoints_lead_to_every_goal_about_1_5_m_apart(world_name, request):
    comp = request.getfixturevalue(world_name).layouts[0]
    rng = np.random.default_rng(0)
    free = set(comp.free_nodes.tolist())
    for _ in range(40):
        g = int(rng.integers(len(comp.goal_nodes)))
        start = int(rng.choice(comp.free_nodes))
        nodes = follow(comp, g, start)
        assert set(nodes) <= free
        xy = comp.cell_center(np.array(nodes))
        hops = np.linalg.norm(np.diff(xy, axis=0), axis=1)
        if len(hops) > 1:
            # Path length per hop is 1.5 m (+ one cell); the straight hop is shorter on bends.
            assert hops[:-1].max() <= WAYPOINT_SPACING + CELL * math.sqrt(2) + 1e-9
            assert hops[:-1].min() >= 1.0
        # Path cost strictly falls toward the goal.
        d = comp.dist[g, nodes]
        assert np.all(np.diff(d) < 0) and d[-1] == 0.0


def test_scan_table_is_the_windowed_minimum_of_one_degree_rays(room_world):
    comp = room_world.layouts[0]
    nx, ny = comp.shape
    assert comp.scan.shape == (nx, ny, N_ANGLES) and (nx, ny) == (80, 80)
    for ix, iy, k in [(10, 10, 0), (3, 70, 95), (40, 40, 200), (78, 1, 359), (25, 61, 300)]:
        p = comp.cell_center(np.array(ix * ny + iy))
        expected = min(room_ray_range(p, math.radians(k + j + 0.5)) for j in range(20))
        assert float(comp.scan[ix, iy, k]) == pytest.approx(expected, abs=3e-3)  # float16


def test_a_bank_steps_environments_on_different_layouts():
    small = square_room(5.0, name="small")
    world = World.build([square_room(), small])
    assert len(world) == 2
    assert world.scan.shape[0] == 80 * 80 + 50 * 50 and list(world.cell_offset) == [0, 6400]
    env = NavEnv(world, n_envs=4, n_agents=3, seed=0)
    env.reset()
    np.testing.assert_array_equal(env.layout_id, [0, 1, 0, 1])
    rng = np.random.default_rng(0)
    for _ in range(50):
        out = env.step(rng.uniform(-1, 1, (4, 3, 2)))
    assert np.all(env.pos[1::2] < 5.0) and np.all(env.pos[0::2] < ROOM)
    # A robot in the small room sees its walls, not the big room's: face a wall 1 m away.
    env.pos[1] = [(4.0, 2.5), (1.0, 1.0), (1.0, 4.0)]
    env.theta[1, 0] = 0.0
    scan = env._scan()
    assert scan[1, 0, 8] == pytest.approx(1.0, abs=0.03) and scan[1, 0, 9] == pytest.approx(1.0, abs=0.03)
    assert out.obs.shape == (4, 3, 26)
