"""Query selection of Algorithm 2: top-k sets and the (w1, w2) pairs shown to people.

Each query pairs ``w1`` drawn uniformly from W_mean (the N_top members of D_params with the
highest mu) with ``w2`` drawn uniformly from W_UCB (the N_top with the highest UCB). Early
on the two sets overlap heavily, and a w compared with itself teaches nothing, so (our
choice; SPEC §7 leaves it open) ``w2`` is drawn uniformly from the members of W_UCB that
differ from ``w1`` -- the same distribution as redrawing until they differ -- and when
W_UCB holds nothing else, it is the highest-UCB member of D_params that differs from w1.
"""
from __future__ import annotations

import numpy as np

from .errors import NotReadyError


def top_indices(scores: np.ndarray, k: int) -> np.ndarray:
    """Indices of the ``k`` highest scores, best first; ties keep the earlier index."""
    order = np.argsort(-np.asarray(scores, dtype=np.float64), kind="stable")
    return order[: int(k)]


def rank_of_best_scored(score, truth) -> tuple[int, int]:
    """The index of the highest ``score``, and where that item stands by ``truth``
    (1 = nothing is truly better; ties with it do not count as better)."""
    truth = np.asarray(truth, dtype=np.float64)
    i = int(np.argmax(np.asarray(score, dtype=np.float64)))
    return i, int(1 + np.sum(truth > truth[i]))


def make_queries(
    points: np.ndarray,
    mu: np.ndarray,
    ucb: np.ndarray,
    *,
    n_query: int,
    n_top: int,
    rng: np.random.Generator,
) -> list[tuple[int, int]]:
    """Draw ``n_query`` pairs of row indices of ``points`` (D_params), never a w with itself.

    Args:
        points: ``(m, 7)`` D_params.
        mu, ucb: ``(m,)`` posterior mean and UCB of each row.
        n_query: number of pairs.
        n_top: size of W_mean and W_UCB.
        rng: source of the uniform draws.

    Returns:
        ``[(i1, i2), ...]``: ``points[i1]`` from W_mean, ``points[i2]`` from W_UCB (or the
        fallback above), and ``points[i1] != points[i2]``.

    Raises:
        NotReadyError: D_params holds fewer than two distinct parameters.
    """
    points = np.asarray(points)
    w_mean = top_indices(mu, n_top)
    by_ucb = top_indices(ucb, len(points))
    w_ucb = by_ucb[:n_top]
    queries = []
    for _ in range(int(n_query)):
        i1 = int(w_mean[rng.integers(len(w_mean))])
        distinct = [int(j) for j in w_ucb if not np.array_equal(points[j], points[i1])]
        if distinct:
            i2 = distinct[rng.integers(len(distinct))]
        else:
            fallback = [int(j) for j in by_ucb if not np.array_equal(points[j], points[i1])]
            if not fallback:
                raise NotReadyError("D_params holds fewer than two distinct parameters")
            i2 = fallback[0]
        queries.append((i1, i2))
    return queries
