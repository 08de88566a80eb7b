"""Algorithm 2 driver: queries, W_new, best(), exact resume, bad input."""
import io
import json
import pickle

import numpy as np
import pytest
import torch

from preference import PreferenceConfig, PreferenceOptimizer, errors
from preference.synthetic import QuadraticUtility, comparisons
from sim import params as navparams


def _answer(opt: PreferenceOptimizer, rng: np.random.Generator, utility=QuadraticUtility()):
    """Judge every proposed query with the synthetic utility; returns the judgements."""
    judged = []
    for w1, w2 in opt.propose():
        win, lose = comparisons(utility, w1[None], w2[None], rng, temperature=0.5)
        opt.record(win[0], lose[0])
        judged.append((win[0], lose[0]))
    return judged


def _plain(value) -> bool:
    """Only plain Python values and numpy arrays, all the way down."""
    if isinstance(value, dict):
        return all(isinstance(k, str) and _plain(v) for k, v in value.items())
    if isinstance(value, (list, tuple)):
        return all(_plain(v) for v in value)
    return value is None or isinstance(value, (bool, int, float, str, np.ndarray))


def test_iteration_zero_pairs_distinct_uniform_samples(small_config):
    opt = PreferenceOptimizer(small_config, seed=0)
    assert opt.iteration == 0 and opt.d_params.shape == (small_config.n_query, 7)
    queries = opt.propose()
    assert len(queries) == small_config.n_query
    members = {tuple(w) for w in opt.d_params}
    for w1, w2 in queries:
        assert w1.shape == w2.shape == (7,) and w1.dtype == np.float64
        assert tuple(w1) in members and tuple(w2) in members
        assert not np.array_equal(w1, w2)
    assert all(np.array_equal(a, b) for q, r in zip(queries, opt.propose()) for a, b in zip(q, r))


def test_queries_come_from_w_mean_and_w_ucb(small_config):
    opt = PreferenceOptimizer(small_config, seed=1)
    rng = np.random.default_rng(1)
    _answer(opt, rng)
    opt.advance()
    assert opt.d_params.shape == (2 * small_config.n_query, 7)
    mu, sigma = opt.mean_std(opt.d_params)
    top_mu = {tuple(w) for w in opt.d_params[np.argsort(-mu)[: small_config.n_top]]}
    top_ucb = {tuple(w) for w in opt.d_params[np.argsort(-(mu + sigma))[: small_config.n_top]]}
    for w1, w2 in opt.propose():
        assert tuple(w1) in top_mu
        assert tuple(w2) in top_ucb  # 3 distinct members: the fallback is never needed
        assert not np.array_equal(w1, w2)
    collected = small_config.n_query  # the first iteration's w; the second's W_new are not shown yet
    assert np.array_equal(opt.best(), opt.d_params[np.argmax(mu[:collected])])
    assert np.array_equal(opt.top(3)[0], opt.best())


def test_best_and_top_leave_out_the_w_new_of_the_latest_advance(small_config):
    """After advance() the fresh W_new are in D_params, but no query of theirs has been shown:
    the paper returns its w from the collected data. They are often the highest-mu members (they
    are the top UCB of many candidates), which is what this test needs to be able to fail."""
    fresh_would_win = 0
    for seed in range(6):
        opt = PreferenceOptimizer(small_config, seed=seed)
        rng = np.random.default_rng(seed)
        for it in range(1, 3):
            _answer(opt, rng)
            opt.advance()
            n = it * small_config.n_query
            assert len(opt.d_params) == n + small_config.n_query
            np.testing.assert_array_equal(opt.collected_params, opt.d_params[:n])
            mu, _ = opt.mean_std(opt.d_params)
            np.testing.assert_allclose(opt.collected_mu, mu[:n])
            assert np.array_equal(opt.best(), opt.d_params[np.argmax(mu[:n])])
            assert {tuple(w) for w in opt.top(n + 5)} == {tuple(w) for w in opt.d_params[:n]}
            fresh_would_win += int(np.argmax(mu) >= n)
    assert fresh_would_win > 0


def test_new_parameters_are_high_ucb_candidates(small_config):
    opt = PreferenceOptimizer(small_config, seed=2)
    _answer(opt, np.random.default_rng(2))
    opt.advance()
    w_new = opt.d_params[small_config.n_query :]
    mu, sigma = opt.mean_std(w_new)
    fresh_mu, fresh_sigma = opt.mean_std(navparams.sample(np.random.default_rng(9), 2000))
    # The 6 best of 200 uniform candidates sit around the top 3 % of the UCB distribution.
    assert np.min(mu + sigma) >= np.quantile(fresh_mu + fresh_sigma, 0.85)


def test_never_pairs_a_parameter_with_itself():
    """n_top = 1: W_mean and W_UCB are often the same single w, forcing the fallback."""
    config = PreferenceConfig(n_query=4, n_top=1, n_update=30, n_sample=50, n_forward=8)
    opt = PreferenceOptimizer(config, seed=3)
    rng = np.random.default_rng(3)
    for _ in range(4):
        for w1, w2 in opt.propose():
            assert not np.array_equal(w1, w2)
        _answer(opt, rng)
        opt.advance()


def test_restored_optimizer_proposes_exactly_what_the_original_would(small_config):
    rng = np.random.default_rng(4)
    opt = PreferenceOptimizer(small_config, seed=4)
    _answer(opt, rng)
    opt.advance()
    judged = _answer(opt, rng)[:3]  # mid-iteration: some judgements in, not all
    state = opt.state_dict()
    assert _plain(state)
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    restored = PreferenceOptimizer.from_state_dict(torch.load(buffer, weights_only=False))
    other = PreferenceOptimizer(seed=123)  # another config and seed: load replaces both
    other.load_state_dict(pickle.loads(pickle.dumps(state)))
    as_json = json.dumps(state, default=lambda a: a.tolist())  # arrays -> lists
    from_json = PreferenceOptimizer.from_state_dict(json.loads(as_json))
    twins = (restored, other, from_json)
    for twin in twins:
        assert twin.config == opt.config and twin.iteration == opt.iteration
    for step in range(2):
        expected = opt.propose()
        for twin in twins:
            got = twin.propose()
            assert all(np.array_equal(a, b) for q, r in zip(expected, got) for a, b in zip(q, r))
            assert np.array_equal(twin.best(), opt.best())
            assert np.array_equal(twin.d_params, opt.d_params)
            assert all(np.array_equal(a, b) for a, b in zip(twin.preferences, opt.preferences))
        for win, lose in judged:
            for o in (opt, *twins):
                o.record(win, lose)
        for o in (opt, *twins):
            o.advance()
        assert all(twin.last_loss == opt.last_loss for twin in twins)
    W = navparams.sample(rng, 8)
    assert all(np.array_equal(twin.mean_std(W)[1], opt.mean_std(W)[1]) for twin in twins)


def test_looking_at_the_posterior_does_not_change_what_comes_next(small_config):
    a, b = PreferenceOptimizer(small_config, seed=5), PreferenceOptimizer(small_config, seed=5)
    for o in (a, b):
        _answer(o, np.random.default_rng(5))
    a.mean_std(navparams.sample(np.random.default_rng(0), 30))
    a.best()
    a.top(4)
    for o in (a, b):
        o.advance()
    assert all(np.array_equal(x, y) for q, r in zip(a.propose(), b.propose()) for x, y in zip(q, r))


def test_finds_good_parameters_of_a_synthetic_utility():
    """Five short iterations on a known utility: mu's favourites are near the top of the box.

    Averaged over three seeds, so a harmless change of random stream cannot flip it.
    """
    config = PreferenceConfig(n_update=400, n_sample=500, n_forward=20)
    utility = QuadraticUtility()
    best, top = [], []
    for seed in range(3):
        opt = PreferenceOptimizer(config, seed=seed)
        rng = np.random.default_rng(seed)
        for _ in range(5):
            _answer(opt, rng, utility)
            opt.advance()
        best.append(utility(opt.best()))
        top.append(utility(opt.top(10)).mean())
    uniform = utility(navparams.sample(np.random.default_rng(7), 5000))
    assert np.mean(best) > np.quantile(uniform, 0.95)
    assert np.mean(top) > np.quantile(uniform, 0.90)


@pytest.mark.parametrize(
    "w, error, message",
    [
        (np.zeros(6), errors.InvalidParameterError, "shape"),
        (np.full((1, 7), 0.5), errors.InvalidParameterError, "shape"),
        (np.array([-0.5, np.nan, -0.5, 0.8, 1, 0.8, 2.0]), errors.InvalidParameterError, "NaN"),
        (np.array([-0.5, 9.0, -0.5, 0.8, 1, 0.8, 2.0]), errors.InvalidParameterError,
         "w_socialLimit"),
    ],
)
def test_record_rejects_bad_parameters(small_config, w, error, message):
    opt = PreferenceOptimizer(small_config)
    good = navparams.BASELINES["mid_mid"]
    with pytest.raises(error, match=message):
        opt.record(w, good)
    with pytest.raises(error, match="w_lose"):
        opt.record(good, w)
    assert opt.preferences[0].shape == (0, 7)


def test_misuse_raises_preference_errors(small_config):
    opt = PreferenceOptimizer(small_config)
    with pytest.raises(errors.NotReadyError):
        opt.advance()
    w = navparams.BASELINES["max_min"]
    with pytest.raises(errors.InvalidPreferenceError, match="same"):
        opt.record(w, w.copy())
    with pytest.raises(errors.InvalidParameterError):
        opt.mean_std(np.zeros((2, 7)))
    for bad in ({}, {"version": 99}, {**opt.state_dict(), "queries": np.zeros((2, 2, 7))}):
        with pytest.raises(errors.StateError):
            PreferenceOptimizer(small_config).load_state_dict(bad)
    # An iteration count that does not fit D_params would make best() pick from the wrong rows.
    with pytest.raises(errors.StateError, match="members of D_params at iteration 1"):
        PreferenceOptimizer(small_config).load_state_dict({**opt.state_dict(), "iteration": 1})
    assert issubclass(errors.StateError, errors.PreferenceError)


@pytest.mark.parametrize(
    "field, value",
    [("n_query", 1), ("n_top", 0), ("n_update", -1), ("n_sample", 5), ("lr", 0.0),
     ("hidden", ()), ("betas", (0.9, 1.0)), ("n_forward", 2.5)],
)
def test_config_rejects_invalid_values(field, value):
    with pytest.raises(errors.ConfigError, match=field if field != "n_sample" else "n_sample"):
        PreferenceConfig(**{field: value})


def test_config_defaults_are_the_papers():
    c = PreferenceConfig()
    assert (c.n_query, c.n_top, c.n_update, c.n_sample, c.n_forward, c.n_iterations) == (
        10, 10, 10_000, 3_500, 50, 10)
    assert PreferenceConfig.from_dict(c.to_dict()) == c
