"""Shared pieces of the batched environment (:mod:`sim.env`): the constants of SPEC §2-4 and of our
choices, the commanded-velocity map and arc of the motion model, and the small array helpers the
scan, the contact tests and the step all use.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from sim import params as P
from sim.world import N_ANGLES, N_BINS, ROBOT_HALF

try:  # the clip ufunc itself: np.clip's result, without its Python-level argument handling
    from numpy._core.umath import clip as _clip
except ImportError:  # pragma: no cover - numpy < 2
    _clip = np.clip
_nonzero = np.ndarray.nonzero  #: ``np.nonzero`` of an array, without the dispatch overhead

DT = 0.15  #: seconds per step (SPEC §2)
V_MIN = -0.2  #: reverse speed limit (m/s)
DECEL = 2.0  #: slowing down (m/s^2)
STOP_TTC = 1.0  #: emergency stop threshold (s)
SOCIAL_RANGE = 3.0  #: other agents considered for t_social (m)
T_SOCIAL_MAX = 4.0  #: t_social horizon and cap (s)
TTC_STEP = 0.1  #: sweep sample spacing (s)
WAYPOINT_RADIUS = 1.0  #: waypoint reached below this distance (m)
R_BASE = -0.01
OBS_DIM = 26
SCAN_NOISE, SCALE_NOISE, PHI_NOISE = 0.05, 0.05, 0.1
MAX_GOALS = 512  #: goal sequence length per agent and episode
AGENT_RAYS = 12  #: rays per nearby agent for the dynamic part of the scan
_RAY_OFFSETS = np.linspace(-1.0, 1.0, AGENT_RAYS)
SPAWN_SEPARATION = 1.0
SPAWN_JITTER = 0.03  #: uniform jitter (m) of a spawn around its cell centre, per axis
#: min clearance of a spawn cell: the square's half-diagonal (any heading) plus the jitter
SPAWN_CLEARANCE = ROBOT_HALF * math.sqrt(2) + SPAWN_JITTER * math.sqrt(2) + 0.01
SCAN_EXACT_SPREAD = 0.3  #: table cells disagreeing by more (m) -> the exact bin instead (see _scan)
BIN_CENTERS = np.deg2rad(-180.0 + 20.0 * (np.arange(N_BINS) + 0.5))
_BIN_COS, _BIN_SIN = np.cos(BIN_CENTERS), np.sin(BIN_CENTERS)
_BIN_START = (20 * np.arange(N_BINS) + 180) % 360  #: first ray of each bin relative to the heading (deg)
#: scan table corners of a bilinear lookup: x steps (times ny * N_ANGLES) and y offsets
_CORNER_X = np.array([0, 1, 0, 1]).reshape(4, 1, 1, 1)
_CORNER_Y = np.array([0, 0, 1, 1]).reshape(4, 1, 1, 1) * N_ANGLES

#: t_social sweep times: 0.1 s steps up to the stop threshold, 0.2 s beyond (s)
SOCIAL_TAUS = np.concatenate([np.arange(1, 11) * 0.1, 1.0 + np.arange(1, 16) * 0.2])
#: obstacle TTC sweep times (s): the first of SOCIAL_TAUS (the sweeps share one arc)
_OBSTACLE_TAUS = np.arange(1, int(round(STOP_TTC / TTC_STEP)) + 1) * TTC_STEP
assert np.array_equal(_OBSTACLE_TAUS, SOCIAL_TAUS[: len(_OBSTACLE_TAUS)])

_SIGNS = np.array([-1.0, 1.0]).reshape(2, 1, 1, 1)

REWARD_PARTS = ("base", "waypointDist", "waypoint", "stop", "social")


def command_to_velocity(action: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Action in [-1, 1]^2 -> desired (v in [-0.2, w_maxV], omega in [-w_maxW, w_maxW])."""
    a = _clip(action, -1.0, 1.0)
    v = V_MIN + (a[..., 0] + 1.0) * 0.5 * (w[..., P.MAX_V] - V_MIN)
    om = a[..., 1] * w[..., P.MAX_W]
    return v, om

def arc_poses(v: np.ndarray, om: np.ndarray, taus: np.ndarray):
    """Poses relative to the start after moving on (v, omega) for times ``taus``: ``(..., T)``."""
    v, om = np.asarray(v, dtype=np.float64), np.asarray(om, dtype=np.float64)
    x, y, th = _arc(v, om, taus)[:3]
    return x, y, th

def _arc(v: np.ndarray, om: np.ndarray, taus: np.ndarray) -> np.ndarray:
    """:func:`arc_poses` plus ``cos(th)``, ``sin(th)`` of its headings, stacked:
    ``(5, ..., T)`` = ``x, y, th, c, s``."""
    v, om = v[..., None], om[..., None]
    out = np.empty((5,) + np.broadcast_shapes(v.shape, om.shape, np.shape(taus)))
    x, y, th, c, s = out
    np.multiply(om, taus, out=th)
    np.cos(th, out=c)
    np.sin(th, out=s)
    small = np.abs(om) < 1e-6
    if not small.any():  # the usual case: no straight-line branch (same values as below)
        r = v / om
        np.multiply(r, s, out=x)
        np.multiply(r, 1.0 - c, out=y)
        return out
    safe = np.where(small, 1.0, om)
    r = v / safe
    x[...] = np.where(small, v * taus, r * s)
    y[...] = np.where(small, 0.5 * v * om * taus**2, r * (1.0 - c))
    return out

def seed_list(seed: int | Sequence[int]) -> list[int]:
    """One integer seed, or a non-empty sequence of them (one per group of envs), as a list."""
    arr = np.atleast_1d(np.asarray(seed))
    if arr.ndim != 1 or arr.size == 0 or not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"seed must be an integer or a non-empty sequence of integers, got {seed!r}")
    return [int(x) for x in arr]

def _pose_after(pos: np.ndarray, th: np.ndarray, v: np.ndarray, om: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pose after one step at ``(v, om)``: the move follows the mid-step heading."""
    mid = th + 0.5 * om * DT
    return pos + (v * DT)[..., None] * _stack_last([np.cos(mid), np.sin(mid)]), _wrap(th + om * DT)

def _may_touch(clearance: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Robots whose square, moving at ``v`` for a step, may reach a segment (``clearance``:
    :meth:`NavEnv._static_clearance` of the current positions): the exact test's candidates."""
    return clearance < np.abs(v) * DT + ROBOT_HALF * math.sqrt(2) + 1e-3

def _stack_last(arrays) -> np.ndarray:
    """``np.stack(arrays, axis=-1)`` (the same array) with less call overhead."""
    return np.concatenate([a[..., None] for a in arrays], axis=-1)

def _pair_offsets(pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``d[e, i, j] = pos_j - pos_i`` ``(E, N, N, 2)`` and its squared length ``(E, N, N)``, with
    ``inf`` on the diagonal (an agent is never its own neighbour)."""
    d = pos[:, None, :, :] - pos[:, :, None, :]
    d2 = d * d
    dist2 = d2[..., 0] + d2[..., 1]  # np.sum(d * d, axis=-1), without a reduction's overhead
    n = pos.shape[1]
    dist2.reshape(len(pos), n * n)[:, :: n + 1] = np.inf
    return d, dist2

def _norm(x: np.ndarray) -> np.ndarray:
    """``np.linalg.norm(x, axis=-1)`` (the same operations, so the same bits), without its overhead."""
    return np.sqrt(np.add.reduce(x * x, axis=-1))

def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + math.pi) % (2 * math.pi) - math.pi

def _wrap_large(a: np.ndarray) -> np.ndarray:
    """:func:`_wrap`, bit for bit, faster on large arrays within two turns of the range.

    numpy's float remainder is ``m = fmod(y, b)``, plus ``b`` when ``m < 0``, and ``+0.0`` when
    ``m == 0``. For ``-b <= y < 2 b`` that is ``y + b`` (y < 0), ``y - b`` (y >= b, exact) or
    ``y`` (fmod is exact): the selects below, without the slow libm call.
    """
    y = a + math.pi
    if y.size < 4096 or not (y.min() >= -2 * math.pi and y.max() < 4 * math.pi):
        return y % (2 * math.pi) - math.pi
    two_pi = 2 * math.pi
    return np.where(y < 0.0, y + two_pi, np.where(y >= two_pi, y - two_pi, y)) - math.pi
