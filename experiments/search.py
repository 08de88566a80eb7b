"""Query strategies the oracle experiment compares, behind one small interface.

Every strategy proposes ``n_query`` pairs per iteration, is told the judgements, updates
itself in :meth:`advance` (the compute the experiment times) and names its current best
parameters (:meth:`top`). All w in and out are ``(7,)`` / ``(n, 7)`` arrays in physical units.

- :class:`Algorithm2`: :class:`preference.PreferenceOptimizer` (SPEC §7) as it is.
- :class:`RandomSearch`: each iteration ``n_query`` pairs of fresh uniform w; the winner is
  picked by a plain (non-Bayesian) Bradley-Terry maximum-likelihood fit
  (:func:`fit_bradley_terry`). Every random w takes part in exactly one comparison, so a BT
  model with one free utility per point is not identifiable (every winner would tie); the
  fit is therefore a BT model whose utility is linear in the features ``[z, z^2]`` of the
  normalised w ``z`` (14 coefficients) with a small L2 penalty, and the pick is the queried w
  with the highest fitted utility.
- :class:`PairwiseGPSearch` (needs the ``bench`` extra, BoTorch): a PairwiseGP (Laplace
  approximation, probit likelihood) fitted on all comparisons, queries by the analytic
  expected utility of the best option (EUBO). The EUBO is maximised over a discrete set
  like Algorithm 2's: first side among the ``n_top`` data points with the highest posterior
  mean, second side among ``n_candidates`` fresh uniform w (200 by default, not Algorithm 2's
  3,500: BoTorch's batched EUBO costs about 1 ms per pair on this 2-core machine, so
  10 x 200 pairs is already ~2-3 s); the ``n_query`` best pairs with distinct second sides
  are the next queries. The best w is the data point with the highest
  posterior mean.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import minimize
from scipy.special import expit, log_expit

from sim import params as navparams

from preference.optimizer import PreferenceConfig, PreferenceOptimizer
from preference.validation import check_params


def bt_features(W) -> np.ndarray:
    """``[z, z^2]`` of the normalised w: ``(n, 14)`` (the random-search BT model's features)."""
    z = navparams.normalize(check_params(W, what="W"))
    return np.concatenate([z, z * z], axis=1)


def fit_bradley_terry(w_win, w_lose, l2: float = 0.1) -> np.ndarray:
    """Maximum-likelihood Bradley-Terry coefficients ``theta`` of ``u(w) = bt_features(w) @ theta``.

    Minimises ``sum log(1 + exp(u(w_lose) - u(w_win))) + l2 / 2 * |theta|^2`` (L-BFGS, exact
    gradient). The penalty keeps the estimate finite on separable (noiseless) data.
    """
    if not l2 > 0:
        raise ValueError(f"l2 must be > 0, got {l2!r}")
    d = bt_features(w_win) - bt_features(w_lose)

    def loss(theta):
        m = d @ theta
        value = -log_expit(m).sum() + 0.5 * l2 * theta @ theta
        grad = -(d.T @ expit(-m)) + l2 * theta
        return value, grad

    res = minimize(loss, np.zeros(d.shape[1]), jac=True, method="L-BFGS-B")
    return res.x


class Algorithm2:
    """Algorithm 2 (:class:`PreferenceOptimizer`) behind the strategy interface."""

    name = "alg2"

    def __init__(self, config: PreferenceConfig, seed: int = 0):
        self.optimizer = PreferenceOptimizer(config, seed=seed)

    def propose(self) -> np.ndarray:
        return np.stack([np.stack(p) for p in self.optimizer.propose()])

    def record(self, w_win, w_lose) -> None:
        for a, b in zip(w_win, w_lose):
            self.optimizer.record(a, b)

    def advance(self) -> None:
        self.optimizer.advance()

    def top(self, k: int) -> np.ndarray:
        return self.optimizer.top(k)

    def candidates(self) -> tuple[np.ndarray, np.ndarray]:
        """What :meth:`top` ranks: D_params without the latest W_new, and their mu."""
        return self.optimizer.collected_params, self.optimizer.collected_mu


class RandomSearch:
    """Random pairs of uniform w; the best is the BT maximum-likelihood winner among them."""

    name = "random"

    def __init__(self, n_query: int, seed: int = 0, l2: float = 0.1):
        self.n_query = int(n_query)
        self.l2 = float(l2)
        self._rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5EA5C4]))
        self._next = navparams.sample(self._rng, (self.n_query, 2))
        self._win: list[np.ndarray] = []
        self._lose: list[np.ndarray] = []
        self._points = np.empty((0, navparams.DIM))
        self._utility = np.empty(0)

    def propose(self) -> np.ndarray:
        return self._next.copy()

    def record(self, w_win, w_lose) -> None:
        self._win.extend(check_params(w_win, what="w_win"))
        self._lose.extend(check_params(w_lose, what="w_lose"))

    def advance(self) -> None:
        win, lose = np.stack(self._win), np.stack(self._lose)
        theta = fit_bradley_terry(win, lose, self.l2)
        self._points = np.unique(np.concatenate([win, lose]), axis=0)
        self._utility = bt_features(self._points) @ theta
        self._next = navparams.sample(self._rng, (self.n_query, 2))

    def top(self, k: int) -> np.ndarray:
        order = np.argsort(-self._utility, kind="stable")[:k]
        return self._points[order].copy()


def botorch_available() -> bool:
    """Whether the ``bench`` extra (BoTorch) can be imported."""
    try:
        import botorch  # noqa: F401
        from botorch.acquisition.preference import AnalyticExpectedUtilityOfBestOption  # noqa: F401
        from botorch.models.pairwise_gp import PairwiseGP  # noqa: F401
    except ImportError:
        return False
    return True


class PairwiseGPSearch:
    """BoTorch PairwiseGP + analytic EUBO over a discrete candidate set (see module doc)."""

    name = "pairwisegp"

    def __init__(self, n_query: int, n_top: int = 10, n_candidates: int = 200, seed: int = 0):
        import torch  # noqa: F401 - fail early when the extra is missing
        from botorch.models.pairwise_gp import PairwiseGP  # noqa: F401

        self.n_query, self.n_top = int(n_query), int(n_top)
        self.n_candidates = max(int(n_candidates), self.n_query)
        self._rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x6B0707]))
        self._torch_seed = int(self._rng.integers(2**31))
        self._next = navparams.sample(self._rng, (self.n_query, 2))
        self._win: list[np.ndarray] = []
        self._lose: list[np.ndarray] = []
        self._points = np.empty((0, navparams.DIM))
        self._mean = np.empty(0)

    @staticmethod
    def _unit(W) -> np.ndarray:
        return (navparams.normalize(W) + 1.0) / 2.0

    def propose(self) -> np.ndarray:
        return self._next.copy()

    def record(self, w_win, w_lose) -> None:
        self._win.extend(check_params(w_win, what="w_win"))
        self._lose.extend(check_params(w_lose, what="w_lose"))

    def advance(self) -> None:
        import torch
        from botorch.acquisition.preference import AnalyticExpectedUtilityOfBestOption
        from botorch.fit import fit_gpytorch_mll
        from botorch.models.pairwise_gp import PairwiseGP, PairwiseLaplaceMarginalLogLikelihood

        torch.manual_seed(self._torch_seed + len(self._win))
        win, lose = np.stack(self._win), np.stack(self._lose)
        points, inverse = np.unique(np.concatenate([win, lose]), axis=0, return_inverse=True)
        inverse = inverse.reshape(-1)
        n = len(win)
        comps = torch.as_tensor(np.stack([inverse[:n], inverse[n:]], axis=1), dtype=torch.long)
        X = torch.as_tensor(self._unit(points), dtype=torch.float64)
        model = PairwiseGP(X, comps)
        mll = PairwiseLaplaceMarginalLogLikelihood(model.likelihood, model)
        fit_gpytorch_mll(mll)
        model.eval()
        with torch.no_grad():
            mean = model.posterior(X).mean.reshape(-1).numpy()
        self._points, self._mean = points, mean
        # Next queries: EUBO over (top-mean data point, fresh uniform candidate) pairs.
        first = np.argsort(-mean, kind="stable")[: self.n_top]
        cand = navparams.sample(self._rng, self.n_candidates)
        a = np.repeat(first, len(cand))
        b = np.tile(np.arange(len(cand)), len(first))
        pairs = torch.stack([X[a], torch.as_tensor(self._unit(cand), dtype=torch.float64)[b]], dim=1)
        eubo = AnalyticExpectedUtilityOfBestOption(pref_model=model)
        with torch.no_grad():
            score = torch.cat([eubo(chunk) for chunk in torch.split(pairs, 1000)]).numpy()
        chosen, used = [], set()
        for i in np.argsort(-score, kind="stable"):
            if int(b[i]) in used:
                continue
            used.add(int(b[i]))
            chosen.append((points[a[i]], cand[b[i]]))
            if len(chosen) == self.n_query:
                break
        self._next = np.array([np.stack(p) for p in chosen])

    def top(self, k: int) -> np.ndarray:
        order = np.argsort(-self._mean, kind="stable")[:k]
        return self._points[order].copy()


METHODS = ("alg2", "random", "pairwisegp")
"""Strategy names the experiment and ``prefnav oracle --methods`` accept."""


def make_method(name: str, config: PreferenceConfig, seed: int, *, random_l2: float = 0.1,
                gp_candidates: int = 200):
    """A fresh strategy by name, with Algorithm 2's query budget per iteration."""
    if name == "alg2":
        return Algorithm2(config, seed=seed)
    if name == "random":
        return RandomSearch(config.n_query, seed=seed, l2=random_l2)
    if name == "pairwisegp":
        return PairwiseGPSearch(config.n_query, n_top=config.n_top, n_candidates=gp_candidates,
                                seed=seed)
    raise ValueError(f"unknown method {name!r}; choose from {', '.join(METHODS)}")
