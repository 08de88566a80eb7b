"""Privileged state: what the simulator knows about an agent's surroundings and the actor never sees.

The training critic of an asymmetric actor-critic (Pinto et al. 2018) reads it; the actor keeps
SPEC §3's noisy 26 numbers. It is a near-Markov summary of one agent's situation, in its own frame:

- the true scan (no noise) and the other agents' part of it, so a robot and a wall differ (36);
- the agent's true linear and angular velocity (2);
- the current waypoint: cos, sin of its bearing and its distance, capped at ``WAYPOINT_CAP`` (3);
- the ``K_NEAREST`` nearest other agents within ``NEIGHBOUR_RANGE``: position and velocity relative
  to this agent, distance, time until the two footprints' circles meet if both keep their current
  velocities (capped at ``TTC_CAP``), and a present flag (7 each; zeros for an absent one).
"""
from __future__ import annotations

import numpy as np

from sim.world import MAX_RANGE, N_BINS, ROBOT_HALF

K_NEAREST = 4
NEIGHBOUR_RANGE = 4.0  #: m: beyond SOCIAL_RANGE (3 m), so the critic sees who is about to matter
TTC_CAP = 4.0  #: s: the t_social horizon
WAYPOINT_CAP = 5.0  #: m
CONTACT = 2.0 * ROBOT_HALF * np.sqrt(2.0)  #: centre distance at which two circumscribed footprints touch
PER_NEIGHBOUR = 7
DIM = 2 * N_BINS + 2 + 3 + K_NEAREST * PER_NEIGHBOUR


def privileged_state(env) -> np.ndarray:
    """``(E, N, DIM)`` float32 for every agent of a :class:`sim.env.NavEnv` at its current step."""
    E, N = env.pos.shape[:2]
    out = np.zeros((E, N, DIM), np.float32)
    out[..., :N_BINS] = env.clean_scan / (MAX_RANGE / 2) - 1.0
    out[..., N_BINS:2 * N_BINS] = env.agent_scan / (MAX_RANGE / 2) - 1.0
    k = 2 * N_BINS
    out[..., k] = env.v
    out[..., k + 1] = env.om
    c, s = np.cos(env.theta), np.sin(env.theta)
    rel = env.waypoints_xy() - env.pos
    bearing = np.arctan2(rel[..., 1], rel[..., 0]) - env.theta
    out[..., k + 2] = np.cos(bearing)
    out[..., k + 3] = np.sin(bearing)
    out[..., k + 4] = np.minimum(np.hypot(rel[..., 0], rel[..., 1]), WAYPOINT_CAP) / WAYPOINT_CAP
    if N < 2:
        return out
    vel = np.stack([env.v * c, env.v * s], axis=-1)  # world frame, (E, N, 2)
    d = env.pos[:, None, :, :] - env.pos[:, :, None, :]  # d[e, i, j] = pos_j - pos_i
    dv = vel[:, None, :, :] - vel[:, :, None, :]
    dist = np.hypot(d[..., 0], d[..., 1])
    dist[:, np.arange(N), np.arange(N)] = np.inf
    kk = min(K_NEAREST, N - 1)
    order = np.argsort(dist, axis=-1)[..., :kk]  # (E, N, kk)
    take = lambda a: np.take_along_axis(a, order[..., None] if a.ndim == 4 else order, axis=2)  # noqa: E731
    dn, dvn, distn = take(d), take(dv), take(dist)
    present = distn < NEIGHBOUR_RANGE
    ci, si = c[..., None], s[..., None]
    # Into this agent's frame.
    px, py = dn[..., 0] * ci + dn[..., 1] * si, -dn[..., 0] * si + dn[..., 1] * ci
    vx, vy = dvn[..., 0] * ci + dvn[..., 1] * si, -dvn[..., 0] * si + dvn[..., 1] * ci
    ttc = _circle_ttc(px, py, vx, vy)
    feats = np.stack([px / NEIGHBOUR_RANGE, py / NEIGHBOUR_RANGE, vx, vy, distn / NEIGHBOUR_RANGE,
                      ttc / TTC_CAP, np.ones_like(px)], axis=-1)
    feats[~present] = 0.0
    base = k + 5
    out[..., base:base + kk * PER_NEIGHBOUR] = feats.reshape(E, N, kk * PER_NEIGHBOUR)
    return out


def _circle_ttc(px, py, vx, vy) -> np.ndarray:
    """Time until ``|p + v t| = CONTACT`` (0 if already closer), capped at ``TTC_CAP``."""
    b = px * vx + py * vy
    a = vx * vx + vy * vy
    c = px * px + py * py - CONTACT ** 2
    disc = b * b - a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
    t = np.where((disc < 0) | (a < 1e-12) | (t < 0), TTC_CAP, t)
    t = np.where(c <= 0, 0.0, t)
    return np.minimum(t, TTC_CAP)
