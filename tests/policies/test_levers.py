"""Issue 29's training levers: the relabelled reward is the simulator's, corner draws, small crowds."""
from __future__ import annotations

import numpy as np
import pytest

from policies.collector import InlineCollector, crowd_sizes, n_streams
from policies.config import NetConfig, TrainConfig
from policies.replay import SequenceReplay
from policies.w_sampling import LEVELS, MOTION, REWARD, rebuild_reward, sample_training_w
from sim import params as P
from sim.bank import World
from sim.env import NavEnv


def test_the_reward_rebuilt_from_its_w_free_part_is_the_simulators_bit_for_bit():
    world = World.named("mixed")
    env = NavEnv(world, n_envs=2, n_agents=5, max_steps=100, seed=3)
    rng = np.random.default_rng(0)
    w = P.sample(rng, 5)
    w[:, P.SOCIAL_LIMIT] = 3.5  # so that the social term fires
    env.reset(w)
    fired = {"stop": False, "social": False}
    for _ in range(60):
        res = env.step(rng.uniform(-1, 1, (2, 5, 2)))
        free = res.parts["base"] + 0.1 * res.parts["waypointDist"] + res.parts["waypoint"]
        rebuilt = rebuild_reward(free, res.stop | res.collision, res.t_social, env.w[..., REWARD])
        assert np.array_equal(rebuilt, res.reward)
        fired["stop"] |= bool((res.parts["stop"] != 0).any())
        fired["social"] |= bool((res.parts["social"] != 0).any())
    assert fired == {"stop": True, "social": True}  # both w-dependent terms were covered


def test_relabelled_windows_carry_their_new_reward_w_and_its_rewards():
    T, S, L = 50, 4, 6
    rb = SequenceReplay(200, S, 26, P.DIM, 2, T)
    rng = np.random.default_rng(1)
    w_phys = P.sample(rng, S)
    for g in range(120):
        free = rng.normal(size=S)
        stop = rng.random(S) < 0.3
        t_soc = rng.uniform(0, 4, S)
        rew = rebuild_reward(free, stop, t_soc, w_phys[:, REWARD])
        tag = np.zeros((S, 26))
        tag[:, 0], tag[:, 1] = g, np.arange(S)  # each step says where it came from
        rb.add(tag, P.normalize(w_phys), np.zeros((S, 2)), rew, free, stop, t_soc)
    b = rb.sample(np.random.default_rng(2), 400, L, relabel_share=0.5)
    assert 120 < b.relabelled.sum() < 280
    w = P.denormalize(b.w.astype(np.float64))
    assert np.allclose(w, w[:, :1], atol=1e-5)  # one w per window, burn-in included
    kept = ~b.relabelled
    streams = b.obs[:, 0, 1].astype(int)
    assert np.allclose(w[:, 0, MOTION], w_phys[streams][:, MOTION], atol=1e-5)  # motion part never changes
    assert np.allclose(w[kept, 0], w_phys[streams[kept]], atol=1e-5)
    assert not np.allclose(w[b.relabelled, 0][:, REWARD], w_phys[streams[b.relabelled]][:, REWARD], atol=1e-3)
    # every window's rewards are the rebuild for the w it carries, from the events stored at its steps
    t = b.obs[:, :-1, 0].astype(int) % rb.C
    expected = rebuild_reward(rb.free[t, streams[:, None]], rb.stop[t, streams[:, None]],
                              rb.t_social[t, streams[:, None]], w[:, :1, REWARD])
    assert np.allclose(b.rew, expected, atol=1e-4)


def test_corner_agents_sit_near_table_two_levels_and_the_rest_are_uniform():
    rng = np.random.default_rng(0)
    w = sample_training_w(rng, 20_000, corner_share=0.3, jitter=0.05)
    assert np.all(w >= P.LOW) and np.all(w <= P.HIGH)
    span = (P.HIGH - P.LOW)[MOTION]
    near = np.abs(w[:, None, MOTION] - LEVELS[None]) <= 0.05 * span + 1e-12  # (n, level, number)
    all_near = near.any(axis=1).all(axis=1)
    assert 0.29 <= all_near.mean() <= 0.32  # corner agents (sd 0.003), plus the few uniform draws that land there
    all_min = near[:, 0].all(axis=1)
    assert all_min.mean() > 0.3 * 0.5 * (1 / 3) * 0.9  # half the corner agents use one level for all four
    uniform = sample_training_w(np.random.default_rng(0), 20_000, corner_share=0.0, jitter=0.05)
    assert (np.abs(uniform[:, None, MOTION] - LEVELS[None])[:, 0] <= 0.05 * span).all(axis=1).mean() < 0.001


def test_small_crowds_add_streams_that_step_with_the_main_environments():
    cfg = TrainConfig(n_envs=2, n_agents=6, small_crowds=3, n_mazes=1, n_rooms=1, episode_steps=10,
                      net=NetConfig(obs_hidden=8, w_hidden=8, merge_hidden=8, gru_hidden=8, head_hidden=8))
    assert crowd_sizes(cfg) == [1, 2, 4] and n_streams(cfg) == 12 + 7
    from policies.train import actor_weights, training_world
    from policies.networks import Actor
    import torch

    world = training_world(cfg, progress=False)
    col = InlineCollector(cfg, world, run_seed=1, warmup_steps=0)
    with torch.random.fork_rng(devices=[]):
        weights = actor_weights(Actor(cfg.net))
    out = col.collect(weights, 12)
    assert out.obs.shape == (12, 19, 26) and out.priv.shape[:2] == (12, 19)
    assert [e["step"] for e in out.episode_ends] == [9]  # all environments end their episode together
    assert out.episode_ends[0]["episodes"] == 2 + 3
    lone = out.priv[:, 12]  # the agent alone in its room has no neighbours
    assert not lone[:, -4 * 7:].any()


@pytest.mark.parametrize("key,value", [("relabel_share", "1.5"), ("corner_jitter", "0.9"), ("small_crowds", "-1")])
def test_lever_settings_out_of_range_are_refused_by_name(key, value):
    with pytest.raises(ValueError, match=key):
        TrainConfig().with_overrides([f"{key}={value}"])


def test_a_config_saved_before_the_levers_resumes_as_it_ran():
    old = {k: v for k, v in TrainConfig().to_dict().items()
           if k not in ("privileged_critic", "relabel_share", "corner_share", "corner_jitter", "small_crowds")}
    old.pop("batch_sequences")
    cfg = TrainConfig.from_dict(old)
    assert not cfg.privileged_critic and cfg.relabel_share == 0 and cfg.small_crowds == 0 and cfg.batch_sequences == 32
