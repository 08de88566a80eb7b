"""Input checks shared by the model and the optimizer: sim's bounds, this package's errors."""
from __future__ import annotations

import numpy as np

from sim import params as navparams
from sim.errors import ParamsError

from .errors import InvalidParameterError


def check_params(w, *, what: str = "w", ndim: int = 2) -> np.ndarray:
    """Return ``w`` as float64 of shape ``(n, 7)`` (``ndim=2``) or ``(7,)`` (``ndim=1``).

    Raises:
        InvalidParameterError: wrong shape, NaN/inf, or a value outside the Table I bounds
            (the message names the argument, the parameter and its bounds).
    """
    try:
        arr = np.asarray(w, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidParameterError(f"{what}: not an array of numbers ({exc})") from None
    expected = (navparams.DIM,) if ndim == 1 else ("n", navparams.DIM)
    if arr.ndim != ndim or arr.shape[-1] != navparams.DIM:
        raise InvalidParameterError(
            f"{what}: expected shape {expected} of {navparams.NAMES}, got {arr.shape}"
        )
    try:
        return navparams.validate(arr)
    except ParamsError as exc:
        raise InvalidParameterError(f"{what}: {exc}") from exc
