"""Collisions: no robot ever ends a step inside a wall, an obstacle or another robot."""
from __future__ import annotations

import math

import numpy as np
import pytest
from simtest_helpers import ROOM, action_for, make_env, place, square_room

from sim import params as P
from sim.bank import World
from sim.env import _OBSTACLE_TAUS, DT, ROBOT_HALF, SOCIAL_TAUS, NavEnv, _arc
from sim.geometry import point_segment_distance, square_corners, squares_overlap
from sim.layout import Obstacle, rect

W = P.BASELINES["mid_mid"]


def _cross(ax, ay, bx, by):
    return ax * by - ay * bx


def squares_touch_segments(pos, theta, segs, half=ROBOT_HALF - 1e-6) -> np.ndarray:
    """Independent exact test, ``(A,)``: a segment end inside the square or a square edge
    properly crossing a segment (from the corners, by orientation signs). Only squares with a
    segment within their circumradius can touch one; the others are skipped."""
    out = np.zeros(len(pos), bool)
    near = np.flatnonzero(point_segment_distance(pos, segs).min(axis=1) <= half * math.sqrt(2) + 1e-9)
    if len(near):
        out[near] = _touch(pos[near], theta[near], segs, half)
    return out


def _touch(pos, theta, segs, half) -> np.ndarray:
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    out = np.zeros(len(pos), bool)
    for end in (segs[:, :2], segs[:, 2:]):
        dx, dy = end[None, :, 0] - pos[:, 0:1], end[None, :, 1] - pos[:, 1:2]
        inside = (np.abs(dx * c + dy * s) <= half) & (np.abs(-dx * s + dy * c) <= half)
        out |= inside.any(axis=1)
    corners = square_corners(pos, theta, half)  # (A, 4, 2)
    p, q = corners[:, :, None, :], np.roll(corners, -1, axis=1)[:, :, None, :]  # edges (A, 4, 1, 2)
    a, b = segs[None, None, :, :2], segs[None, None, :, 2:]
    d1 = _cross(*(q - p).transpose(3, 0, 1, 2), *(a - p).transpose(3, 0, 1, 2))
    d2 = _cross(*(q - p).transpose(3, 0, 1, 2), *(b - p).transpose(3, 0, 1, 2))
    d3 = _cross(*(b - a).transpose(3, 0, 1, 2), *(p - a).transpose(3, 0, 1, 2))
    d4 = _cross(*(b - a).transpose(3, 0, 1, 2), *(q - a).transpose(3, 0, 1, 2))
    out |= ((d1 * d2 < 0) & (d3 * d4 < 0)).any(axis=(1, 2))
    return out


def robots_overlap(env: NavEnv) -> int:
    d = env.pos[:, None, :, :] - env.pos[:, :, None, :]
    dth = env.theta[:, None, :] - env.theta[:, :, None]
    th1 = np.broadcast_to(env.theta[:, :, None], dth.shape)
    ov = squares_overlap(d, dth, th1, ROBOT_HALF - 1e-6)
    ov[:, np.arange(env.N), np.arange(env.N)] = False
    return int(ov.sum())


def test_the_independent_check_itself():
    segs = np.array([[1.0, -1.0, 1.0, 1.0]])  # the line x = 1
    pos = np.array([[0.74, 0.0], [0.76, 0.0], [0.7, 0.0], [0.0, 0.0]])
    th = np.array([0.0, 0.0, math.pi / 4, 0.0])  # 0.7 + 0.354 > 1 for the diagonal one
    np.testing.assert_array_equal(squares_touch_segments(pos, th, segs), [False, True, True, False])


@pytest.mark.parametrize("world_name, steps", [("cafe_world", 2500), ("maze_world", 1000)])
def test_no_robot_inside_anything_after_random_steps(world_name, steps, request):
    # Cafe: 4 environments x 2,500 steps of 10 agents = 10,000 environment steps (100,000
    # agent-steps); the maze (wall stubs seen end-on) 4,000. Half of the steps with forward-biased
    # actions, so robots keep pushing into things; each episode is 400 steps (auto-reset).
    world = request.getfixturevalue(world_name)
    E, N = 4, 10
    env = NavEnv(world, n_envs=E, n_agents=N, max_steps=400, seed=3)
    env.reset()
    segs = world.layouts[0].segments
    rng = np.random.default_rng(0)
    collisions = stops = 0
    for t in range(steps):
        a = rng.uniform(-1.0, 1.0, (E, N, 2))
        if (t // 100) % 2:
            a[..., 0] = np.abs(a[..., 0])
        out = env.step(a)
        collisions += int(out.collision.sum())
        stops += int(out.stop.sum())
        flat = squares_touch_segments(env.pos.reshape(-1, 2), env.theta.ravel(), segs)
        assert not flat.any(), f"step {t}: robot {np.flatnonzero(flat)} inside a wall or obstacle"
        assert robots_overlap(env) == 0, f"step {t}: robots overlap"
    # The test did push robots into things: the emergency stop fired (it now sees corners
    # between scan bins, so contacts are rare; the revert path has its own test below).
    assert stops > 0


def test_spawns_never_touch_anything(cafe_world):
    env = NavEnv(cafe_world, n_envs=64, n_agents=10, seed=5)
    segs = cafe_world.layouts[0].segments
    for _ in range(3):
        env.reset()
        assert not squares_touch_segments(env.pos.reshape(-1, 2), env.theta.ravel(), segs).any()
        assert robots_overlap(env) == 0


def _rod_world(tip, length: float = 0.4, width: float = 0.01, angle: float = math.pi / 4) -> World:
    """A thin rod (a chair leg, a table edge seen end-on) whose end is at ``tip``, pointing away at ``angle``."""
    cx, cy = tip[0] + 0.5 * length * math.cos(angle), tip[1] + 0.5 * length * math.sin(angle)
    return World.build(square_room(obstacles=[Obstacle("rod", rect(cx, cy, length, width, angle), 0.7)]))


def _rotated(p, heading: float, about=np.zeros(2)):
    c, s = math.cos(heading), math.sin(heading)
    q = np.asarray(p, dtype=np.float64) - about
    return about + np.array([c * q[0] - s * q[1], s * q[0] + c * q[1]])


@pytest.mark.parametrize("heading", [0.0, 2.1])
def test_a_corner_between_two_scan_bin_centres_fires_the_emergency_stop(heading):
    # In the robot's frame: the end of a 1 cm rod 0.355 m away at 43 degrees, 1 cm ahead of the
    # front edge (0.355 cos 43° = 0.260) and inside the side edges (0.355 sin 43° = 0.242); the
    # rod points away at 45°, so rays see it only between about 42° and 44.5°. Its bin (40°-60°)
    # read at the bin centre, 50°, would be 0.272 to the side, outside the square's path: the
    # old scan-point sweep let the robot creep into it. Creeping forward at 0.1 m/s touches it in
    # the first step (1.5 cm); the exact sweep stops the robot first. The scene is turned with
    # the robot's heading, so the robot-to-world rotation of the sweep is exercised.
    robot = np.array([3.0, 4.0])
    tip = robot + _rotated(0.355 * np.array([math.cos(math.radians(43.0)), math.sin(math.radians(43.0))]), heading)
    creep = action_for(0.1, 0.0, W).reshape(1, 1, 2)
    env = make_env(_rod_world(tip, angle=math.pi / 4 + heading), w=W)
    place(env, [robot], [heading], v=0.1)
    out = env.step(creep)
    assert out.stop[0, 0] and not out.collision[0, 0]
    assert env.v[0, 0] == 0.0 and out.parts["stop"][0, 0] == W[P.STOP]
    np.testing.assert_array_equal(env.pos[0, 0], robot)
    # With the rod 5 cm further to the side (0.292 m, outside the path) the same creep is free.
    env = make_env(_rod_world(tip + _rotated([0.0, 0.05], heading), angle=math.pi / 4 + heading), w=W)
    place(env, [robot], [heading], v=0.1)
    out = env.step(creep)
    assert not out.stop[0, 0] and env.v[0, 0] == pytest.approx(0.1)


@pytest.mark.parametrize("v", [0.3, -0.2])
def test_a_wall_alongside_stops_no_straight_move(room_world, v):
    # Parallel to the wall y = ROOM with a 1 cm gap: moving along it, forward or back, touches
    # nothing, so no emergency stop (the 18 scan points put this wall inside the square).
    env = make_env(room_world, w=W)
    p0 = np.array([ROOM / 2, ROOM - 0.25 - 0.01])
    place(env, [p0], [0.0], v=v)
    out = env.step(action_for(v, 0.0, W).reshape(1, 1, 2))
    assert not out.stop[0, 0] and not out.collision[0, 0]
    assert env.pos[0, 0, 0] == pytest.approx(p0[0] + v * DT) and env.pos[0, 0, 1] == p0[1]


def test_the_obstacle_sweep_matches_a_brute_force_check(cafe_world):
    # Random free poses and commands (turning included) in the cafe: the emergency stop's sweep
    # against the independent square-segment test at each 0.1 s sample of the commanded arc; a
    # sample outside the room counts as touching (it crossed a wall).
    lay = cafe_world.layouts[0]
    segs = lay.segments
    x0, y0, x1, y1 = lay.layout.bounds
    rng = np.random.default_rng(1)
    C = 400
    pos = lay.cell_center(rng.choice(lay.free_nodes, C)) + rng.uniform(-0.05, 0.05, (C, 2))
    th = rng.uniform(-math.pi, math.pi, C)
    free = ~squares_touch_segments(pos, th, segs, ROBOT_HALF)
    C = free.sum() // 10 * 10
    pos, th = pos[free][:C], th[free][:C]
    env = NavEnv(cafe_world, n_envs=C // 10, n_agents=10, seed=0)  # the robots never step: no overlap test
    env.reset(W)
    env.pos, env.theta = pos.reshape(-1, 10, 2).copy(), th.reshape(-1, 10).copy()
    v, om = rng.uniform(-0.2, 1.2, (C // 10, 10)), rng.uniform(-1.5, 1.5, (C // 10, 10))
    ego = _arc(v, om, SOCIAL_TAUS)
    got = env._sweep_touches_static(v, ego, env.pos, env.theta, np.cos(env.theta), np.sin(env.theta),
                                    env._static_clearance(env.pos), np.zeros(v.shape, bool)).ravel()
    ego = ego.reshape(5, 1, C, -1)
    K = len(_OBSTACLE_TAUS)
    x, y, dth = ego[0, 0, :, :K], ego[1, 0, :, :K], ego[2, 0, :, :K]
    c, s = np.cos(th)[:, None], np.sin(th)[:, None]
    px, py = pos[:, :1] + x * c - y * s, pos[:, 1:] + x * s + y * c
    touch = squares_touch_segments(np.stack([px.ravel(), py.ravel()], 1), (th[:, None] + dth).ravel(), segs,
                                   ROBOT_HALF).reshape(C, K)
    outside = (px < x0) | (py < y0) | (px > x1) | (py > y1)
    expected = (touch | outside).any(axis=1)
    assert 0.05 * C < expected.sum() < 0.95 * C  # both outcomes are well represented
    np.testing.assert_array_equal(got, expected)


def test_braking_into_a_wall_is_a_collision_reverted_to_the_old_pose(room_world):
    # At 0.6 m/s, commanding a stop (no e-stop: the commanded motion is none), the robot brakes
    # at 2 m/s² to 0.3 m/s and moves at that for the step, 4.5 cm: 3 cm from the wall it
    # touches. The step is reverted, counted as a collision, and r_stop is given.
    env = make_env(room_world, w=W)
    p0 = np.array([ROOM - 0.25 - 0.03, ROOM / 2])
    place(env, [p0], [0.0], v=0.6)
    out = env.step(action_for(0.0, 0.0, W).reshape(1, 1, 2))
    assert out.collision[0, 0] and not out.stop[0, 0]
    np.testing.assert_array_equal(env.pos[0, 0], p0)
    assert env.v[0, 0] == 0.0 and out.parts["stop"][0, 0] == W[P.STOP]


def test_turning_a_corner_into_a_wall_is_held_by_the_emergency_stop(room_world):
    # 0.26 m from the wall x = ROOM, square to it, turning at w_maxW: one step turns
    # 0.75 * 0.15 = 0.1125 rad and would swing a corner to 0.354 cos(pi/4 - 0.1125) = 0.276 m,
    # into the wall. The emergency stop holds the turn: no contact, the robot keeps its pose,
    # r_stop is given, and it is not a collision.
    env = make_env(room_world, w=W)
    p0 = np.array([ROOM - 0.26, ROOM / 2])
    turn = action_for(0.0, W[P.MAX_W], W).reshape(1, 1, 2)
    place(env, [p0], [0.0], om=W[P.MAX_W])
    out = env.step(turn)
    assert out.stop[0, 0] and not out.collision[0, 0]
    np.testing.assert_array_equal(env.pos[0, 0], p0)
    assert env.theta[0, 0] == 0.0 and env.v[0, 0] == 0.0 and env.om[0, 0] == 0.0
    assert out.parts["stop"][0, 0] == W[P.STOP]
    # Backing out straight is never held.
    back = action_for(-0.2, 0.0, W).reshape(1, 1, 2)
    out = env.step(back)
    assert not out.collision[0, 0] and env.pos[0, 0, 0] < p0[0]
    # 0.3 m from the wall the same turn is free.
    place(env, [(ROOM - 0.3, ROOM / 2)], [0.0], om=W[P.MAX_W])
    out = env.step(turn)
    assert not out.collision[0, 0] and env.theta[0, 0] == pytest.approx(W[P.MAX_W] * DT)


def test_turning_into_another_robot_is_held_and_touches_nobody(room_world):
    # Side by side, 0.52 m apart: turning 0.1125 rad would lift a corner of the lower robot to
    # 0.25 (cos + sin)(0.1125) = 0.2765 m, past the upper robot's face at 0.27 m. The turn is
    # held (emergency stop), nobody moves or collides. At 0.56 m apart the turn is free.
    env = make_env(room_world, n_agents=2, w=W)
    a = np.stack([action_for(0.0, W[P.MAX_W], W), action_for(0.0, 0.0, W)])[None]
    p0 = np.array([[3.0, 4.0], [3.0, 4.52]])
    place(env, p0, [0.0, 0.0], om=np.array([W[P.MAX_W], 0.0]))
    out = env.step(a)
    np.testing.assert_array_equal(out.collision[0], [False, False])
    assert out.stop[0, 0]
    np.testing.assert_array_equal(env.pos[0], p0)
    assert env.theta[0, 0] == 0.0
    place(env, np.array([[3.0, 4.0], [3.0, 4.56]]), [0.0, 0.0], om=np.array([W[P.MAX_W], 0.0]))
    out = env.step(a)
    assert not out.collision[0].any() and env.theta[0, 0] == pytest.approx(W[P.MAX_W] * DT)


def test_of_two_neighbours_turning_into_each_other_one_turns_and_one_is_held(room_world):
    # 0.54 m apart, the lower robot turning left and the upper one right by 0.1125 rad: alone,
    # either lifts its corner to 0.25 (cos + sin)(0.1125) = 0.2765 m from its centre, short of
    # the other's straight face (0.54 - 0.25 = 0.29 m); together both right-hand corners sit at
    # x = 0.25 (cos - sin)(0.1125) = 0.220 m, the lower one's reaching y = 0.2765 m and the
    # upper one's down to 0.54 - 0.2765 = 0.2635 m: they would overlap. Robot 0 turns, robot 1's
    # turn is held (emergency stop); nobody is reverted as a collision. At 0.56 m both turn.
    env = make_env(room_world, n_agents=2, w=W)
    a = np.stack([action_for(0.0, W[P.MAX_W], W), action_for(0.0, -W[P.MAX_W], W)])[None]
    om0 = np.array([W[P.MAX_W], -W[P.MAX_W]])
    p0 = np.array([[3.0, 4.0], [3.0, 4.54]])
    place(env, p0, [0.0, 0.0], om=om0)
    out = env.step(a)
    np.testing.assert_array_equal(out.collision[0], [False, False])
    assert out.stop[0, 1]
    np.testing.assert_array_equal(env.pos[0], p0)
    np.testing.assert_allclose(env.theta[0], [W[P.MAX_W] * DT, 0.0])
    assert robots_overlap(env) == 0
    place(env, np.array([[3.0, 4.0], [3.0, 4.56]]), [0.0, 0.0], om=om0)
    out = env.step(a)
    assert not out.collision[0].any()
    np.testing.assert_allclose(env.theta[0], [W[P.MAX_W] * DT, -W[P.MAX_W] * DT])
    assert robots_overlap(env) == 0


def test_a_turn_is_not_held_for_a_neighbour_turn_that_is_held_itself(room_world):
    # 0.54 m apart: robot 0 (below) turning left by 1.2 * 0.15 = 0.18 rad would lift its corner
    # to 0.25 (cos + sin)(0.18) = 0.2907 m, into robot 1's face at 0.29 m: held on its own.
    # Robot 1 turning right by 0.05 rad is free against robot 0's square as it stays; only
    # against robot 0's turned square would it meet it. So robot 1 turns.
    w = P.BASELINES["max_max"]
    env = make_env(room_world, n_agents=2, w=w)
    a = np.stack([action_for(0.0, w[P.MAX_W], w), action_for(0.0, -0.05 / DT, w)])[None]
    p0 = np.array([[3.0, 4.0], [3.0, 4.54]])
    place(env, p0, [0.0, 0.0], om=np.array([w[P.MAX_W], -0.05 / DT]))
    out = env.step(a)
    np.testing.assert_array_equal(out.collision[0], [False, False])
    assert out.stop[0, 0]
    np.testing.assert_allclose(env.theta[0], [0.0, -0.05])
    assert robots_overlap(env) == 0
