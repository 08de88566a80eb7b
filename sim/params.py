"""Navigation parameter w (SPEC §1): seven numbers, Table I bounds, Table II baselines.

Every array of parameters in the project has shape ``(..., 7)`` in this order::

    w_stop, w_socialLimit, w_social, w_maxV, w_accV, w_maxW, w_accW

Physical units: w_socialLimit in s, w_maxV in m/s, w_accV in m/s^2, w_maxW in rad/s,
w_accW in rad/s^2. The networks see ``normalize(w)`` in [-1, 1].
"""
from __future__ import annotations

import math

import numpy as np

from sim.errors import ParamsError

NAMES = ("w_stop", "w_socialLimit", "w_social", "w_maxV", "w_accV", "w_maxW", "w_accW")
UNITS = ("", "s", "", "m/s", "m/s²", "rad/s", "rad/s²")
DIM = len(NAMES)
STOP, SOCIAL_LIMIT, SOCIAL, MAX_V, ACC_V, MAX_W, ACC_W = range(DIM)

LOW = np.array([-1.0, 0.0, -1.0, 0.33, 0.5, 0.33, 0.25 * math.pi])
HIGH = np.array([0.0, 4.0, 0.0, 1.2, 2.0, 1.2, math.pi])

_REWARD_PARTS = {"min": (-0.1, 0.0, 0.0), "mid": (-0.55, 2.0, -0.5), "max": (-1.0, 4.0, -1.0)}
_MOTION_PARTS = {
    "min": (0.33, 0.5, 0.33, 0.25 * math.pi),
    "mid": (0.75, 1.25, 0.75, 0.625 * math.pi),
    "max": (1.2, 2.0, 1.2, math.pi),
}
#: Table II: ``<reward>_<motion>`` -> w.
BASELINES: dict[str, np.ndarray] = {
    f"{r}_{m}": np.array(_REWARD_PARTS[r] + _MOTION_PARTS[m])
    for r in _REWARD_PARTS
    for m in _MOTION_PARTS
}


def sample(rng: np.random.Generator, size: int | tuple[int, ...] = ()) -> np.ndarray:
    """Uniform samples from p_W (Table I box): shape ``(*size, 7)``."""
    size = (size,) if isinstance(size, int) else tuple(size)
    return rng.uniform(LOW, HIGH, size=size + (DIM,))


def normalize(w: np.ndarray) -> np.ndarray:
    """Physical units -> [-1, 1] by the Table I bounds."""
    return 2.0 * (np.asarray(w, dtype=np.float64) - LOW) / (HIGH - LOW) - 1.0


def denormalize(z: np.ndarray) -> np.ndarray:
    """[-1, 1] -> physical units (inverse of :func:`normalize`)."""
    return LOW + (np.asarray(z, dtype=np.float64) + 1.0) * 0.5 * (HIGH - LOW)


def validate(w, *, atol: float = 1e-9) -> np.ndarray:
    """Return ``w`` as a float array ``(..., 7)``; raise :class:`ParamsError` on bad input.

    Checks the shape, finiteness and the Table I bounds, naming the first offending
    parameter and its bounds.
    """
    arr = np.asarray(w, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != DIM:
        raise ParamsError(f"a navigation parameter has {DIM} values {NAMES}; got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ParamsError("navigation parameter contains NaN or infinity")
    for i, name in enumerate(NAMES):
        col = arr[..., i]
        if np.any(col < LOW[i] - atol) or np.any(col > HIGH[i] + atol):
            bad = col[(col < LOW[i] - atol) | (col > HIGH[i] + atol)].flat[0]
            raise ParamsError(
                f"{name} = {bad:g} is out of bounds [{LOW[i]:g}, {HIGH[i]:g}]"
                + (f" {UNITS[i]}" if UNITS[i] else "")
            )
    return np.clip(arr, LOW, HIGH)


def parse(text: str) -> np.ndarray:
    """CLI form: a baseline name (``mid_mid``) or seven comma-separated numbers."""
    text = text.strip()
    if text in BASELINES:
        return BASELINES[text].copy()
    parts = [p for p in text.split(",")]
    if len(parts) != DIM:
        raise ParamsError(
            f"expected a baseline name ({', '.join(BASELINES)}) or {DIM} comma-separated numbers "
            f"({', '.join(NAMES)}); got {text!r}"
        )
    try:
        values = [float(p) for p in parts]
    except ValueError as exc:
        raise ParamsError(f"not a number in {text!r}: {exc}") from None
    return validate(np.array(values))


def describe(w: np.ndarray) -> str:
    """One line, human readable: ``w_stop=-0.55 w_socialLimit=2.00 s ...``."""
    w = np.asarray(w, dtype=np.float64)
    return " ".join(
        f"{n}={v:.2f}{(' ' + u) if u else ''}" for n, v, u in zip(NAMES, w, UNITS)
    )
