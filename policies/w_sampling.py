"""The training distribution of w: SPEC §1's uniform p_W, with a share of agents near the corners
of the motion part, and the redrawing of the reward part that relabelling uses.

Why the corners: the Table III cells with motion part ``min`` (all four motion numbers at their
lower bound) are where the policy lost; uniform p_W puts about 0.05 % of episodes within 15 % of
that corner in all four numbers, so it is hardly ever trained. A corner agent draws each motion
number near one of Table II's levels {min, mid, max} (with probability ``SAME_LEVEL`` the same level
for all four, as the baselines are), jittered and clipped to Table I. The reward part stays uniform.
"""
from __future__ import annotations

import numpy as np

from sim import params as P

MOTION = np.array([P.MAX_V, P.ACC_V, P.MAX_W, P.ACC_W])
REWARD = np.array([P.STOP, P.SOCIAL_LIMIT, P.SOCIAL])
#: Table II's motion levels, one row per level (min, mid, max), one column per motion number.
LEVELS = np.stack([P.BASELINES[f"mid_{m}"][MOTION] for m in ("min", "mid", "max")])
SAME_LEVEL = 0.5


def sample_training_w(rng: np.random.Generator, n: int, corner_share: float, jitter: float) -> np.ndarray:
    """``(n, 7)`` w for one episode's agents: uniform, and a ``corner_share`` of them near corners."""
    w = P.sample(rng, n)
    corner = rng.random(n) < corner_share
    k = int(corner.sum())
    if k:
        level = rng.integers(0, 3, size=(k, len(MOTION)))
        same = rng.random(k) < SAME_LEVEL
        level[same] = level[same, :1]
        span = (P.HIGH - P.LOW)[MOTION]
        values = LEVELS[level, np.arange(len(MOTION))] + rng.uniform(-jitter, jitter, (k, len(MOTION))) * span
        w[np.ix_(corner, MOTION)] = np.clip(values, P.LOW[MOTION], P.HIGH[MOTION])
    return w


def sample_reward_part(rng: np.random.Generator, n: int) -> np.ndarray:
    """``(n, 3)`` uniform (w_stop, w_socialLimit, w_social) from Table I."""
    return rng.uniform(P.LOW[REWARD], P.HIGH[REWARD], size=(n, len(REWARD)))


def rebuild_reward(free: np.ndarray, stop: np.ndarray, t_social: np.ndarray, reward_w: np.ndarray) -> np.ndarray:
    """SPEC §4's reward from its w-free part and the events: ``free + w_stop [stop or collision]
    + w_social [t_social < w_socialLimit]``; ``reward_w (..., 3)`` broadcasts over the steps."""
    w_stop, limit, w_social = (reward_w[..., i] for i in range(3))
    return free + w_stop * stop + w_social * (t_social < limit)
