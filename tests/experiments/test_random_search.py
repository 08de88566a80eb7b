"""The comparison strategies: random search's Bradley-Terry MLE, PairwiseGP + EUBO."""
import numpy as np
import pytest
from scipy.optimize import approx_fprime
from scipy.special import log_expit

from preference import PreferenceConfig
from experiments.search import (
    Algorithm2,
    RandomSearch,
    bt_features,
    botorch_available,
    fit_bradley_terry,
    make_method,
)
from preference.synthetic import QuadraticUtility, comparisons
from sim import params as navparams


def _along_max_v(values):
    """Points that differ only in w_maxV (everything else at mid_mid)."""
    W = np.repeat(navparams.BASELINES["mid_mid"][None], len(values), axis=0)
    W[:, navparams.MAX_V] = values
    return W


def test_bt_mle_is_a_stationary_point_of_the_penalised_likelihood():
    rng = np.random.default_rng(0)
    win, lose = comparisons(QuadraticUtility(), navparams.sample(rng, 30), navparams.sample(rng, 30),
                            rng, temperature=1.0)
    l2 = 0.1
    theta = fit_bradley_terry(win, lose, l2)
    d = bt_features(win) - bt_features(lose)

    def objective(t):
        return -log_expit(d @ t).sum() + 0.5 * l2 * t @ t

    grad = approx_fprime(theta, objective, 1e-6)
    assert np.abs(grad).max() < 1e-3
    for _ in range(5):  # and a minimum: every nearby point is worse
        assert objective(theta + 0.05 * rng.standard_normal(theta.shape)) > objective(theta)


def test_random_search_picks_the_bt_mle_winner_on_a_hand_made_case():
    # Five points along w_maxV; the judgements say the middle one beats both neighbours
    # and each neighbour beats the one outside it: an interior optimum at x3.
    x = _along_max_v([0.4, 0.6, 0.8, 1.0, 1.15])
    win = np.stack([x[2], x[2], x[1], x[3]])
    lose = np.stack([x[1], x[3], x[0], x[4]])
    rs = RandomSearch(n_query=4, seed=0, l2=0.01)
    rs.record(win, lose)
    rs.advance()
    np.testing.assert_array_equal(rs.top(1)[0], x[2])
    # The ranking is the fitted utility's: x3 first, the outermost two last.
    theta = fit_bradley_terry(win, lose, 0.01)
    u = bt_features(x) @ theta
    assert np.argmax(u) == 2
    top = rs.top(5)
    assert {tuple(r) for r in top[3:]} == {tuple(x[0]), tuple(x[4])}
    # A monotone chain instead: the fastest wins.
    rs = RandomSearch(n_query=3, seed=0)
    rs.record(np.stack([x[4], x[3], x[2]]), np.stack([x[3], x[2], x[1]]))
    rs.advance()
    np.testing.assert_array_equal(rs.top(1)[0], x[4])


def test_random_search_proposes_fresh_uniform_pairs():
    rs = RandomSearch(n_query=5, seed=3)
    p = rs.propose()
    assert p.shape == (5, 2, 7)
    navparams.validate(p)
    assert not any(np.array_equal(a, b) for a, b in p)
    rs.record(p[:, 0], p[:, 1])
    rs.advance()
    q = rs.propose()
    assert not np.isin(q, p).all()
    assert len(rs.top(10)) == 10  # every queried point is a candidate


def test_make_method_names():
    cfg = PreferenceConfig(n_query=3, n_top=3, n_update=5, n_sample=20, n_forward=4)
    assert isinstance(make_method("alg2", cfg, 0), Algorithm2)
    assert isinstance(make_method("random", cfg, 0), RandomSearch)
    with pytest.raises(ValueError, match="unknown method"):
        make_method("bayesopt", cfg, 0)


@pytest.mark.skipif(not botorch_available(), reason="BoTorch (the bench extra) is not installed")
def test_pairwisegp_learns_a_direction_and_proposes_valid_pairs():
    from experiments.search import PairwiseGPSearch

    u = QuadraticUtility()
    rng = np.random.default_rng(0)
    gp = PairwiseGPSearch(n_query=4, n_top=3, n_candidates=30, seed=1)
    for _ in range(3):
        p = gp.propose()
        assert p.shape == (4, 2, 7)
        navparams.validate(p)
        assert not any(np.array_equal(a, b) for a, b in p)
        win, lose = comparisons(u, p[:, 0], p[:, 1], rng, temperature=0.0)
        gp.record(win, lose)
        gp.advance()
    queried = gp._points
    best = gp.top(1)[0]
    assert any(np.array_equal(best, q) for q in queried)
    # Better than the median queried point under the true utility.
    assert u(best) > np.median(u(queried))
