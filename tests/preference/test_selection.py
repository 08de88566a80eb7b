"""Selector and criterion: top-k order, the self-pair fallback, UCB."""
import numpy as np
import pytest

from preference import errors
from preference.acquisition import upper_confidence_bound
from preference.selection import make_queries, top_indices


def test_ucb_is_mean_plus_one_sigma():
    np.testing.assert_array_equal(upper_confidence_bound([1.0, -2.0], [0.5, 3.0]), [1.5, 1.0])


def test_top_indices_best_first_ties_stable():
    assert top_indices(np.array([0.1, 0.9, 0.5, 0.9]), 3).tolist() == [1, 3, 2]


def test_self_pair_falls_back_to_the_next_best_ucb():
    points = np.arange(4 * 7, dtype=float).reshape(4, 7)
    mu = np.array([5.0, 1.0, 2.0, 0.0])
    ucb = np.array([9.0, 1.0, 3.0, 2.0])  # w0 tops both lists; next-best UCB is w2
    queries = make_queries(points, mu, ucb, n_query=5, n_top=1, rng=np.random.default_rng(0))
    assert queries == [(0, 2)] * 5


def test_w2_is_uniform_over_the_distinct_members_of_w_ucb():
    points = np.arange(5 * 7, dtype=float).reshape(5, 7)
    mu = np.array([5.0, 4.0, 0.0, 0.0, 0.0])
    ucb = np.array([9.0, 8.0, 7.0, 0.0, 0.0])
    queries = make_queries(points, mu, ucb, n_query=3000, n_top=3, rng=np.random.default_rng(1))
    first = np.array([q[0] for q in queries])
    assert set(first) == {0, 1, 2}
    for i1 in (0, 1, 2):
        seconds = [q[1] for q in queries if q[0] == i1]
        assert i1 not in seconds
        counts = np.bincount(seconds, minlength=3)[[j for j in (0, 1, 2) if j != i1]]
        assert counts.min() > 0.4 * len(seconds)


def test_duplicate_values_count_as_the_same_parameter():
    points = np.zeros((3, 7))
    points[2] += 1.0  # rows 0 and 1 are the same w
    queries = make_queries(points, np.array([2.0, 1.0, 0.0]), np.array([2.0, 1.0, 0.0]),
                           n_query=4, n_top=2, rng=np.random.default_rng(2))
    assert all(not np.array_equal(points[a], points[b]) for a, b in queries)
    with pytest.raises(errors.NotReadyError):
        make_queries(np.zeros((2, 7)), np.zeros(2), np.zeros(2), n_query=1, n_top=2,
                     rng=np.random.default_rng(0))
