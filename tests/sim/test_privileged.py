"""The privileged state of the asymmetric critic, on hand-made scenes with known answers."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from sim import privileged as PV
from sim.world import MAX_RANGE, N_BINS


def scene(pos, theta, v, wp):
    pos = np.asarray(pos, float)[None]
    n = pos.shape[1]
    return SimpleNamespace(pos=pos, theta=np.asarray(theta, float)[None], v=np.asarray(v, float)[None],
                           om=np.zeros((1, n)), clean_scan=np.full((1, n, N_BINS), MAX_RANGE),
                           agent_scan=np.full((1, n, N_BINS), MAX_RANGE),
                           waypoints_xy=lambda: np.asarray(wp, float)[None])


def neighbour(state, agent, k):
    base = 2 * N_BINS + 5 + k * PV.PER_NEIGHBOUR
    return state[0, agent, base:base + PV.PER_NEIGHBOUR]


def test_two_robots_driving_at_each_other():
    # 0 at the origin facing +x, 1 two metres ahead facing back, both at 0.5 m/s; 2 far away.
    s = PV.privileged_state(scene([[0, 0], [2, 0], [10, 10]], [0, math.pi, 0], [0.5, 0.5, 0.0],
                                  [[0, 3], [2, 0], [10, 10]]))
    assert s.shape == (1, 3, PV.DIM) and s.dtype == np.float32
    ttc = (2.0 - PV.CONTACT) / 1.0  # closing at 1 m/s until the circumscribed circles touch
    for agent in (0, 1):  # the scene is symmetric: each sees the other 2 m straight ahead
        px, py, vx, vy, dist, t, present = neighbour(s, agent, 0)
        assert px * PV.NEIGHBOUR_RANGE == pytest.approx(2.0, abs=1e-6) and py == pytest.approx(0.0, abs=1e-6)
        assert vx == pytest.approx(-1.0, abs=1e-6) and vy == pytest.approx(0.0, abs=1e-6)
        assert dist * PV.NEIGHBOUR_RANGE == pytest.approx(2.0) and present == 1.0
        assert t * PV.TTC_CAP == pytest.approx(ttc, abs=1e-5)
    assert not neighbour(s, 0, 1).any()  # agent 2 is beyond NEIGHBOUR_RANGE: an absent slot is zeros
    k = 2 * N_BINS
    assert s[0, 0, k] == pytest.approx(0.5)  # own speed
    # waypoint of agent 0 straight to its left, 3 m away
    assert s[0, 0, k + 2] == pytest.approx(0.0, abs=1e-6) and s[0, 0, k + 3] == pytest.approx(1.0)
    assert s[0, 0, k + 4] == pytest.approx(3.0 / PV.WAYPOINT_CAP)


def test_robots_moving_apart_never_meet_and_touching_ones_have_zero():
    apart = PV.privileged_state(scene([[0, 0], [2, 0]], [math.pi, 0], [0.5, 0.5], [[0, 0], [0, 0]]))
    assert neighbour(apart, 0, 0)[5] * PV.TTC_CAP == pytest.approx(PV.TTC_CAP)
    touching = PV.privileged_state(scene([[0, 0], [0.5, 0]], [0, 0], [0, 0], [[0, 0], [0, 0]]))
    assert neighbour(touching, 0, 0)[5] == 0.0


def test_a_lone_robot_has_no_neighbours():
    s = PV.privileged_state(scene([[1, 1]], [0], [0.3], [[2, 1]]))
    assert not s[0, 0, 2 * N_BINS + 5:].any()
