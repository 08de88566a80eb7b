"""The utility model: a Bayesian neural network f(w) fitted to pairwise preferences.

Fig. 2 (right) of the paper: ``f`` maps a navigation parameter w to a scalar utility; the
two sides of a comparison go through the *same* network (shared weights). Architecture
(layer sizes are unspecified in the paper; ours, set by ``hidden``): normalised w (7) ->
BayesianFC(48) -> ReLU -> BayesianFC(1, no bias), 432 Gaussian weights and biases. The
output has no bias because the Bradley-Terry likelihood only sees differences
``f(w1) - f(w2)``: a constant offset is not identifiable, its posterior would stay at the
prior and add the same variance to every sigma(w), blunting UCB.

Why one hidden layer of 48 (measured on this 2-core machine, 200 synthetic comparisons,
4 seeds): held-out Spearman with the truth was 0.93-0.97 for 7-64-1, 0.95-0.97 for 7-48-1,
0.94-0.97 for 7-32-1 and 0.95 for 7-32-32-1, while the cost of a step grows with the width
(0.23 / 0.18 / 0.14 ms CPU for 64 / 48 / 32) and a second hidden layer more than doubles
it. With one hidden layer every matrix product is (B x 8) @ (8 x 48) or a matrix-vector
product, too small for OpenBLAS to start threads; with a 32 x 32 hidden product it went
multi-threaded at B = 200 and a step took 8 ms instead of 0.5 ms on the shared cores.
``hidden`` takes any widths.

Likelihood (SPEC §7): ``P(w_win > w_lose) = 1 / (1 + exp(f(w_lose) - f(w_win)))``.

Loss minimised by :meth:`UtilityNet.fit`, the negative ELBO *per datum*::

    loss = mean_i log(1 + exp(f(w_lose_i) - f(w_win_i)))  +  KL(q || prior) / n_data

with ``n_data`` the number of preferences; the expectation over q is estimated with one
weight sample per pair per step (pairwise local reparameterisation,
:mod:`preference.bayes_layer`). Multiplying by ``n_data`` gives the usual negative ELBO
``E_q[-log p(D | theta)] + KL``, so this is Bayes by backprop with the full KL weight,
spread evenly over the data (Blundell et al.'s uniform minibatch weighting with one batch).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from scipy.special import expit

from sim import params as navparams

from .adam import Adam
from .bayes_layer import BayesLinear, forward_samples, gaussian_kl, inverse_softplus, softplus
from .errors import ConfigError, InvalidPreferenceError, NotReadyError, StateError
from .validation import check_params

#: dtype of the network's parameters and activations (float32: the loop is speed-bound).
DTYPE = np.float32
_STATE_VERSION = 1
#: Rows of W per pass in :meth:`UtilityNet.mean_std`. Small blocks keep each matrix product
#: below OpenBLAS's threading threshold and in cache: 3,500 x 50 took 8.5 ms in blocks of
#: 256 rows and 420 ms in one block of 4,096 (threads spinning on the shared 2 cores).
_MEAN_STD_ROWS = 256


def bradley_terry_nll(f_win: np.ndarray, f_lose: np.ndarray) -> float:
    """Mean Bradley-Terry negative log-likelihood ``log(1 + exp(f_lose - f_win))``.

    Args:
        f_win, f_lose: ``(n,)`` utilities of the preferred and the rejected side.
    """
    return float(np.mean(softplus(np.asarray(f_lose, np.float64) - np.asarray(f_win, np.float64))))


class UtilityNet:
    """Bayesian utility network f(w) with variational posterior q(theta), trained by Adam.

    Every w in and out is in physical units, shape ``(n, 7)`` in SPEC §1 order; the network
    sees ``sim.params.normalize(w)`` in [-1, 1].

    Args:
        hidden: widths of the hidden Bayesian FC layers.
        prior_sigma: standard deviation of the zero-mean Gaussian prior on every weight/bias.
        init_sigma: posterior standard deviation at initialisation.
        lr, betas, adam_eps: Adam hyperparameters; the Adam state persists across
            :meth:`fit` calls (warm start, SPEC §7).
        seed: seeds the initial means, the training noise (a torch generator: its float32
            normal sampler is ~2.5x faster than numpy's, and a step on 100 pairs draws
            ~10k normals) and the default sampler of :meth:`mean_std`.

    Raises (all methods taking w): :class:`~preference.errors.InvalidParameterError` for a
    malformed or out-of-bounds w; settings out of range raise
    :class:`~preference.errors.ConfigError`.
    """

    def __init__(
        self,
        hidden: Sequence[int] = (48,),
        *,
        prior_sigma: float = 1.0,
        init_sigma: float = 0.05,
        lr: float = 5e-3,
        betas: tuple[float, float] = (0.9, 0.999),
        adam_eps: float = 1e-8,
        seed: int = 0,
    ):
        self.hidden = tuple(int(h) for h in hidden)
        if not self.hidden or min(self.hidden) < 1:
            raise ConfigError(f"hidden must be one or more positive widths, got {hidden!r}")
        self.prior_sigma = float(prior_sigma)
        self.init_sigma = float(init_sigma)
        sizes = (navparams.DIM, *self.hidden, 1)
        self.layers: list[BayesLinear] = []
        offset = 0
        for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:])):
            layer = BayesLinear(n_in, n_out, bias=i < len(sizes) - 2, offset=offset)
            self.layers.append(layer)
            offset += layer.size
        self.num_params = offset

        # params[0] = posterior means, params[1] = rho (sigma = softplus(rho)).
        self.params = np.zeros((2, offset), dtype=DTYPE)
        self._sigma = np.empty(offset, dtype=DTYPE)
        self._var = np.empty(offset, dtype=DTYPE)
        self._grad = np.zeros((2, offset), dtype=DTYPE)  # d loss / d (mu, rho)
        self._grad_var = np.zeros(offset, dtype=DTYPE)  # d NLL / d sigma^2, per step
        for layer in self.layers:
            layer.bind(self.params[0], self._var, self._grad[0], self._grad_var)
        self._init_params(np.random.default_rng(seed))
        self.adam = Adam(self.params.shape, lr=lr, betas=betas, eps=adam_eps, dtype=DTYPE)
        self.noise = torch.Generator().manual_seed(int(seed))
        self.sample_rng = np.random.default_rng([int(seed), 1])
        self.steps = 0

    def _init_params(self, rng: np.random.Generator) -> None:
        """He-normal means for the weights (ReLU), zero biases, sigma = init_sigma."""
        mu = self.params[0]
        for layer in self.layers:
            nw = layer.n_in * layer.n_out
            gain = 2.0 if layer is not self.layers[-1] else 1.0
            block = mu[layer.offset : layer.offset + layer.size]
            block[:nw] = rng.normal(0.0, np.sqrt(gain / layer.n_in), nw)
            block[nw:] = 0.0
        self.params[1] = inverse_softplus(self.init_sigma)

    # -- training ------------------------------------------------------------------------
    def fit(self, w_win, w_lose, steps: int) -> float:
        """Train ``steps`` full-batch Adam steps on all given preferences, warm-started.

        Continues from the current posterior and Adam state (Algorithm 2 trains
        "starting with the parameters theta_BN from the previous iteration").

        Args:
            w_win: ``(n, 7)`` preferred parameters.
            w_lose: ``(n, 7)`` rejected parameters, row i compared with ``w_win[i]``.
            steps: number of Adam steps (each uses every preference once).

        Returns:
            The last step's loss (negative ELBO per datum, see the module docstring:
            its one-sample NLL estimate plus KL / n), NaN when ``steps == 0``.
        """
        pairs = self._pairs(w_win, w_lose)
        steps = int(steps)
        if steps < 0:
            raise ConfigError(f"steps must be >= 0, got {steps}")
        n = pairs.shape[1]
        x = self.layers[0].prepare(pairs)  # the data are fixed: prepare once
        loss = float("nan")
        for step, noise in enumerate(self._noise_per_step(n * (2 * sum(self.hidden) + 1), steps)):
            nll = self._loss_grad(x, noise)
            if step == steps - 1:  # the loss of the last step, before its update
                loss = nll + self.kl() / n
            self.adam.step(self.params, self._grad)
        self.steps += steps
        return loss

    def _noise_per_step(self, per_step: int, steps: int):
        """Yield ``steps`` flat arrays of ``per_step`` standard normals from ``self.noise``.

        Drawn in chunks of ~0.5M values (one torch call per chunk, not per step); the
        values depend only on the generator state, ``per_step`` and ``steps``. (Drawing the
        next chunk in a background thread was tried: on the shared 2-core machine it made
        steps slower, not faster.)
        """
        chunk = max(1, min(steps, (1 << 19) // per_step))
        for start in range(0, steps, chunk):
            k = min(chunk, steps - start)
            buf = torch.randn(k * per_step, generator=self.noise, dtype=torch.float32).numpy()
            for j in range(k):
                yield buf[j * per_step : (j + 1) * per_step]

    def _pairs(self, w_win, w_lose) -> np.ndarray:
        """Validated, normalised preferences as ``(2, n, 7)``: [0] winners, [1] losers."""
        win = check_params(w_win, what="w_win")
        lose = check_params(w_lose, what="w_lose")
        if win.shape != lose.shape:
            raise InvalidPreferenceError(
                f"w_win and w_lose must pair up row by row: shapes {win.shape} and {lose.shape}"
            )
        if win.shape[0] == 0:
            raise NotReadyError("no preferences to fit")
        same = np.all(win == lose, axis=1)
        if np.any(same):
            raise InvalidPreferenceError(
                f"preference {int(np.argmax(same))} compares a w with itself: no information"
            )
        return np.stack([navparams.normalize(win), navparams.normalize(lose)]).astype(DTYPE)

    def _forward_pairs(self, x: tuple[np.ndarray, np.ndarray], noise: np.ndarray):
        """Sampled ``f(w_lose) - f(w_win)`` per pair, one weight sample per pair.

        Args:
            x: the first layer's :meth:`BayesLinear.prepare` of the ``(2, n, 7)``
                normalised pairs (winners ``[0]``, losers ``[1]``).
            noise: flat standard normals, ``n * (2 * sum(hidden) + 1)`` of them.

        Returns:
            ``diff: (n,)`` and the caches for the backward pass.
        """
        n = x[0].shape[0] // 2
        softplus(self.params[1], out=self._sigma)
        np.multiply(self._sigma, self._sigma, out=self._var)
        h, caches, at = None, [], 0
        for i, layer in enumerate(self.layers[:-1]):
            eps = noise[at : at + 2 * n * layer.n_out].reshape(2, n, layer.n_out)
            at += 2 * n * layer.n_out
            pre, cache = layer.pair_forward(x if i == 0 else layer.prepare(h), eps)
            caches.append((cache, pre))
            h = np.maximum(pre, 0.0)
        diff, out_cache = self.layers[-1].diff_forward(h[1] - h[0], noise[at : at + n])
        return diff, (caches, out_cache)

    def _loss_grad(self, x: tuple[np.ndarray, np.ndarray], noise: np.ndarray) -> float:
        """Fill ``self._grad`` with d loss / d (mu, rho) for one noise draw; return the NLL.

        Arguments as for :meth:`_forward_pairs`; the loss is the module docstring's.
        """
        diff, (caches, out_cache) = self._forward_pairs(x, noise)
        n = diff.shape[0]
        nll = float(np.mean(softplus(diff)))

        g_d = self.layers[-1].diff_backward(out_cache, expit(diff) / n)
        g_h = np.empty((2, *g_d.shape), dtype=g_d.dtype)  # d/dy: -g_d for winners, +g_d losers
        np.negative(g_d, out=g_h[0])
        g_h[1] = g_d
        for i in range(len(caches) - 1, -1, -1):
            cache, pre = caches[i]
            g_h *= pre > 0.0  # through the ReLU
            g_h = self.layers[i].pair_backward(cache, g_h, need_input_grad=i > 0)

        # KL / n: d/dmu = mu / p^2 / n; d/dsigma = (sigma / p^2 - 1 / sigma) / n.
        mu, sigma = self.params[0], self._sigma
        inv_p2 = 1.0 / (self.prior_sigma**2)
        g_mu, g_rho = self._grad
        g_mu += mu * (inv_p2 / n)
        # d loss / d sigma = 2 sigma dNLL/dvar + KL part; d sigma / d rho = 1 - exp(-sigma).
        np.multiply(self._grad_var, 2.0 * sigma, out=g_rho)
        g_rho += sigma * (inv_p2 / n)
        g_rho -= (1.0 / n) / sigma
        g_rho *= -np.expm1(-sigma)
        return nll

    def pair_differences(self, w_a, w_b, rng=None) -> np.ndarray:
        """One sample of ``f(w_b) - f(w_a)`` per row, through the training path.

        Each row gets its own weight sample, shared by its two sides (pairwise local
        reparameterisation); for checking that path against explicit weight samples.

        Args:
            w_a, w_b: ``(n, 7)`` parameters in physical units.
            rng: seed for the noise (a fresh torch generator), None for this net's own.
        """
        pairs = self._pairs(w_a, w_b)
        n = pairs.shape[1]
        gen = self.noise if rng is None else torch.Generator().manual_seed(int(rng))
        noise = torch.randn(n * (2 * sum(self.hidden) + 1), generator=gen).numpy()
        diff, _ = self._forward_pairs(self.layers[0].prepare(pairs), noise)
        return diff.astype(np.float64)

    def kl(self) -> float:
        """KL(q || prior) of all weights and biases, in nats."""
        sigma = softplus(self.params[1].astype(np.float64))
        return gaussian_kl(self.params[0].astype(np.float64), sigma, self.prior_sigma)

    # -- posterior over functions --------------------------------------------------------
    def sample_functions(self, W, n_forward: int, rng=None) -> np.ndarray:
        """f(W) under ``n_forward`` weight samples, each applied to every row of W.

        Args:
            W: ``(n, 7)`` parameters in physical units.
            n_forward: number of weight samples S.
            rng: a ``numpy.random.Generator``, or a seed (same seed -> same samples), or None
                to use (and advance) this network's own sampler.

        Returns:
            ``(S, n)`` float64 utilities; row s is one sampled function.
        """
        z = navparams.normalize(check_params(W, what="W")).astype(DTYPE)
        n_forward = int(n_forward)
        if n_forward < 1:
            raise ConfigError(f"n_forward must be >= 1, got {n_forward}")
        if rng is None:
            rng = self.sample_rng
        elif not isinstance(rng, np.random.Generator):
            rng = np.random.default_rng(rng)
        sigma = softplus(self.params[1])
        eps = rng.standard_normal((n_forward, self.num_params), dtype=DTYPE)
        weights = [
            layer.sample(eps[:, layer.offset : layer.offset + layer.size], sigma)
            for layer in self.layers
        ]
        out = np.empty((n_forward, z.shape[0]), dtype=np.float64)
        for start in range(0, z.shape[0], _MEAN_STD_ROWS):
            stop = start + _MEAN_STD_ROWS
            out[:, start:stop] = forward_samples(z[start:stop], self.layers, weights)[..., 0]
        return out

    def mean_std(self, W, n_forward: int = 50, rng=None) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean and standard deviation of f(w) for each row of W.

        All ``n_forward`` weight samples are evaluated on all of W in one batched pass, so
        mu and sigma describe the same S functions everywhere (SPEC §7: "computed with
        N_forward forward passes of the network"). sigma is the population standard
        deviation over the S samples.

        Args:
            W: ``(n, 7)`` parameters in physical units.
            n_forward: number of weight samples S.
            rng: see :meth:`sample_functions`.

        Returns:
            ``mu: (n,)``, ``sigma: (n,)``, float64.
        """
        f = self.sample_functions(W, n_forward, rng)
        return f.mean(axis=0), f.std(axis=0)

    # -- state ---------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """Everything needed to continue exactly: architecture, q, Adam, both RNG states.

        Plain Python and numpy only (the torch generator state as a uint8 array), so it
        can go through ``torch.save`` or pickle, and to JSON once arrays become lists.
        """
        return {
            "version": _STATE_VERSION,
            "hidden": list(self.hidden),
            "prior_sigma": self.prior_sigma,
            "init_sigma": self.init_sigma,
            "mu": self.params[0].copy(),
            "rho": self.params[1].copy(),
            "adam": self.adam.state_dict(),
            "noise_state": self.noise.get_state().numpy().copy(),
            "sample_rng": self.sample_rng.bit_generator.state,
            "steps": self.steps,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict` output into this network (same ``hidden`` widths).

        Raises:
            StateError: missing keys, another version, or other layer sizes.
        """
        try:
            if state["version"] != _STATE_VERSION:
                raise StateError(f"utility net state version {state['version']!r}, "
                                 f"this code reads {_STATE_VERSION}")
            if tuple(state["hidden"]) != self.hidden:
                raise StateError(f"state has hidden layers {tuple(state['hidden'])}, "
                                 f"this net {self.hidden}")
            mu, rho = np.asarray(state["mu"], DTYPE), np.asarray(state["rho"], DTYPE)
            if mu.shape != (self.num_params,) or rho.shape != (self.num_params,):
                raise StateError(f"state has {mu.shape} parameters, net has {self.num_params}")
            self.prior_sigma = float(state["prior_sigma"])
            self.init_sigma = float(state["init_sigma"])
            np.copyto(self.params[0], mu)  # in place: the layers hold views
            np.copyto(self.params[1], rho)
            self.adam.load_state_dict(state["adam"])
            noise_state = torch.as_tensor(np.asarray(state["noise_state"], np.uint8))
            self.noise.set_state(noise_state.clone())
            self.sample_rng.bit_generator.state = state["sample_rng"]
            self.steps = int(state["steps"])
        except KeyError as exc:
            raise StateError(f"utility net state lacks {exc}") from None
