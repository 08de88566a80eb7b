"""Query selection of Algorithm 2: top-k sets and the (w1, w2) pairs shown to people.

Each query pairs ``w1`` drawn uniformly from W_mean (the N_top members of D_params with the
highest mu) with ``w2`` drawn uniformly from W_UCB (the N_top with the highest UCB). Early
on the two sets overlap heavily, and a w compared with itself teaches nothing, so (our
choice; SPEC §7 leaves it open) ``w2`` is drawn uniformly from the members of W_UCB that
differ from ``w1`` -- the same distribution as redrawing until they differ -- and when
W_UCB holds nothing else, it is the highest-UCB member of D_params that differs from w1.

How the N_query draws relate to each other is open too (``pairing``). ``"independent"`` draws
both sides afresh for every query, so in one iteration of 10 queries about a third of W_UCB
(mostly the W_new just added) is never shown and a pair can come twice. ``"stratified"`` deals
each side from a shuffle of its set, a fresh shuffle per N_top queries: every member of both
sets is shown once per N_top queries, and each query's sides are still uniform over their sets.
A dealt self-pair swaps its second side with another query's where both stay distinct (else it
takes the rule above).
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


PAIRINGS = ("independent", "stratified")


def make_queries(
    points: np.ndarray,
    mu: np.ndarray,
    ucb: np.ndarray,
    *,
    n_query: int,
    n_top: int,
    rng: np.random.Generator,
    pairing: str = "independent",
) -> list[tuple[int, int]]:
    """Draw ``n_query`` pairs of row indices of ``points`` (D_params), never a w with itself.

    Args:
        points: ``(m, 7)`` D_params.
        mu, ucb: ``(m,)`` posterior mean and UCB of each row.
        n_query: number of pairs.
        n_top: size of W_mean and W_UCB.
        rng: source of the uniform draws.
        pairing: ``"independent"`` or ``"stratified"`` (module docstring).

    Returns:
        ``[(i1, i2), ...]``: ``points[i1]`` from W_mean, ``points[i2]`` from W_UCB (or the
        fallback above), and ``points[i1] != points[i2]``.

    Raises:
        NotReadyError: D_params holds fewer than two distinct parameters.
        ValueError: an unknown ``pairing``.
    """
    if pairing not in PAIRINGS:
        raise ValueError(f"pairing must be one of {PAIRINGS}, got {pairing!r}")
    points = np.asarray(points)
    w_mean = top_indices(mu, n_top)
    by_ucb = top_indices(ucb, len(points))
    w_ucb = by_ucb[:n_top]
    n_query = int(n_query)

    def same(i: int, j: int) -> bool:
        return bool(np.array_equal(points[i], points[j]))

    def second_for(i1: int) -> int:
        distinct = [int(j) for j in w_ucb if not same(j, i1)]
        if distinct:
            return distinct[rng.integers(len(distinct))]
        fallback = [int(j) for j in by_ucb if not same(j, i1)]
        if not fallback:
            raise NotReadyError("D_params holds fewer than two distinct parameters")
        return fallback[0]

    if pairing == "independent":
        queries = []
        for _ in range(n_query):
            i1 = int(w_mean[rng.integers(len(w_mean))])
            queries.append((i1, second_for(i1)))
        return queries

    def deal(members: np.ndarray) -> list[int]:
        out: list[int] = []
        while len(out) < n_query:
            out.extend(int(i) for i in members[rng.permutation(len(members))])
        return out[:n_query]

    first, second = deal(w_mean), deal(w_ucb)
    for k in range(n_query):
        if not same(first[k], second[k]):
            continue
        for j in rng.permutation(n_query):
            if j != k and not same(first[k], second[j]) and not same(first[j], second[k]):
                second[k], second[j] = second[j], second[k]
                break
        else:
            second[k] = second_for(first[k])
    return list(zip(first, second))
