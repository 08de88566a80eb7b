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


@pytest.mark.parametrize("overlap", [0, 4, 10])
def test_stratified_shows_every_member_of_both_sets_once(overlap):
    # 20 distinct w; W_mean = rows 0-9 by mu, W_UCB = rows (10 - overlap) .. (19 - overlap) by UCB
    points = np.arange(20 * 7, dtype=float).reshape(20, 7)
    mu = -np.arange(20.0)
    ucb = -np.abs(np.arange(20.0) - (10 - overlap) - 4.5)
    w_mean, w_ucb = set(range(10)), set(range(10 - overlap, 20 - overlap))
    for seed in range(20):
        queries = make_queries(points, mu, ucb, n_query=10, n_top=10, rng=np.random.default_rng(seed),
                               pairing="stratified")
        first, second = [q[0] for q in queries], [q[1] for q in queries]
        assert sorted(first) == sorted(w_mean)
        assert sorted(second) == sorted(w_ucb)
        assert all(a != b for a, b in queries)


def test_stratified_sides_are_uniform_over_their_sets():
    points = np.arange(6 * 7, dtype=float).reshape(6, 7)
    mu = np.array([5.0, 4.0, 3.0, 0.0, 0.0, 0.0])
    ucb = np.array([0.0, 9.0, 8.0, 7.0, 0.0, 0.0])  # W_mean {0,1,2}, W_UCB {1,2,3}
    rng = np.random.default_rng(3)
    queries = [q for _ in range(1000)
               for q in make_queries(points, mu, ucb, n_query=3, n_top=3, rng=rng, pairing="stratified")]
    assert all(a != b for a, b in queries)
    for side, members in ((0, (0, 1, 2)), (1, (1, 2, 3))):
        counts = np.bincount([q[side] for q in queries], minlength=6)[list(members)]
        assert counts.sum() == 3000 and counts.min() > 900  # 1000 each, exactly, when dealt
    pairs = {q for q in queries}
    assert pairs >= {(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 1), (2, 3)}


def test_stratified_falls_back_when_no_swap_is_left():
    points = np.arange(4 * 7, dtype=float).reshape(4, 7)
    mu = np.array([5.0, 1.0, 2.0, 0.0])
    ucb = np.array([9.0, 1.0, 3.0, 2.0])  # w0 tops both sets of one: every deal is (0, 0)
    queries = make_queries(points, mu, ucb, n_query=3, n_top=1, rng=np.random.default_rng(0),
                           pairing="stratified")
    assert queries == [(0, 2)] * 3


def test_unknown_pairing_is_refused():
    with pytest.raises(ValueError, match="pairing"):
        make_queries(np.eye(7)[:3], np.zeros(3), np.zeros(3), n_query=2, n_top=2,
                     rng=np.random.default_rng(0), pairing="greedy")
    from preference import PreferenceConfig
    with pytest.raises(errors.ConfigError, match="pairing"):
        PreferenceConfig(pairing="greedy")


def test_cells_from_before_the_pairing_field_still_count_as_independent():
    from preference import PreferenceConfig
    from experiments.experiment import alg2_cell_is_current

    now = PreferenceConfig().to_dict()
    before = {k: v for k, v in now.items() if k != "pairing"}
    cell = {"final_candidates": [], "model": before}
    assert alg2_cell_is_current(cell, now)
    assert not alg2_cell_is_current(cell, PreferenceConfig(pairing="stratified").to_dict())
    assert not alg2_cell_is_current({"final_candidates": [], "model": {**before, "lr": 1.0}}, now)
