"""Policy pieces: replay windows, SAC losses by hand, tanh-Gaussian log-prob, checkpoints."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from policies.config import NetConfig, TrainConfig
from policies.networks import Actor, Critic
from policies.policy import Policy, PolicyLoadError, load_policy
from policies.replay import SequenceReplay
from policies.sac import SAC, actor_loss, alpha_loss, critic_target

torch.set_num_threads(1)
SMALL = NetConfig(obs_hidden=16, w_hidden=8, action_hidden=8, merge_hidden=16, gru_hidden=16, head_hidden=16)


def test_replay_windows_never_cross_an_episode_boundary():
    T, S = 10, 3
    rb = SequenceReplay(capacity_steps=25, n_streams=S, obs_dim=1, w_dim=1, act_dim=1, episode_steps=T)
    for g in range(40):  # wraps the ring; obs carries its global step
        rb.add(np.full((S, 1), g), np.zeros((S, 1)), np.zeros((S, 1)), np.full(S, g))
    obs, _, _, rew, priv, relabelled = rb.sample(np.random.default_rng(0), batch=500, length=4)
    assert priv is None and not relabelled.any()
    g0 = obs[:, 0, 0]
    assert np.all(np.diff(obs[..., 0], axis=1) == 1)  # consecutive steps
    assert np.all(g0 // T == (g0 + 4) // T)  # one episode
    assert g0.min() >= 40 - 25  # only what the ring still holds
    assert np.array_equal(rew, obs[:, :-1, 0])


def test_critic_target_and_losses_by_hand():
    r = torch.tensor([[1.0]])
    y = critic_target(r, torch.tensor([[2.0]]), torch.tensor([[3.0]]), torch.tensor([[-1.0]]), alpha=0.5, gamma=0.9)
    assert y.item() == pytest.approx(1.0 + 0.9 * (2.0 - 0.5 * -1.0))
    la = actor_loss(torch.tensor([1.0, 4.0]), torch.tensor([2.0, 3.0]), torch.tensor([0.0, 2.0]), alpha=0.1)
    assert la.item() == pytest.approx(((0.1 * 0 - 1.0) + (0.1 * 2 - 3.0)) / 2)
    log_alpha = torch.tensor(0.3, requires_grad=True)
    lz = alpha_loss(log_alpha, torch.tensor([-1.0, -3.0]), target_entropy=-2.0)
    assert lz.item() == pytest.approx(-0.3 * ((-1 + -2) + (-3 + -2)) / 2)


def test_tanh_gaussian_log_prob_matches_change_of_variables():
    torch.manual_seed(0)
    mu, log_std = torch.tensor([[0.3, -0.2]]), torch.tensor([[-0.5, 0.1]])
    a, logp = Actor.sample(mu, log_std)
    u = torch.atanh(a.clamp(-0.999999, 0.999999))
    base = torch.distributions.Normal(mu, log_std.exp()).log_prob(u).sum(-1)
    expected = base - torch.log(1 - a.pow(2) + 1e-12).sum(-1)
    assert logp.squeeze(-1).item() == pytest.approx(expected.item(), abs=1e-3)
    assert torch.all(a.abs() < 1)


def test_gru_state_is_reset_at_episode_starts():
    torch.manual_seed(1)
    actor = Actor(SMALL)
    obs, w = torch.randn(2, 6, 26), torch.randn(2, 6, 7)
    h0 = torch.zeros(1, 2, SMALL.gru_hidden)
    reset = torch.zeros(2, 6, dtype=torch.bool)
    reset[:, 3] = True
    mu_split, _, _ = actor(obs, w, h0, reset)
    mu_fresh, _, _ = actor(obs[:, 3:], w[:, 3:], h0)
    assert torch.allclose(mu_split[:, 3:], mu_fresh, atol=1e-6)
    mu_cont, _, _ = actor(obs, w, h0)
    assert not torch.allclose(mu_cont[:, 3:], mu_fresh, atol=1e-4)


@pytest.mark.parametrize("privileged_critic", [True, False])
def test_sac_update_reduces_critic_loss_on_a_fixed_batch(privileged_critic):
    from sim import privileged

    torch.manual_seed(0)
    cfg = TrainConfig(batch_sequences=8, burn_in=2, train_len=4, net=SMALL, lr_critic=3e-3,
                      privileged_critic=privileged_critic)
    sac = SAC(cfg)
    rng = np.random.default_rng(0)
    L = cfg.burn_in + cfg.train_len
    batch = (rng.normal(size=(8, L + 1, 26)).astype(np.float32), rng.uniform(-1, 1, (8, L + 1, 7)).astype(np.float32),
             rng.uniform(-1, 1, (8, L, 2)).astype(np.float32), rng.normal(size=(8, L)).astype(np.float32),
             rng.normal(size=(8, L + 1, privileged.DIM)).astype(np.float32) if privileged_critic else None)
    actor_before = [p.detach().clone() for p in sac.actor.parameters()]
    first = sac.update(*batch)["loss_q"]
    assert any(not torch.equal(a, p) for a, p in zip(actor_before, sac.actor.parameters()))  # the actor learns too
    for _ in range(60):
        last = sac.update(*batch)["loss_q"]
    assert last < 0.5 * first
    assert sac.updates == 61


def test_policy_checkpoint_round_trip_and_errors(tmp_path):
    torch.manual_seed(0)
    pol = Policy(Actor(SMALL), SMALL, {"name": "test"})
    path = tmp_path / "p.pt"
    pol.save(path)
    back = load_policy(path)
    obs = np.random.default_rng(0).uniform(0, 1, (3, 4, 26))
    w = np.broadcast_to(np.array([-0.5, 2, -0.5, 0.75, 1.25, 0.75, 2.0]), (3, 4, 7))
    a1, h1 = pol.act(obs, w)
    a2, h2 = back.act(obs, w)
    assert a1.shape == (3, 4, 2) and np.allclose(a1, a2) and torch.allclose(h1, h2)
    assert np.all(np.abs(a1) <= 1)
    with pytest.raises(PolicyLoadError, match="no policy checkpoint"):
        load_policy(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(PolicyLoadError, match=r"junk.pt is not a prefnav policy checkpoint \(torch cannot read it: \w+\)$"):
        load_policy(tmp_path / "junk.pt")
    (tmp_path / "pickled.pt").write_bytes(__import__("pickle").dumps(object()))  # torch's weights_only advice
    with pytest.raises(PolicyLoadError) as err:
        load_policy(tmp_path / "pickled.pt")
    assert "weights_only" not in str(err.value) and "\n" not in str(err.value)
    torch.save({"format": "something-else"}, tmp_path / "other.pt")
    with pytest.raises(PolicyLoadError, match="not a prefnav policy"):
        load_policy(tmp_path / "other.pt")


def test_critic_q_depends_on_the_action():
    torch.manual_seed(0)
    q = Critic(SMALL)
    feat = q.features(torch.randn(1, 3, 26), torch.randn(1, 3, 7), torch.zeros(1, 1, SMALL.gru_hidden))
    a1, a2 = torch.zeros(1, 3, 2), torch.ones(1, 3, 2)
    assert not torch.allclose(q.q(feat, a1), q.q(feat, a2))
    assert math.isfinite(float(q.q(feat, a1).detach().sum()))


def test_entropy_weight_never_falls_below_its_floor():
    sac = SAC(TrainConfig(net=SMALL, min_alpha=0.05))
    with torch.no_grad():
        sac.log_alpha.fill_(math.log(1e-4))
    assert float(sac.alpha()) == pytest.approx(0.05)
    with torch.no_grad():
        sac.log_alpha.fill_(math.log(0.3))
    assert float(sac.alpha()) == pytest.approx(0.3)


def test_act_gives_each_row_the_same_bits_whatever_the_batch():
    """torch's CPU kernels round differently for 1-5 rows; act pads so that a w rendered alone
    (one environment of 5 agents) moves exactly as it does beside others."""
    from policies import DEFAULT_CHECKPOINT
    from sim import params as P

    torch.set_num_threads(1)
    pol = load_policy(DEFAULT_CHECKPOINT)
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(64, 26)).astype(np.float32)
    w = P.sample(rng, 64)
    h = torch.randn(1, 64, pol.net.gru_hidden, generator=torch.Generator().manual_seed(0))
    ref, href = pol.act(obs, w, h)
    for n in (1, 2, 5, 6, 13):
        a, hh = pol.act(obs[:n], w[:n], h[:, :n].contiguous())
        assert np.array_equal(a, ref[:n]) and torch.equal(hh, href[:, :n]), n
        assert a.shape == (n, 2) and hh.shape == (1, n, pol.net.gru_hidden)
    perm = rng.permutation(64)
    a, _ = pol.act(obs[perm], w[perm], h[:, perm].contiguous())
    assert np.array_equal(a, ref[perm])


def test_a_rollout_of_one_environment_matches_the_same_w_in_a_batch():
    from policies import DEFAULT_CHECKPOINT
    from sim import params as P
    from sim.bank import World
    from sim.rollout import rollout

    torch.set_num_threads(1)
    pol = load_policy(DEFAULT_CHECKPOINT)
    world = World.named("structured")
    W = np.stack([P.BASELINES["mid_mid"], P.BASELINES["min_max"], P.BASELINES["max_min"]])
    alone = rollout(world, pol, W[:1], n_agents=5, steps=60, seed=11)[0]
    together = rollout(world, pol, W, n_agents=5, steps=60, seed=11)[0]
    assert np.array_equal(alone.poses, together.poses)
