"""The scripted controller: pure pursuit toward the waypoint, slowing for close scan readings."""
from __future__ import annotations

import math

import numpy as np
import pytest
from simtest_helpers import ROOM, make_env, place

from sim import params as P
from sim.env import BIN_CENTERS, V_MIN, command_to_velocity
from sim.rollout import rollout
from sim.scripted import ScriptedController

W = P.BASELINES["mid_mid"]


def obs_with(phi: float, scan=None) -> np.ndarray:
    o = np.zeros((1, 26))
    o[0, :18] = 3.0 if scan is None else scan
    o[0, 24], o[0, 25] = math.cos(phi), math.sin(phi)
    return o


def command(obs):
    a, hidden = ScriptedController().act(obs, W)
    assert hidden is None and a.shape == (1, 2) and np.all(np.abs(a) <= 1.0)
    v, om = command_to_velocity(a, W)
    return float(v[0]), float(om[0])


def test_full_speed_straight_at_a_clear_waypoint_ahead():
    v, om = command(obs_with(0.0))
    assert v == pytest.approx(W[P.MAX_V]) and om == pytest.approx(0.0)


@pytest.mark.parametrize("phi", [0.3, 1.2, -0.5, -2.5])
def test_turns_toward_the_waypoint_and_slows_while_misaligned(phi):
    v, om = command(obs_with(phi))
    assert np.sign(om) == np.sign(phi)
    assert abs(om) == pytest.approx(min(1.5 * abs(phi), W[P.MAX_W]))
    assert v == pytest.approx(W[P.MAX_V] * max(math.cos(phi), 0.0) ** 2, abs=1e-9)


def test_slows_for_a_close_reading_ahead_and_backs_off_when_boxed_in():
    scan = np.full(18, 3.0)
    scan[7] = 0.9  # 0.9 m at -40..-20 deg: (0.9 - 0.45) / (1.4 - 0.45) of full speed
    v, om = command(obs_with(0.0, scan))
    assert v == pytest.approx(W[P.MAX_V] * 0.45 / 0.95) and om == 0.0
    scan[7] = 0.4
    v, _ = command(obs_with(0.0, scan))
    assert v == pytest.approx(V_MIN * 0.5)


def test_steers_round_an_obstacle_in_the_waypoint_bin():
    # Waypoint at +5 deg (bin 9) but bins 9-10 read 0.8 m (< 1 m: not open). Open bins are clear
    # beyond 1 m with neighbours beyond 0.6 m: the nearest to +5 deg is bin 8 (centre -10 deg).
    scan = np.full(18, 3.0)
    scan[[9, 10]] = 0.8
    _, om = command(obs_with(math.radians(5), scan))
    assert om == pytest.approx(1.5 * BIN_CENTERS[8])
    # Blocking bin 8 too leaves bin 11 (+50 deg) and bin 7 (-30 deg): -30 deg is nearer.
    scan[8] = 0.8
    _, om = command(obs_with(math.radians(5), scan))
    assert om == pytest.approx(max(1.5 * BIN_CENTERS[7], -W[P.MAX_W]))


def test_scripted_robot_collects_waypoints_in_an_empty_room(room_world):
    tr = rollout(room_world, ScriptedController(), W, n_agents=1, steps=300, seed=1)[0]
    assert tr.part("waypoint").sum() >= 10
    assert not tr.collision.any()
    assert tr.controller == "scripted"


def test_scripted_robots_do_their_rounds_in_the_cafe(cafe_world):
    tr = rollout(cafe_world, ScriptedController(), W, n_agents=10, steps=300, seed=0)[0]
    s_per_agent = tr.part("waypoint").sum(axis=0)
    assert np.median(s_per_agent) >= 5  # 45 s: a few waypoints each, toward tables and the counter
    assert tr.collision.mean() < 0.05
