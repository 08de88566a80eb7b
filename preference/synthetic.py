"""Synthetic utilities and a Bradley-Terry chooser: ground truth for tests, no simulator.

:class:`QuadraticUtility` is a known smooth utility of w (a concave quadratic with one
interaction term, on normalised w), so a fitted model can be scored against the truth
(Spearman rank correlation) and Algorithm 2 can be dry-run end to end in milliseconds.
:func:`choose` draws a noisy judgement from the Bradley-Terry model of SPEC §7.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.special import expit

from sim import params as navparams

from .validation import check_params


@dataclass(frozen=True)
class QuadraticUtility:
    """``u(w) = sum_i a_i z_i - sum_i b_i (z_i - c_i)^2 + g z_1 z_2``, ``z = normalize(w)``.

    The defaults give a utility with an interior optimum in some coordinates and a
    boundary optimum in others (e.g. faster is better), spanning roughly [-7, 3] over
    the box. Coefficients are per parameter in SPEC §1 order.
    """

    linear: tuple[float, ...] = (0.8, 0.5, -0.6, 1.2, 0.4, -0.7, 0.3)
    curvature: tuple[float, ...] = (0.6, 0.3, 0.5, 0.8, 0.4, 0.6, 0.3)
    centre: tuple[float, ...] = (0.2, -0.4, 0.5, 0.6, -0.3, 0.1, 0.4)
    interaction: float = 0.5
    _arrays: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        arrays = tuple(np.asarray(v, dtype=np.float64) for v in
                       (self.linear, self.curvature, self.centre))
        for name, arr in zip(("linear", "curvature", "centre"), arrays):
            if arr.shape != (navparams.DIM,):
                raise ValueError(f"{name} needs {navparams.DIM} values, got {arr.shape}")
        object.__setattr__(self, "_arrays", arrays)

    def __call__(self, w) -> np.ndarray:
        """Utility of ``w: (..., 7)`` in physical units -> ``(...)``."""
        w = np.asarray(w, dtype=np.float64)
        check_params(w.reshape(-1, navparams.DIM), what="w")
        a, b, c = self._arrays
        z = navparams.normalize(w)
        return z @ a - np.square(z - c) @ b + self.interaction * z[..., 1] * z[..., 2]


def choose(u1, u2, rng: np.random.Generator, temperature: float = 1.0):
    """Bradley-Terry judgement: True where the first option is preferred.

    ``P(first preferred) = 1 / (1 + exp((u2 - u1) / temperature))``; ``temperature = 0``
    is a noiseless chooser (ties broken by a fair coin).

    Args:
        u1, u2: utilities of the two options (scalars or arrays of one shape).
        rng: source of the noise.
        temperature: scale of the judgement noise, >= 0.

    Returns:
        A bool (scalar inputs) or a bool array.
    """
    if not temperature >= 0.0:
        raise ValueError(f"temperature must be >= 0, got {temperature!r}")
    u1, u2 = np.asarray(u1, dtype=np.float64), np.asarray(u2, dtype=np.float64)
    if temperature == 0.0:
        p = np.where(u1 > u2, 1.0, np.where(u1 < u2, 0.0, 0.5))
    else:
        p = expit((u1 - u2) / temperature)
    first = rng.random(np.shape(p)) < p
    return bool(first) if np.ndim(first) == 0 else first


def comparisons(utility, w1, w2, rng: np.random.Generator, temperature: float = 1.0):
    """Judge pairs row by row: returns ``(w_win, w_lose)``, both ``(n, 7)``."""
    w1, w2 = check_params(w1, what="w1"), check_params(w2, what="w2")
    first = np.asarray(choose(utility(w1), utility(w2), rng, temperature)).reshape(-1, 1)
    return np.where(first, w1, w2), np.where(first, w2, w1)
