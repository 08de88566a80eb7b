"""Reward components of SPEC §4, by hand, and t_social / r_social."""
from __future__ import annotations

import math

import numpy as np
import pytest
from simtest_helpers import ROOM, action_for, make_env, place

from sim import params as P
from sim.env import DT, R_BASE, SOCIAL_TAUS, T_SOCIAL_MAX
from sim.world import CELL

W = P.BASELINES["mid_mid"]


def set_waypoint(env, xy) -> np.ndarray:
    """Make the cell containing ``xy`` agent 0's current waypoint; returns its centre."""
    comp = env.world.layouts[0]
    ix, iy = int(xy[0] // CELL), int(xy[1] // CELL)
    env.wp_node[0, 0] = ix * comp.shape[1] + iy
    env._refresh_distance()
    return comp.cell_center(env.wp_node[0, 0])


def test_reward_components_of_a_two_step_move(room_world):
    # Straight at a waypoint on the x axis from rest, full forward: speeds w_accV*DT and
    # 2 w_accV*DT, so the robot gets v1 DT and v2 DT closer. It starts 1 + v1 DT + v2 DT / 2
    # from the waypoint: 1 + v2 DT / 2 after step 1 (not reached), 1 - v2 DT / 2 after step 2.
    env = make_env(room_world, w=W)
    place(env, [(1.0, ROOM / 2)], [0.0])
    wp = set_waypoint(env, (5.05, 4.05))
    v1, v2 = W[P.ACC_V] * DT, 2 * W[P.ACC_V] * DT
    start = wp - np.array([1.0 + v1 * DT + 0.5 * v2 * DT, 0.0])
    place(env, [start], [0.0])
    a = np.array([1.0, 0.0]).reshape(1, 1, 2)

    out1 = env.step(a)
    dd = -v1 * DT
    r_wd1 = -np.sign(dd) * math.sqrt(abs(dd) / DT / W[P.MAX_V])
    assert out1.parts["base"][0, 0] == R_BASE
    assert out1.parts["waypointDist"][0, 0] == pytest.approx(r_wd1)
    assert out1.parts["waypoint"][0, 0] == 0.0
    assert out1.parts["stop"][0, 0] == 0.0 and out1.parts["social"][0, 0] == 0.0
    assert out1.reward[0, 0] == pytest.approx(R_BASE + 0.1 * r_wd1)
    assert env.prev_d[0, 0] == pytest.approx(1.0 + 0.5 * v2 * DT)

    out2 = env.step(a)
    dd = -v2 * DT
    r_wd2 = math.sqrt(abs(dd) / DT / W[P.MAX_V])
    assert out2.parts["waypointDist"][0, 0] == pytest.approx(r_wd2)
    assert out2.parts["waypoint"][0, 0] == 1.0
    assert out2.reward[0, 0] == pytest.approx(R_BASE + 0.1 * r_wd2 + 1.0)
    # The next waypoint is given at once, and the distance reward now measures to it.
    new_wp = env.waypoints_xy()[0, 0]
    assert not np.allclose(new_wp, wp)
    assert env.prev_d[0, 0] == pytest.approx(np.linalg.norm(new_wp - env.pos[0, 0]))


def test_waypoint_distance_reward_is_negative_going_away(room_world):
    env = make_env(room_world, w=W)
    place(env, [(4.0, 4.05)], [math.pi], v=0.5)  # facing away from the waypoint, on its axis
    set_waypoint(env, (6.05, 4.05))
    out = env.step(action_for(0.5, 0.0, W).reshape(1, 1, 2))
    assert out.parts["waypointDist"][0, 0] == pytest.approx(-math.sqrt(0.5 * DT / DT / W[P.MAX_V]))


def head_on(room_world, gap_seconds_times_closing: float, limit: float, distance_cap: bool = False):
    """A at x, heading +x, commanding 0.5 m/s; B ahead heading -x, currently at 0.5 m/s:
    closing speed 1 m/s, so the TTC of their squares is the gap between their faces in metres."""
    w = W.copy()
    w[P.SOCIAL_LIMIT] = limit
    env = make_env(room_world, n_agents=2, w=w)
    gap = gap_seconds_times_closing
    place(env, [(1.5, 4.0), (1.5 + 0.5 + gap, 4.0)], [0.0, math.pi], v=np.array([0.5, 0.5]))
    a = np.stack([action_for(0.5, 0.0, w), action_for(0.5, 0.0, w)])[None]
    return w, env.step(a)


@pytest.mark.parametrize("limit, fires", [(2.01, True), (1.99, False), (2.0, False), (4.0, True), (0.0, False)])
def test_social_reward_fires_exactly_below_the_limit(room_world, limit, fires):
    # Faces 2 m - 1 mm apart, closing at 1 m/s: they touch at 1.999 s, sampled (0.2 s steps
    # beyond 1 s) as t_social = 2.0 s.
    w, out = head_on(room_world, 1.999, limit)
    assert out.t_social[0, 0] == pytest.approx(2.0)
    assert out.t_social[0, 1] == pytest.approx(2.0)  # symmetric
    assert not out.stop.any()
    assert out.parts["social"][0, 0] == (w[P.SOCIAL] if fires else 0.0)


@pytest.mark.parametrize("ttc", [0.35, 0.95, 1.3, 2.3, 2.45])  # centres < 3 m apart
def test_t_social_is_the_first_sampled_time_of_contact(room_world, ttc):
    _, out = head_on(room_world, ttc, 0.0)
    first = SOCIAL_TAUS[np.argmax(SOCIAL_TAUS >= ttc - 1e-9)]
    assert out.t_social[0, 0] == pytest.approx(first)
    assert ttc <= out.t_social[0, 0] < ttc + 0.2 + 1e-9


def test_t_social_ignores_agents_beyond_3_m_and_caps_at_4_s(room_world):
    _, out = head_on(room_world, 2.6, 4.0)  # centres 3.1 m apart, on a collision course
    assert out.t_social[0, 0] == T_SOCIAL_MAX and out.parts["social"][0, 0] == 0.0


def test_t_social_of_agents_moving_apart_is_the_cap(room_world):
    env = make_env(room_world, n_agents=2, w=W)
    place(env, [(3.0, 4.0), (4.0, 4.0)], [math.pi, 0.0], v=np.array([0.5, 0.5]))
    out = env.step(np.stack([action_for(0.5, 0.0, W)] * 2)[None])
    np.testing.assert_array_equal(out.t_social[0], [T_SOCIAL_MAX, T_SOCIAL_MAX])
