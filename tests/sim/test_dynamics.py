"""Dynamics of SPEC §2: command mapping, acceleration limits, pose update, emergency stop."""
from __future__ import annotations

import math

import numpy as np
import pytest
from simtest_helpers import ROOM, action_for, make_env, place

from sim import params as P
from sim.env import DECEL, DT, V_MIN, command_to_velocity

W = P.BASELINES["mid_mid"]  # maxV 0.75, accV 1.25, maxW 0.75, accW 0.625 pi


def test_command_to_velocity_maps_the_action_box():
    v, om = command_to_velocity(np.array([[-1.0, -1.0], [1.0, 1.0], [0.0, 0.0], [3.0, -3.0]]), W)
    np.testing.assert_allclose(v, [V_MIN, W[P.MAX_V], (V_MIN + W[P.MAX_V]) / 2, W[P.MAX_V]])
    np.testing.assert_allclose(om, [-W[P.MAX_W], W[P.MAX_W], 0.0, -W[P.MAX_W]])


def run(env, action, steps):
    vs, oms = [], []
    for _ in range(steps):
        env.step(np.asarray(action, dtype=np.float64).reshape(1, env.N, 2))
        vs.append(env.v[0, 0])
        oms.append(env.om[0, 0])
    return np.array(vs), np.array(oms)


def test_linear_speed_up_at_w_accV(room_world):
    env = make_env(room_world, w=W)
    place(env, [(1.0, ROOM / 2)], [0.0])
    vs, _ = run(env, [1.0, 0.0], 6)
    dv = W[P.ACC_V] * DT  # 0.1875 m/s per step
    np.testing.assert_allclose(vs, np.minimum(dv * np.arange(1, 7), W[P.MAX_V]))


@pytest.mark.parametrize("acc_v", [0.5, 2.0])
def test_speed_up_follows_each_agents_own_w(room_world, acc_v):
    w = W.copy()
    w[P.ACC_V] = acc_v
    env = make_env(room_world, w=w)
    place(env, [(1.0, ROOM / 2)], [0.0])
    vs, _ = run(env, [1.0, 0.0], 2)
    np.testing.assert_allclose(vs, [acc_v * DT, 2 * acc_v * DT])


def test_linear_slow_down_at_2_m_s2_whatever_w_accV(room_world):
    env = make_env(room_world, w=W)
    place(env, [(1.0, ROOM / 2)], [0.0], v=0.75)
    vs, _ = run(env, action_for(0.0, 0.0, W), 4)
    np.testing.assert_allclose(vs, [0.75 - DECEL * DT, 0.75 - 2 * DECEL * DT, 0.0, 0.0], atol=1e-12)


def test_reverse_is_limited_to_minus_0_2(room_world):
    env = make_env(room_world, w=W)
    place(env, [(4.0, ROOM / 2)], [0.0])
    vs, _ = run(env, [-1.0, 0.0], 3)
    np.testing.assert_allclose(vs, [V_MIN, V_MIN, V_MIN])  # 0.3 m/s per step of slowing > 0.2


def test_angular_acceleration_at_w_accW_both_ways(room_world):
    env = make_env(room_world, w=W)
    place(env, [(ROOM / 2, ROOM / 2)], [0.0])
    dom = W[P.ACC_W] * DT  # 0.295 rad/s per step
    _, oms = run(env, [0.0, 1.0], 4)
    np.testing.assert_allclose(oms, np.minimum(dom * np.arange(1, 5), W[P.MAX_W]))
    _, oms = run(env, [0.0, -1.0], 2)
    np.testing.assert_allclose(oms, [W[P.MAX_W] - dom, W[P.MAX_W] - 2 * dom])


def test_pose_moves_along_the_mid_step_heading(room_world):
    env = make_env(room_world, w=W)
    p0, th0 = np.array([3.0, 3.0]), 0.3
    place(env, [p0], [th0], v=0.5, om=0.2)
    env.step(action_for(0.5, 0.4, W).reshape(1, 1, 2))
    v, om = 0.5, min(0.4, 0.2 + W[P.ACC_W] * DT)
    mid = th0 + 0.5 * om * DT
    np.testing.assert_allclose(env.pos[0, 0], p0 + v * DT * np.array([math.cos(mid), math.sin(mid)]))
    assert env.theta[0, 0] == pytest.approx(th0 + om * DT)


def test_noise_does_not_touch_the_dynamics(room_world):
    # Different seeds draw different noise; from the same state with the same actions the
    # robots move identically.
    envs = [make_env(room_world, n_agents=3, seed=s) for s in (1, 2)]
    for env in envs:
        place(env, [(2.0, 2.0), (5.0, 5.0), (2.0, 6.0)], [0.1, 2.0, -1.0])
    acts = np.random.default_rng(0).uniform(-1, 1, (5, 1, 3, 2))
    outs = [[env.step(a) for a in acts] for env in envs]
    np.testing.assert_array_equal(envs[0].pos, envs[1].pos)
    np.testing.assert_array_equal(envs[0].v, envs[1].v)
    assert not np.array_equal(outs[0][-1].obs, outs[1][-1].obs)


# ------------------------------------------------------------------ emergency stop

def facing_wall(room_world, seconds_to_contact: float, v: float = 0.6):
    """One robot driving at v toward the wall x = ROOM, its front ``v * seconds`` away."""
    env = make_env(room_world, w=W)
    gap = v * seconds_to_contact
    place(env, [(ROOM - 0.25 - gap, ROOM / 2)], [0.0], v=v)
    return env, env.step(action_for(v, 0.0, W).reshape(1, 1, 2))


@pytest.mark.parametrize("seconds", [0.3, 0.7])
def test_emergency_stop_under_one_second_from_a_wall(room_world, seconds):
    env, out = facing_wall(room_world, seconds)
    assert out.stop[0, 0] and not out.collision[0, 0]
    assert env.v[0, 0] == 0.0
    assert out.parts["stop"][0, 0] == W[P.STOP]


@pytest.mark.parametrize("seconds", [1.5, 2.0])
def test_no_emergency_stop_when_the_wall_is_further(room_world, seconds):
    env, out = facing_wall(room_world, seconds)
    assert not out.stop[0, 0]
    assert env.v[0, 0] == pytest.approx(0.6)
    assert out.parts["stop"][0, 0] == 0.0


def test_emergency_stop_for_another_agent_under_one_second(room_world):
    # Two robots 0.9 m apart face to face, one driving at the other at 0.5 m/s: 0.4 m gap, 0.8 s.
    env = make_env(room_world, n_agents=2, w=W)
    place(env, [(3.0, 4.0), (3.9, 4.0)], [0.0, math.pi], v=np.array([0.5, 0.0]))
    a = np.stack([action_for(0.5, 0.0, W), action_for(0.0, 0.0, W)])[None]
    out = env.step(a)
    assert out.t_social[0, 0] == pytest.approx(0.8)
    assert out.stop[0, 0] and env.v[0, 0] == 0.0


def test_emergency_stop_treats_another_agent_in_the_scan_as_standing_still(room_world):
    # Driving at 0.75 m/s at a robot 0.3 m ahead that drives away at the same speed: its
    # extrapolated motion never meets ours (t_social is the cap), but it could stop or turn at
    # any moment, and the scan-point sweep, which takes it as standing still, meets it in 0.4 s.
    env = make_env(room_world, n_agents=2, w=W)
    v = W[P.MAX_V]
    place(env, [(3.0, 4.0), (3.8, 4.0)], [0.0, 0.0], v=np.array([v, v]))
    a = np.stack([action_for(v, 0.0, W), action_for(v, 0.0, W)])[None]
    out = env.step(a)
    assert out.t_social[0, 0] == 4.0
    assert out.stop[0, 0] and env.v[0, 0] == 0.0
    assert not out.stop[0, 1] and env.v[0, 1] == pytest.approx(v)
