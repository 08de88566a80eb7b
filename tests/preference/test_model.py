"""UtilityNet: the loss by hand, fitting a known utility, sigma, mean_std, state, bad input."""
import io
import math

import numpy as np
import pytest
import torch
from scipy import stats

from preference import UtilityNet, errors
from preference import model as model_module
from preference.bayes_layer import inverse_softplus
from preference.model import bradley_terry_nll
from preference.synthetic import QuadraticUtility, comparisons
from sim import params as navparams


def test_bradley_terry_nll_by_hand():
    f_win, f_lose = np.array([1.0, 0.0, -2.0]), np.array([0.0, 2.0, -2.0])
    expected = (math.log(1 + math.exp(-1.0)) + math.log(1 + math.exp(2.0)) + math.log(2.0)) / 3
    assert bradley_terry_nll(f_win, f_lose) == pytest.approx(expected, rel=1e-12)


def test_loss_of_a_tiny_net_by_hand():
    """7 -> 1 -> 1 net with hand-set means and sigma ~ 0: loss = BT NLL + KL / n."""
    net = UtilityNet((1,), prior_sigma=2.0, seed=0)
    w1 = np.array([0.5, 0, 0, 0, 0, 0, -1.0])  # first layer weights, bias 0.25
    net.params[0] = np.concatenate([w1, [0.25], [3.0]]).astype(np.float32)
    net.params[1] = inverse_softplus(1e-6)
    win = navparams.denormalize(np.array([[0.8, 0, 0, 0, 0, 0, -0.4]]))
    lose = navparams.denormalize(np.array([[-0.2, 0, 0, 0, 0, 0, 0.6]]))
    f_win = 3.0 * max(0.0, 0.5 * 0.8 + 0.4 + 0.25)  # 3.15
    f_lose = 3.0 * max(0.0, -0.1 - 0.6 + 0.25)  # 0 (ReLU)
    nll = math.log(1 + math.exp(f_lose - f_win))
    sigma, p = 1e-6, 2.0
    kl = 9 * (math.log(p / sigma) + sigma**2 / (2 * p**2) - 0.5) + (
        0.5**2 + 1.0 + 0.25**2 + 3.0**2) / (2 * p**2)
    assert net.kl() == pytest.approx(kl, rel=1e-5)
    assert net.fit(win, lose, steps=1) == pytest.approx(nll + kl, rel=1e-5)


def _fit_synthetic(n_pairs, rng, steps, w1=None, w2=None, seed=0):
    utility = QuadraticUtility()
    w1 = navparams.sample(rng, n_pairs) if w1 is None else w1
    w2 = navparams.sample(rng, n_pairs) if w2 is None else w2
    win, lose = comparisons(utility, w1, w2, rng, temperature=0.5)
    net = UtilityNet(seed=seed, lr=1e-2)
    net.fit(win, lose, steps)
    return net, utility, win, lose


def test_fitted_mean_ranks_held_out_points_like_the_truth():
    rng = np.random.default_rng(0)
    net, utility, _, _ = _fit_synthetic(200, rng, steps=2000)
    held_out = navparams.sample(rng, 500)
    mu, _ = net.mean_std(held_out, 50, rng=1)
    assert stats.spearmanr(mu, utility(held_out)).statistic >= 0.9


def test_sigma_is_smaller_at_the_data_than_far_from_it(sub_box):
    """Data only in the lower corner box of normalised w; 'far' is the opposite corner."""
    rng = np.random.default_rng(1)
    net, _, win, lose = _fit_synthetic(
        200, rng, steps=2000, w1=sub_box(rng, 200, -1, 0), w2=sub_box(rng, 200, -1, 0))
    _, sigma_data = net.mean_std(np.concatenate([win, lose]), 50, rng=2)
    _, sigma_far = net.mean_std(sub_box(rng, 400, 0.5, 1), 50, rng=2)
    assert np.median(sigma_far) > 1.3 * np.median(sigma_data)
    assert np.mean(sigma_far > np.median(sigma_data)) > 0.9


def test_mean_std_shapes_determinism_and_shared_samples(monkeypatch):
    net = UtilityNet(init_sigma=0.3, seed=4)
    W = navparams.sample(np.random.default_rng(0), 37)
    mu, sigma = net.mean_std(W, 20, rng=7)
    assert mu.shape == sigma.shape == (37,) and mu.dtype == np.float64
    assert np.all(sigma > 0)
    mu2, sigma2 = net.mean_std(W, 20, rng=7)
    assert np.array_equal(mu, mu2) and np.array_equal(sigma, sigma2)
    assert not np.array_equal(mu, net.mean_std(W, 20, rng=8)[0])
    # The same S functions everywhere: a subset, or smaller row blocks, change nothing.
    np.testing.assert_allclose(net.mean_std(W[:5], 20, rng=7)[0], mu[:5], rtol=1e-6)
    monkeypatch.setattr(model_module, "_MEAN_STD_ROWS", 4)
    np.testing.assert_allclose(net.mean_std(W, 20, rng=7)[1], sigma, rtol=1e-6)
    f = net.sample_functions(W, 20, rng=7)
    assert f.shape == (20, 37)
    np.testing.assert_allclose(f.std(axis=0), sigma, rtol=1e-6)


def test_fit_warm_starts_from_the_current_posterior_and_adam_state():
    rng = np.random.default_rng(3)
    win, lose = comparisons(QuadraticUtility(), navparams.sample(rng, 20),
                            navparams.sample(rng, 20), rng)
    net = UtilityNet(seed=1, lr=1e-2)
    net.fit(win, lose, 300)
    before = net.params.copy()
    net.fit(win, lose, 1)
    assert net.adam.t == 301 and net.steps == 301
    # One Adam step moves each parameter by at most ~lr; a restart would re-draw them.
    assert np.max(np.abs(net.params - before)) < 3 * 1e-2


def test_state_round_trip_continues_identically():
    rng = np.random.default_rng(4)
    win, lose = comparisons(QuadraticUtility(), navparams.sample(rng, 15),
                            navparams.sample(rng, 15), rng)
    net = UtilityNet(seed=2)
    net.fit(win, lose, 50)
    buffer = io.BytesIO()
    torch.save(net.state_dict(), buffer)
    buffer.seek(0)
    twin = UtilityNet(seed=99)
    twin.load_state_dict(torch.load(buffer, weights_only=False))
    assert net.fit(win, lose, 40) == twin.fit(win, lose, 40)
    assert np.array_equal(net.params, twin.params)
    W = navparams.sample(rng, 5)
    assert np.array_equal(net.mean_std(W, 10)[0], twin.mean_std(W, 10)[0])
    with pytest.raises(errors.StateError, match="hidden"):
        UtilityNet((8,)).load_state_dict(net.state_dict())


@pytest.mark.parametrize(
    "W, message",
    [
        (np.zeros((3, 6)), "shape"),
        (np.full((7,), 0.5), "shape"),
        (np.array([[np.nan, 1, -0.5, 0.8, 1, 0.8, 2.0]]), "NaN"),
        (np.array([[-0.5, 1, -0.5, 5.0, 1, 0.8, 2.0]]), "w_maxV"),
        ("not numbers", "not an array"),
    ],
)
def test_bad_parameters_raise_a_clear_error(W, message):
    net = UtilityNet(seed=0)
    with pytest.raises(errors.InvalidParameterError, match=message):
        net.mean_std(W, 5)
    with pytest.raises(ValueError):  # also a ValueError for plain callers
        net.mean_std(W, 5)


def test_bad_preferences_raise_a_clear_error():
    net = UtilityNet(seed=0)
    w = navparams.sample(np.random.default_rng(0), 4)
    with pytest.raises(errors.InvalidPreferenceError, match="row by row"):
        net.fit(w, w[:3], 1)
    with pytest.raises(errors.InvalidPreferenceError, match="itself"):
        net.fit(w, w[[1, 1, 2, 3]], 1)
    with pytest.raises(errors.NotReadyError):
        net.fit(w[:0], w[:0], 1)
    with pytest.raises(errors.InvalidParameterError, match="w_lose"):
        net.fit(w, w * np.nan, 1)
