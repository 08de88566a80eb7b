"""Query criterion: how promising a candidate w is to show next (SPEC §7).

The paper's UCB variant is the posterior mean plus one posterior standard deviation of
f(w), without the usual sqrt(log t) factor ("it had no clear benefit ... for the small
number of queries used"). It scores both the sampled candidates that become W_new and the
members of D_params that form W_UCB.
"""
from __future__ import annotations

import numpy as np


def upper_confidence_bound(mu: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """``UCB(w) = mu(w) + sigma(w)``, elementwise; ``mu, sigma: (n,)`` -> ``(n,)``."""
    return np.asarray(mu, dtype=np.float64) + np.asarray(sigma, dtype=np.float64)


def score_ucb(model, W, n_forward: int, rng) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Posterior moments and UCB of ``W: (n, 7)`` from one set of ``n_forward`` samples.

    Args:
        model: anything with ``mean_std(W, n_forward, rng) -> (mu, sigma)``
            (:class:`preference.model.UtilityNet`).
        W: ``(n, 7)`` candidates in physical units.
        n_forward: weight samples per evaluation.
        rng: seed or generator for the weight samples (same seed -> same functions).

    Returns:
        ``(mu, sigma, ucb)``, each ``(n,)``.
    """
    mu, sigma = model.mean_std(W, n_forward, rng)
    return mu, sigma, upper_confidence_bound(mu, sigma)
