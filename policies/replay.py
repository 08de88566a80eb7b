"""Recurrent replay: one ring buffer of time steps for every agent stream.

Sampled sequences never cross an episode boundary: all environments truncate together at
multiples of T, so a window [g0, g0 + length) is valid when it lies inside one episode. The
GRU state at the window start is rebuilt by a burn-in from zeros (R2D2's "burn-in" strategy).

Besides what the actor saw, each step keeps what relabelling and the privileged critic need: the
w-free part of the reward, the stop-or-collision flag, t_social, and ``sim.privileged``'s state.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from policies.w_sampling import REWARD, rebuild_reward, sample_reward_part
from sim import params as P


class Batch(NamedTuple):
    """``B`` windows: ``obs, w, priv (B, L+1, .)``, ``act (B, L, 2)``, ``rew (B, L)``; ``priv`` is
    None when the replay keeps none. ``relabelled (B,)`` marks the windows whose reward-w was redrawn."""

    obs: np.ndarray
    w: np.ndarray
    act: np.ndarray
    rew: np.ndarray
    priv: np.ndarray | None
    relabelled: np.ndarray


class SequenceReplay:
    def __init__(self, capacity_steps: int, n_streams: int, obs_dim: int, w_dim: int, act_dim: int,
                 episode_steps: int, priv_dim: int = 0):
        C, S = capacity_steps, n_streams
        self.C, self.S, self.T = C, S, episode_steps
        self.obs = np.zeros((C, S, obs_dim), np.float32)
        self.w = np.zeros((C, S, w_dim), np.float32)
        self.act = np.zeros((C, S, act_dim), np.float32)
        self.rew = np.zeros((C, S), np.float32)
        self.free = np.zeros((C, S), np.float32)  #: base + 0.1 waypointDist + waypoint (no w_stop, w_social in it)
        self.stop = np.zeros((C, S), bool)  #: emergency stop or collision
        self.t_social = np.zeros((C, S), np.float32)
        self.priv = np.zeros((C, S, priv_dim), np.float32) if priv_dim else None
        self.g = 0  #: global steps added so far; also the episode clock (g // T)

    def add(self, obs, w, act, rew, free=None, stop=None, t_social=None, priv=None) -> None:
        """One time step for every stream: ``obs (S, 26)``, ``w (S, 7)``, ``act (S, 2)``, ``rew (S,)``;
        for relabelling ``free``, ``stop``, ``t_social (S,)``; ``priv (S, D)`` if kept."""
        i = self.g % self.C
        self.obs[i], self.w[i], self.act[i], self.rew[i] = obs, w, act, rew
        if free is not None:
            self.free[i], self.stop[i], self.t_social[i] = free, stop, t_social
        if self.priv is not None:
            self.priv[i] = priv
        self.g += 1

    def can_sample(self, length: int) -> bool:
        return self.g - max(0, self.g - self.C) >= length + 1

    def sample(self, rng: np.random.Generator, batch: int, length: int, relabel_share: float = 0.0) -> Batch:
        """``batch`` windows of ``length + 1`` observations and ``length`` actions/rewards.

        A ``relabel_share`` of them get a fresh uniform reward part of w for the whole window (burn-in
        included): their w input and their rewards are rebuilt for it.
        """
        lo = max(0, self.g - self.C)
        hi = self.g - (length + 1)  # last valid start (inclusive)
        starts = np.empty(0, dtype=np.int64)
        while len(starts) < batch:
            cand = rng.integers(lo, hi + 1, size=2 * batch)
            same_episode = (cand // self.T) == ((cand + length) // self.T)
            starts = np.concatenate([starts, cand[same_episode]])
        starts = starts[:batch]
        streams = rng.integers(0, self.S, size=batch)
        t = (starts[:, None] + np.arange(length + 1)) % self.C  # (B, L+1)
        s = streams[:, None]
        obs, w, act, rew = self.obs[t, s], self.w[t, s], self.act[t[:, :-1], s], self.rew[t[:, :-1], s]
        priv = self.priv[t, s] if self.priv is not None else None
        relabelled = np.zeros(batch, bool)
        if relabel_share > 0:
            relabelled = rng.random(batch) < relabel_share
            k = int(relabelled.sum())
            if k:
                new = sample_reward_part(rng, k)  # (k, 3) physical
                tk, sk = t[relabelled, :-1], s[relabelled]
                rew[relabelled] = rebuild_reward(self.free[tk, sk], self.stop[tk, sk], self.t_social[tk, sk],
                                                 new[:, None, :]).astype(np.float32)
                w_r = w[relabelled]  # w is constant inside a window (it changes at episode starts only)
                w_r[..., REWARD] = (2.0 * (new - P.LOW[REWARD]) / (P.HIGH - P.LOW)[REWARD] - 1.0)[:, None, :]
                w[relabelled] = w_r
        return Batch(obs, w, act, rew, priv, relabelled)

