"""A hand-written controller: pure pursuit toward the next waypoint, slowing when the scan is close.

Steering: toward the waypoint bearing if its scan bin (and the neighbours) are clear beyond
``CLEAR_RANGE``; otherwise toward the clear bin closest to that bearing (a one-line vector field
histogram), so it gets round chairs and other robots instead of stalling in front of them.

It reads only what a learned policy reads (the 26-number observation and w) and has the same
``act(obs, w, hidden) -> (action, hidden)`` signature, so it drops in wherever a policy goes:
the Table III baseline, and the study app's renderer until the RL checkpoint exists.
"""
from __future__ import annotations

import numpy as np

from sim import params as P
from sim.env import BIN_CENTERS, V_MIN
from sim.world import N_BINS

HEADING_GAIN = 1.5  #: rad/s of turn per rad of bearing error
SLOW_RANGE = (0.45, 1.4)  #: front clearance (m) at which speed is 0 .. full
CLEAR_RANGE = 1.0  #: a bin is open when its range exceeds this (m)
FRONT_BINS = np.arange(N_BINS)[np.abs(-180 + 20 * (np.arange(N_BINS) + 0.5)) <= 40]  # +-40 deg


class ScriptedController:
    """Pure pursuit with obstacle slow-down; stateless (``hidden`` passes through)."""

    name = "scripted"

    def initial_hidden(self, batch_shape: tuple[int, ...]):
        return None

    def act(self, obs: np.ndarray, w: np.ndarray, hidden=None, deterministic: bool = True):
        obs = np.asarray(obs, dtype=np.float64)
        w = np.broadcast_to(np.asarray(w, dtype=np.float64), obs.shape[:-1] + (P.DIM,))
        phi = np.arctan2(obs[..., 25], obs[..., 24])
        scan = obs[..., :N_BINS]
        # Open bins: clear themselves and with both neighbours not too close.
        open_ = (scan > CLEAR_RANGE) & (np.roll(scan, 1, -1) > 0.6) & (np.roll(scan, -1, -1) > 0.6)
        gap = np.abs(np.angle(np.exp(1j * (BIN_CENTERS - phi[..., None]))))
        gap = np.where(open_, gap, np.inf)
        best = np.argmin(gap, axis=-1)
        own = np.clip(((phi + np.pi) / (2 * np.pi / N_BINS)).astype(int), 0, N_BINS - 1)
        own_open = np.take_along_axis(open_, own[..., None], -1)[..., 0]
        any_open = np.isfinite(np.take_along_axis(gap, best[..., None], -1)[..., 0])
        phi = np.where(own_open | ~any_open, phi, BIN_CENTERS[best])
        front = obs[..., FRONT_BINS].min(axis=-1)
        lo, hi = SLOW_RANGE
        clear = np.clip((front - lo) / (hi - lo), 0.0, 1.0)
        aligned = np.clip(np.cos(phi), 0.0, 1.0) ** 2
        v = w[..., P.MAX_V] * clear * aligned
        om = np.clip(HEADING_GAIN * phi, -w[..., P.MAX_W], w[..., P.MAX_W])
        # Boxed in (nothing ahead is free): back off slowly while turning toward the waypoint.
        v = np.where(front < lo, V_MIN * 0.5, v)
        a_v = 2.0 * (v - V_MIN) / (w[..., P.MAX_V] - V_MIN) - 1.0
        a_w = om / w[..., P.MAX_W]
        return np.clip(np.stack([a_v, a_w], axis=-1), -1.0, 1.0), hidden
