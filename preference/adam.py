"""Adam (Kingma & Ba, 2015) on one flat numpy array, updated in place.

The utility net keeps all its variational parameters in one array, so one Adam over that
array is a handful of vector operations per step (the training loop is overhead-bound, see
:mod:`preference.bayes_layer`). Same update and bias correction as ``torch.optim.Adam``
(without weight decay or amsgrad); ``tests/preference/test_adam.py`` checks the two agree.
"""
from __future__ import annotations

import math

import numpy as np


class Adam:
    """Adam state (first and second moments, step count) for an array of ``shape``.

    Args:
        shape: shape of the parameter array it will update.
        lr: step size.
        betas: decay rates of the first and second moment estimates.
        eps: added to the denominator for numerical safety.
    """

    def __init__(self, shape, *, lr: float, betas=(0.9, 0.999), eps: float = 1e-8,
                 dtype=np.float32):
        self.lr, self.betas, self.eps = float(lr), (float(betas[0]), float(betas[1])), float(eps)
        self.m = np.zeros(shape, dtype=dtype)
        self.v = np.zeros(shape, dtype=dtype)
        self.t = 0
        self._tmp = np.zeros(shape, dtype=dtype)

    def step(self, params: np.ndarray, grad: np.ndarray) -> None:
        """One update of ``params`` (in place) from ``grad``."""
        b1, b2 = self.betas
        self.t += 1
        self.m *= b1
        self.m += (1.0 - b1) * grad
        self.v *= b2
        np.multiply(grad, grad, out=self._tmp)
        self._tmp *= 1.0 - b2
        self.v += self._tmp
        bias1 = 1.0 - b1**self.t
        bias2 = 1.0 - b2**self.t
        # params -= lr / bias1 * m / (sqrt(v / bias2) + eps)
        np.sqrt(self.v, out=self._tmp)
        self._tmp *= 1.0 / math.sqrt(bias2)
        self._tmp += self.eps
        np.divide(self.m, self._tmp, out=self._tmp)
        self._tmp *= self.lr / bias1
        params -= self._tmp

    def state_dict(self) -> dict:
        """Plain-python/numpy copy of the state (moments, step count, hyperparameters)."""
        return {"lr": self.lr, "betas": self.betas, "eps": self.eps, "t": self.t,
                "m": self.m.copy(), "v": self.v.copy()}

    def load_state_dict(self, state: dict) -> None:
        """Restore from :meth:`state_dict`; the moment arrays must have this state's shape."""
        m, v = np.asarray(state["m"]), np.asarray(state["v"])
        if m.shape != self.m.shape or v.shape != self.v.shape:
            raise ValueError(f"Adam state has shape {m.shape}, expected {self.m.shape}")
        self.lr, self.eps = float(state["lr"]), float(state["eps"])
        self.betas = (float(state["betas"][0]), float(state["betas"][1]))
        self.t = int(state["t"])
        np.copyto(self.m, m)
        np.copyto(self.v, v)
