"""The batched environment: observation layout, resets, truncation, seeding."""
from __future__ import annotations

import math

import numpy as np
import pytest
from simtest_helpers import make_env, place

from sim import params as P
from sim.env import DT, OBS_DIM, NavEnv

W = P.BASELINES["mid_mid"]


def test_observation_layout(room_world):
    env = make_env(room_world, n_agents=3)
    place(env, [(2.0, 2.0), (5.0, 5.0), (2.0, 6.0)], [0.0, 1.0, -2.0], v=0.3, om=0.2)
    env.step(np.zeros((1, 3, 2)))
    before_pos, before_th = env.pos.copy(), env.theta.copy()
    out = env.step(np.tile([0.5, 0.5], (1, 3, 1)))
    o = out.obs[0]
    assert out.obs.shape == (1, 3, OBS_DIM) and out.obs.dtype == np.float32
    assert np.all((o[:, :18] >= 0) & (o[:, :18] <= 3.0))
    # Velocities and odometry are the true values times N(1, 0.05).
    np.testing.assert_allclose(o[:, 18], env.v[0], rtol=0.25)
    np.testing.assert_allclose(o[:, 19], env.om[0], rtol=0.25)
    dp = env.pos[0] - before_pos[0]
    c, s = np.cos(before_th[0]), np.sin(before_th[0])
    np.testing.assert_allclose(o[:, 20], (dp[:, 0] * c + dp[:, 1] * s) / DT, rtol=0.25, atol=1e-6)
    np.testing.assert_allclose(o[:, 21], (-dp[:, 0] * s + dp[:, 1] * c) / DT, atol=0.02)
    rate = (env.theta[0] - before_th[0]) / DT
    np.testing.assert_allclose(o[:, 22], np.cos(rate), rtol=0.25)
    np.testing.assert_allclose(o[:, 23], np.sin(rate), rtol=0.25)
    # The path bearing, within noise of the true one, as a unit vector.
    rel = env.waypoints_xy()[0] - env.pos[0]
    phi = np.arctan2(rel[:, 1], rel[:, 0]) - env.theta[0]
    got = np.arctan2(o[:, 25], o[:, 24])
    assert np.all(np.abs(np.angle(np.exp(1j * (got - phi)))) < 0.5)
    np.testing.assert_allclose(o[:, 24] ** 2 + o[:, 25] ** 2, 1.0, rtol=1e-5)


def test_reset_starts_at_rest_with_a_waypoint_ahead(cafe_world):
    env = NavEnv(cafe_world, n_envs=3, n_agents=10, seed=0)
    obs = env.reset(W)
    assert obs.shape == (3, 10, OBS_DIM)
    assert np.all(env.v == 0) and np.all(env.om == 0)
    d = np.linalg.norm(env.pos[:, :, None] - env.pos[:, None], axis=-1) + np.eye(10) * 9
    assert d.min() >= 1.0 - 0.09  # spawn separation, less the jitter
    np.testing.assert_allclose(env.prev_d, np.linalg.norm(env.waypoints_xy() - env.pos, axis=-1))
    assert np.all(env.prev_d < 2.0)


def test_episodes_truncate_at_T_and_reset_with_the_final_observation_kept(room_world):
    env = NavEnv(room_world, n_envs=2, n_agents=2, max_steps=5, seed=0)
    env.reset(W)
    for t in range(4):
        out = env.step(np.tile([1.0, 0.0], (2, 2, 1)))
        assert not out.truncated.any() and out.final_obs is out.obs
    moved = env.pos.copy()
    out = env.step(np.tile([1.0, 0.0], (2, 2, 1)))
    assert out.truncated.all()
    assert not np.array_equal(out.final_obs, out.obs)  # last of the old, first of the new episode
    assert np.all(env.t == 0) and np.all(env.episode == 2)
    assert np.all(env.v == 0) and not np.allclose(env.pos, moved)
    # At rest: no speed, no odometry (cos 0 = 1, times the step's N(1, 0.05) scale).
    np.testing.assert_allclose(out.obs[..., 18:22], 0.0, atol=1e-7)
    np.testing.assert_allclose(out.obs[..., 22], 1.0, atol=0.25)


def test_new_episodes_draw_w_from_the_sampler(room_world):
    env = NavEnv(room_world, n_envs=2, n_agents=3, max_steps=2, seed=0,
                 params_sampler=lambda rng, n: P.sample(rng, n))
    env.reset()
    first = env.w.copy()
    assert first.shape == (2, 3, 7) and not np.allclose(first[0, 0], first[0, 1])
    env.step(np.zeros((2, 3, 2)))
    env.step(np.zeros((2, 3, 2)))
    assert not np.allclose(env.w, first)
    P.validate(env.w)


def test_the_same_seed_gives_the_same_steps(cafe_world):
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (40, 2, 10, 2))
    runs = []
    for _ in range(2):
        env = NavEnv(cafe_world, n_envs=2, n_agents=10, seed=11)
        env.reset(W)
        outs = [env.step(a) for a in actions]
        runs.append((env.pos.copy(), np.stack([o.obs for o in outs]), np.stack([o.reward for o in outs])))
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a, b)
    env = NavEnv(cafe_world, n_envs=2, n_agents=10, seed=12)
    env.reset(W)
    for a in actions:
        env.step(a)
    assert not np.allclose(env.pos, runs[0][0])  # another seed, another run


def test_starts_goals_and_noise_do_not_depend_on_w(cafe_world):
    envs = [NavEnv(cafe_world, n_envs=2, n_agents=10, seed=4) for _ in range(2)]
    envs[0].reset(P.BASELINES["min_min"])
    envs[1].reset(P.BASELINES["max_max"])
    for name in ("pos", "theta", "goal_seq", "goal_k", "wp_node"):
        np.testing.assert_array_equal(getattr(envs[0], name), getattr(envs[1], name))
    a = np.random.default_rng(0).uniform(-1, 1, (2, 10, 2))
    envs[0].step(a)
    envs[1].step(a)
    for x, y in zip(envs[0]._noise, envs[1]._noise):
        np.testing.assert_array_equal(x, y)


def test_shared_episodes_give_every_env_the_same_starts_and_noise(cafe_world):
    env = NavEnv(cafe_world, n_envs=3, n_agents=10, seed=4, shared_episodes=True)
    env.reset(np.stack([P.BASELINES["min_min"], P.BASELINES["mid_mid"], P.BASELINES["max_max"]])[:, None])
    for e in (1, 2):
        np.testing.assert_array_equal(env.pos[e], env.pos[0])
        np.testing.assert_array_equal(env.goal_seq[e], env.goal_seq[0])
    out = env.step(np.zeros((3, 10, 2)))
    # One noise draw for all environments.
    assert env._noise[0].shape[0] == 1
    n0, n1 = (out.obs[e, :, :18] - env.clean_scan[e] for e in (0, 1))
    unclipped = np.all((env.clean_scan[:2] > 0.3) & (env.clean_scan[:2] < 2.7), axis=0)
    assert unclipped.sum() > 20
    np.testing.assert_allclose(n0[unclipped], n1[unclipped], atol=1e-5)
    independent = NavEnv(cafe_world, n_envs=2, n_agents=10, seed=4)
    independent.reset(W)
    assert not np.allclose(independent.pos[0], independent.pos[1])


@pytest.mark.parametrize("bad", [np.zeros(7), np.full(7, np.nan)])
def test_reset_refuses_bad_w(room_world, bad):
    env = NavEnv(room_world, n_envs=1, n_agents=1)
    with pytest.raises(ValueError):
        env.reset(bad)


def test_heading_stays_wrapped(room_world):
    env = make_env(room_world)
    place(env, [(4.0, 4.0)], [math.pi - 0.01], om=W[P.MAX_W])
    for _ in range(3):
        env.step(np.array([[[-0.579, 1.0]]]))  # v = 0, full left turn
    assert -math.pi <= env.theta[0, 0] < math.pi


def test_groups_of_envs_share_starts_and_noise_within_but_not_across(cafe_world):
    env = NavEnv(cafe_world, n_envs=4, n_agents=10, seed=[4, 9], shared_episodes=True)
    env.reset()
    env.step(np.zeros((4, 10, 2)))
    alone = [NavEnv(cafe_world, n_envs=1, n_agents=10, seed=s, shared_episodes=True) for s in (4, 9)]
    for g, one in enumerate(alone):
        one.reset()
        one.step(np.zeros((1, 10, 2)))
        for e in (2 * g, 2 * g + 1):
            np.testing.assert_array_equal(env.pos[e], one.pos[0])
            np.testing.assert_array_equal(env.goal_seq[e], one.goal_seq[0])
            for x, y in zip(env._noise, one._noise):
                np.testing.assert_array_equal(x[e], y[0])
    assert not np.allclose(env.pos[0], env.pos[2])
    assert not np.allclose(env._noise[0][0], env._noise[0][2])


@pytest.mark.parametrize("kwargs, message", [
    ({"n_envs": 4, "seed": [1, 2]}, "shared_episodes"),
    ({"n_envs": 3, "seed": [1, 2], "shared_episodes": True}, "equal groups"),
    ({"n_envs": 2, "seed": [1, 2], "shared_episodes": True, "params_sampler": lambda rng, n: None}, "keep"),
    ({"n_envs": 2, "seed": [1.5, 2.5], "shared_episodes": True}, "integer"),
    ({"n_envs": 2, "seed": [], "shared_episodes": True}, "non-empty"),
])
def test_groups_of_envs_refuse_what_they_cannot_share(cafe_world, kwargs, message):
    with pytest.raises(ValueError, match=message):
        NavEnv(cafe_world, n_agents=2, **kwargs)
