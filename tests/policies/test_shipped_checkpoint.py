"""The shipped policy: small, loads without training state, and drives in the cafe."""
from __future__ import annotations

import numpy as np

from policies import DEFAULT_CHECKPOINT, load_policy
from sim import params as P
from sim.bank import World
from sim.rollout import rollout
from sim.trajectory import summary


def test_shipped_checkpoint_is_small_and_loads_alone():
    assert DEFAULT_CHECKPOINT.is_file(), "policies/checkpoints/adaptable.pt is part of the product"
    assert DEFAULT_CHECKPOINT.stat().st_size < 10 * 1024 * 1024
    pol = load_policy()
    assert pol.meta["name"] == "adaptable" and pol.meta["updates"] > 0


def test_shipped_policy_renders_a_pair_that_moves_and_follows_w():
    pol = load_policy()
    world = World.named("cafe")
    slow, fast = P.BASELINES["mid_min"], P.BASELINES["mid_max"]
    t_slow, t_fast = rollout(world, pol, np.stack([slow, fast]), n_agents=4, steps=80, seed=3)
    s_slow, s_fast = summary(t_slow), summary(t_fast)
    assert np.array_equal(t_slow.poses[0], t_fast.poses[0])  # one env seed for both sides
    assert s_fast["mean_speed"] > 0.05
    assert s_fast["mean_speed"] > s_slow["mean_speed"]
    assert np.abs(t_slow.v).max() <= slow[P.MAX_V] + 1e-9
