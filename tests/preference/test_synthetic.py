"""Synthetic utility and the Bradley-Terry chooser."""
import numpy as np
import pytest
from scipy.special import expit

from preference import errors
from preference.synthetic import QuadraticUtility, choose, comparisons
from sim import params as navparams


def test_choice_frequency_follows_bradley_terry():
    rng = np.random.default_rng(0)
    u1, u2 = np.full(20000, 0.3), np.full(20000, -0.2)
    for temperature in (0.5, 2.0):
        freq = choose(u1, u2, rng, temperature).mean()
        assert freq == pytest.approx(expit(0.5 / temperature), abs=0.015)
    assert choose(1.0, 0.0, rng, temperature=0.0) is True
    assert choose(np.array([0.0, 2.0]), np.array([1.0, 1.0]), rng, 0.0).tolist() == [False, True]
    with pytest.raises(ValueError):
        choose(0.0, 1.0, rng, temperature=-1.0)


def test_utility_is_smooth_with_an_interior_optimum_in_some_coordinates():
    utility = QuadraticUtility()
    rng = np.random.default_rng(1)
    W = navparams.sample(rng, 1000)
    u = utility(W)
    assert u.shape == (1000,) and np.ptp(u) > 4.0
    assert utility(W[0]) == pytest.approx(u[0])
    with pytest.raises(errors.InvalidParameterError):
        utility(np.full((2, 7), 100.0))


def test_comparisons_order_each_pair_by_the_choice():
    utility = QuadraticUtility()
    rng = np.random.default_rng(2)
    w1, w2 = navparams.sample(rng, 50), navparams.sample(rng, 50)
    win, lose = comparisons(utility, w1, w2, rng, temperature=0.0)
    assert np.all(utility(win) >= utility(lose))
    assert {tuple(r) for r in np.concatenate([win, lose])} == {
        tuple(r) for r in np.concatenate([w1, w2])}
