"""Recording rollouts: determinism and shared starts for the pairs of a preference query."""
from __future__ import annotations

import numpy as np

from sim import params as P
from sim.rollout import rollout
from sim.scripted import ScriptedController

STEPS = 60


def test_the_same_seed_gives_the_same_trajectory(cafe_world):
    a, b = (rollout(cafe_world, ScriptedController(), P.BASELINES["mid_mid"], n_agents=10, steps=STEPS,
                    seed=5)[0] for _ in range(2))
    for name in ("poses", "v", "omega", "parts", "stop", "collision", "t_social", "waypoints"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    c = rollout(cafe_world, ScriptedController(), P.BASELINES["mid_mid"], n_agents=10, steps=STEPS, seed=6)[0]
    assert not np.allclose(a.poses[0], c.poses[0])


def test_different_w_same_seed_start_alike_with_the_same_waypoints(cafe_world):
    w1, w2 = P.BASELINES["min_min"], P.BASELINES["max_max"]
    pair = rollout(cafe_world, ScriptedController(), np.stack([w1, w2]), n_agents=10, steps=STEPS, seed=3)
    alone = [rollout(cafe_world, ScriptedController(), w, n_agents=10, steps=STEPS, seed=3)[0] for w in (w1, w2)]
    for tr in pair[1:] + alone:
        np.testing.assert_array_equal(tr.poses[0], pair[0].poses[0])
        np.testing.assert_array_equal(tr.waypoints[0], pair[0].waypoints[0])
    # ... and then they drive differently, the batched pair exactly as the single runs do.
    assert not np.allclose(pair[0].poses[-1], pair[1].poses[-1])
    for tr, single in zip(pair, alone):
        np.testing.assert_allclose(tr.poses, single.poses)
        np.testing.assert_array_equal(tr.w, np.tile(single.w[0], (10, 1)))


def test_trajectory_records_what_the_environment_did(cafe_world):
    steps = []
    tr = rollout(cafe_world, ScriptedController(), P.BASELINES["mid_mid"], n_agents=4, steps=30, seed=2,
                 progress=steps.append)[0]
    assert steps == list(range(1, 31))
    assert tr.poses.shape == (31, 4, 3) and tr.waypoints.shape == (31, 4, 2)
    assert tr.v.shape == tr.omega.shape == tr.t_social.shape == tr.stop.shape == (30, 4)
    assert tr.parts.shape == (30, 4, 5)
    assert (tr.layout, tr.layout_seed, tr.env_seed) == ("cafe", 0, 2)
    np.testing.assert_allclose(tr.part("base"), -0.01)
    # Positions move by v dt per step (no collisions in 30 steps from rest at 1 m spacing).
    step = np.linalg.norm(np.diff(tr.poses[:, :, :2], axis=0), axis=-1)
    np.testing.assert_allclose(step, np.abs(tr.v) * tr.dt, atol=1e-9)


def test_groups_with_their_own_seeds_run_as_their_own_rollouts(cafe_world):
    """Three query pairs in one batch: each pair gets exactly the starts, waypoints, noise and
    (with a controller that treats every agent on its own) the motion of a rollout of that
    pair alone with its seed."""
    W = P.sample(np.random.default_rng(1), 6)
    seeds = [3, 8, 3_000_011]
    batched = rollout(cafe_world, ScriptedController(), W, n_agents=10, steps=STEPS, seed=seeds)
    for g, s in enumerate(seeds):
        alone = rollout(cafe_world, ScriptedController(), W[2 * g:2 * g + 2], n_agents=10, steps=STEPS, seed=s)
        for tr, single in zip(batched[2 * g:2 * g + 2], alone):
            assert tr.env_seed == s
            for name in ("poses", "v", "omega", "parts", "stop", "collision", "t_social", "waypoints"):
                np.testing.assert_array_equal(getattr(tr, name), getattr(single, name))
    # The groups really differ: their own starts, not the first group's.
    assert not np.allclose(batched[0].poses[0], batched[2].poses[0])
    assert not np.allclose(batched[2].poses[0], batched[4].poses[0])
