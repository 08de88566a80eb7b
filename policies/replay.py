"""Recurrent replay: one ring buffer of time steps for every agent stream (E*N of them).

Sampled sequences never cross an episode boundary: all environments truncate together at
multiples of T, so a window [g0, g0 + length) is valid when it lies inside one episode. The
GRU state at the window start is rebuilt by a burn-in from zeros (R2D2's "burn-in" strategy).
"""
from __future__ import annotations

import numpy as np


class SequenceReplay:
    def __init__(self, capacity_steps: int, n_streams: int, obs_dim: int, w_dim: int, act_dim: int,
                 episode_steps: int):
        C, S = capacity_steps, n_streams
        self.C, self.S, self.T = C, S, episode_steps
        self.obs = np.zeros((C, S, obs_dim), np.float32)
        self.w = np.zeros((C, S, w_dim), np.float32)
        self.act = np.zeros((C, S, act_dim), np.float32)
        self.rew = np.zeros((C, S), np.float32)
        self.g = 0  #: global steps added so far; also the episode clock (g // T)

    def add(self, obs, w, act, rew) -> None:
        """One time step for every stream: ``obs (S, 26)``, ``w (S, 7)``, ``act (S, 2)``, ``rew (S,)``."""
        i = self.g % self.C
        self.obs[i], self.w[i], self.act[i], self.rew[i] = obs, w, act, rew
        self.g += 1

    def can_sample(self, length: int) -> bool:
        return self.g - max(0, self.g - self.C) >= length + 1

    def sample(self, rng: np.random.Generator, batch: int, length: int):
        """``batch`` windows of ``length + 1`` observations and ``length`` actions/rewards.

        Returns arrays ``obs (B, L+1, 26)``, ``w (B, L+1, 7)``, ``act (B, L, 2)``, ``rew (B, L)``.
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
        return self.obs[t, s], self.w[t, s], self.act[t[:, :-1], s], self.rew[t[:, :-1], s]
