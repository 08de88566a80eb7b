"""Bayesian fully connected layer: Bayes by backprop (Blundell et al., 2015).

Each weight and bias has a factorised Gaussian posterior ``N(mu, sigma^2)`` with
``sigma = softplus(rho)`` (so sigma stays positive without constraints), a Gaussian prior
``N(0, prior_sigma^2)``, and the KL between the two in closed form (:func:`gaussian_kl`).

Two ways to evaluate the layer, for two jobs:

* **Training** (:meth:`BayesLinear.pair_forward`): the *pairwise local reparameterisation
  trick*. The Bradley-Terry likelihood compares f(w_win) and f(w_lose) under the *same*
  weight sample (SPEC §7, Fig. 2 right: shared weights). Local reparameterisation (Kingma
  et al., 2015) samples the pre-activations ``h = x W + b`` instead of ``W``; for one input
  ``h_j ~ N(x.mu_j + mu_bj, x^2.sigma_j^2 + sigma_bj^2)``. For a *pair* of inputs (a, b)
  under one shared weight sample, ``(h_a,j, h_b,j)`` is jointly Gaussian with covariance
  ``[[A, C], [C, B]]``, ``A = a^2.s^2 + s_b^2``, ``B = b^2.s^2 + s_b^2``,
  ``C = (a*b).s^2 + s_b^2``; we sample it through its 2x2 Cholesky factor. Because the
  weights of different layers are independent, sampling layer by layer, conditioned on the
  sampled inputs, is exactly the distribution of a shared per-pair weight sample through the
  whole network, while different pairs get independent samples (the variance reduction the
  trick is for). One sample per pair per step.
* **Posterior over functions** (:meth:`BayesLinear.sample` + :func:`forward_samples`): S
  explicit weight samples, each applied to every input, so mu(w) and sigma(w) are moments
  of S whole functions, consistent across all w.

Why numpy and hand-written gradients instead of torch autograd: Algorithm 2 runs 10,000
Adam steps per iteration and the target is under 3 s on 2 CPU cores, i.e. ~0.3 ms per step.
With tensors of ~100 x 48 values the cost is per-operation overhead, not arithmetic. For
the default 7-48-1 net on 100 pairs (this machine, one thread): torch autograd + fused
Adam took 0.80 ms CPU per step; numpy with the gradients below takes 0.20 ms. The
gradients are checked against torch autograd in ``tests/preference/test_bayes_layer.py``.

Shapes: ``B`` pairs, stacked as ``X: (2, B, n_in)`` with ``X[0]`` one side and ``X[1]``
the other; ``S`` weight samples.
"""
from __future__ import annotations

import math

import numpy as np

#: Floor for variances before a square root or division: keeps the pair Cholesky finite
#: when both inputs of a pair coincide (e.g. two all-zero ReLU vectors: then h_a == h_b).
VAR_FLOOR = 1e-12


def softplus(x: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``log(1 + exp(x))``, overflow-free.

    ``log1p(exp(x))`` is ~7x faster than ``logaddexp(0, x)`` on the net's few hundred
    rho values and exact unless exp overflows, so the slow form is only for large x.
    """
    x = np.asarray(x)
    if x.size and np.max(x) > 30.0:
        return np.logaddexp(0.0, x, out=out)
    return np.log1p(np.exp(x, out=out), out=out)


def inverse_softplus(y: float) -> float:
    """``rho`` with ``softplus(rho) == y`` (y > 0): for initialising sigma."""
    return float(y + math.log(-math.expm1(-y)))


def gaussian_kl(mu: np.ndarray, sigma: np.ndarray, prior_sigma: np.ndarray | float) -> float:
    """``sum KL(N(mu, sigma^2) || N(0, prior_sigma^2))`` over all entries, in nats.

    Per entry: ``log(prior_sigma / sigma) + (sigma^2 + mu^2) / (2 prior_sigma^2) - 1/2``.
    """
    p2 = np.square(prior_sigma)
    kl = np.log(prior_sigma) - np.log(sigma) + (sigma * sigma + mu * mu) / (2.0 * p2) - 0.5
    return float(np.sum(kl, dtype=np.float64))


class BayesLinear:
    """One Bayesian FC layer whose parameters live in a slice of the network's flat vectors.

    The network keeps all posterior means in one flat array and all variances in another
    (so Adam and the KL work on whole arrays, not per-layer lists); a layer holds *views*
    into them and into the gradient buffers it writes during :meth:`pair_backward`. Views
    stay valid because those arrays are only ever updated in place.

    Layout of a layer's slice: the ``(n_in, n_out)`` weight matrix row major, then the bias
    ``(n_out,)``, i.e. one ``(n_in + 1, n_out)`` matrix whose last row is the bias. Inputs get
    a constant 1 appended (:meth:`prepare`), so one matrix product applies weights and bias,
    and one gives both gradients.

    Args:
        n_in, n_out: input and output sizes.
        bias: whether the layer has a bias.
        offset: where this layer's parameters start in the flat vectors.
    """

    def __init__(self, n_in: int, n_out: int, *, bias: bool, offset: int):
        self.n_in, self.n_out, self.has_bias = n_in, n_out, bias
        self.rows = n_in + (1 if bias else 0)
        self.offset = offset
        self.size = self.rows * n_out

    def _view(self, flat: np.ndarray) -> np.ndarray:
        """This layer's ``(rows, n_out)`` matrix (bias last) as a view of a flat array."""
        return flat[self.offset : self.offset + self.size].reshape(self.rows, self.n_out)

    def bind(self, mu: np.ndarray, var: np.ndarray, grad_mu: np.ndarray, grad_var: np.ndarray):
        """Attach views: posterior means, variances sigma^2, and their gradient buffers."""
        self.mu_flat = mu[self.offset : self.offset + self.size]
        self.w_mu, self.w_var = self._view(mu), self._view(var)
        self.gw_mu, self.gw_var = self._view(grad_mu), self._view(grad_var)

    # -- training path: pairwise local reparameterisation --------------------------------
    def prepare(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Inputs for :meth:`pair_forward`: ``x: (2, B, n_in)`` -> ``(xs, qs)``.

        ``xs: (2B, rows)`` are both sides with a 1 appended (bias), ``qs: (3B, rows)`` the
        products whose contraction with sigma^2 gives A, B and C: ``a*a``, ``b*b``, ``a*b``
        (and 1, since a shared bias sample adds its variance to all three). The first
        layer's inputs are the data, so the network prepares them once per fit.
        """
        _, n, n_in = x.shape
        xs = np.ones((2, n, self.rows), dtype=x.dtype)
        xs[:, :, :n_in] = x
        qs = np.ones((3, n, self.rows), dtype=x.dtype)
        np.multiply(x, x, out=qs[:2, :, :n_in])
        np.multiply(x[0], x[1], out=qs[2, :, :n_in])
        return xs.reshape(2 * n, self.rows), qs.reshape(3 * n, self.rows)

    def pair_forward(self, prepared: tuple[np.ndarray, np.ndarray], eps: np.ndarray):
        """Pre-activations of both sides of B pairs under one weight sample per pair.

        Args:
            prepared: ``(xs, qs)`` from :meth:`prepare`.
            eps: ``(2, B, n_out)`` standard normal noise.

        Returns:
            ``h: (2, B, n_out)`` and the cache :meth:`pair_backward` needs.
        """
        xs, qs = prepared
        n = xs.shape[0] // 2
        h = (xs @ self.w_mu).reshape(2, n, self.n_out)
        v = (qs @ self.w_var).reshape(3, n, self.n_out)
        var_a, var_b, cov = v
        if not self.has_bias:  # with a bias, A >= its variance > 0 already
            np.maximum(var_a, VAR_FLOOR, out=var_a)
        l11 = np.sqrt(var_a, out=var_a)
        r = np.reciprocal(l11)  # 1 / L11
        k = np.multiply(cov, r, out=cov)  # L21 = C / L11
        q = np.subtract(var_b, k * k, out=var_b)  # L22^2 (Schur complement), >= 0 up to rounding
        live = q > VAR_FLOOR
        l22 = np.sqrt(np.maximum(q, VAR_FLOOR, out=q), out=q)
        e0, e1 = eps
        h[0] += l11 * e0
        h[1] += k * e0
        h[1] += l22 * e1
        return h, (prepared, e0, e1, r, k, l22, live)

    def pair_backward(self, cache: tuple, g_h: np.ndarray, need_input_grad: bool):
        """Write d loss / d (mu, sigma^2) into the bound gradient views; return d loss / d x.

        Args:
            cache: from :meth:`pair_forward`.
            g_h: ``(2, B, n_out)`` gradient of the loss w.r.t. the pre-activations.
            need_input_grad: False for the first layer (its input is data).

        Returns:
            ``(2, B, n_in)`` gradient w.r.t. the layer input ``x``, or None.
        """
        (xs, qs), e0, e1, r, k, l22, live = cache
        n = xs.shape[0] // 2
        g_a, g_b = g_h
        # h_a = m_a + L11 e0;  h_b = m_b + L21 e0 + L22 e1;  L11 = sqrt(A), L21 = C / L11,
        # L22 = sqrt(B - L21^2). Chain rule through the 2x2 Cholesky factor:
        g_v = np.empty((3, n, self.n_out), dtype=g_h.dtype)  # d/dA, d/dB, d/dC
        g_var_a, g_var_b, g_cov = g_v
        # u = 2 dL/dB = g_b e1 / L22 (0 where L22 sits on the floor: sqrt has no usable
        # derivative there); dL/dL21 = g_b e0 - 2 L21 dL/dB = g_b e0 - L21 u.
        np.multiply(g_b, e1, out=g_var_b)
        g_var_b *= live
        np.divide(g_var_b, l22, out=g_var_b)
        g_l21 = g_b * e0
        g_l21 -= k * g_var_b
        g_var_b *= 0.5
        np.multiply(g_l21, r, out=g_cov)
        np.multiply(g_a, e0, out=g_var_a)
        g_var_a -= k * g_cov
        g_var_a *= 0.5 * r

        g_h2 = g_h.reshape(2 * n, self.n_out)
        g_v2 = g_v.reshape(3 * n, self.n_out)
        np.matmul(xs.T, g_h2, out=self.gw_mu)
        np.matmul(qs.T, g_v2, out=self.gw_var)
        if not need_input_grad:
            return None
        w_mu, w_var = self.w_mu[: self.n_in], self.w_var[: self.n_in]
        g_x = (g_h2 @ w_mu.T).reshape(2, n, self.n_in)
        g_q = (g_v2 @ w_var.T).reshape(3, n, self.n_in)
        x = xs.reshape(2, n, self.rows)[:, :, : self.n_in]
        g_x += 2.0 * x * g_q[:2]
        g_x[0] += x[1] * g_q[2]
        g_x[1] += x[0] * g_q[2]
        return g_x

    def diff_forward(self, d: np.ndarray, eps: np.ndarray) -> tuple[np.ndarray, tuple]:
        """Output layer (no bias, one output), training path: the difference of the outputs.

        The Bradley-Terry loss only needs ``f(x[1]) - f(x[0]) = d W`` with ``d = y[1] - y[0]``
        (a bias would cancel), and under one shared weight sample that difference is
        exactly ``N(d.mu, d^2.sigma^2)``: one normal per pair instead of a 2x2 factor.

        Args:
            d: ``(B, n_in)`` difference of the two sides' inputs.
            eps: ``(B,)`` standard normal noise.

        Returns:
            ``(B,)`` sampled output differences, and the cache for :meth:`diff_backward`.
        """
        if self.has_bias or self.n_out != 1:
            raise ValueError("diff_forward needs a layer with one output and no bias")
        d2 = d * d
        mean = d @ self.w_mu[:, 0]
        std = np.sqrt(np.maximum(d2 @ self.w_var[:, 0], VAR_FLOOR))
        return mean + std * eps, (d, d2, eps, std)

    def diff_backward(self, cache: tuple, g_out: np.ndarray) -> np.ndarray:
        """Gradients for :meth:`diff_forward`; returns ``(B, n_in)`` d loss / d d."""
        d, d2, eps, std = cache
        g_var = g_out * eps * (0.5 / std)
        np.matmul(g_out, d, out=self.gw_mu[:, 0])
        np.matmul(g_var, d2, out=self.gw_var[:, 0])
        g_d = np.multiply.outer(g_out, self.w_mu[:, 0])
        g_sq = d * g_var[:, None]  # d loss / d (d^2), times w_var below
        g_sq *= 2.0 * self.w_var[:, 0]
        g_d += g_sq
        return g_d

    # -- posterior over functions: explicit weight samples -------------------------------
    def sample(self, eps: np.ndarray, sigma: np.ndarray) -> np.ndarray:
        """S explicit samples of this layer's ``(rows, n_out)`` matrix, ``mu + sigma * eps``.

        Args:
            eps: ``(S, size)`` standard normal noise, ``size`` = this layer's parameter count.
            sigma: the network's flat sigma array (this layer's slice is used).

        Returns:
            ``(S, rows, n_out)``; with a bias, its last row is the bias sample.
        """
        sig = sigma[self.offset : self.offset + self.size]
        return (self.mu_flat + sig * eps).reshape(eps.shape[0], self.rows, self.n_out)


def forward_samples(x: np.ndarray, layers: list[BayesLinear], weights: list[np.ndarray]):
    """Evaluate S sampled networks (ReLU between layers) on the same inputs.

    Args:
        x: ``(n, n_in)`` inputs, shared by all samples.
        layers: the network's layers (for their bias flags).
        weights: per layer ``(S, rows, n_out)`` from :meth:`BayesLinear.sample`.

    Returns:
        ``(S, n, n_out_last)`` outputs, sample s computed with ``weights[.][s]`` only.
    """
    h = x
    last = len(weights) - 1
    for i, (layer, w) in enumerate(zip(layers, weights)):
        if layer.has_bias:  # (.., n, n_in) @ (S, n_in, out) + bias row
            h = np.matmul(h, w[:, : layer.n_in])
            h += w[:, layer.n_in :]
        else:
            h = np.matmul(h, w)
        if i < last:
            np.maximum(h, 0.0, out=h)
    return h
