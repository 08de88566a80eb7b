"""The Bayesian layer: closed-form KL, hand-written gradients, pairwise reparameterisation."""
import numpy as np
import pytest
import torch
import torch.nn.functional as F
from scipy import stats

from preference.bayes_layer import gaussian_kl, inverse_softplus, softplus
from preference.model import UtilityNet
from sim import params as navparams


def test_gaussian_kl_matches_torch_distributions():
    rng = np.random.default_rng(0)
    mu, sigma = rng.normal(size=50), rng.uniform(0.05, 2.0, size=50)
    q = torch.distributions.Normal(torch.tensor(mu), torch.tensor(sigma))
    p = torch.distributions.Normal(torch.zeros(50, dtype=torch.float64), torch.tensor(0.7, dtype=torch.float64))
    expected = torch.distributions.kl_divergence(q, p).sum().item()
    assert gaussian_kl(mu, sigma, 0.7) == pytest.approx(expected, rel=1e-12)
    assert gaussian_kl(np.zeros(3), np.full(3, 0.7), 0.7) == pytest.approx(0.0, abs=1e-15)


def test_inverse_softplus_round_trips():
    for y in (1e-4, 0.05, 1.0, 7.0):
        assert float(softplus(np.float64(inverse_softplus(y)))) == pytest.approx(y, rel=1e-9)


def _torch_loss(net: UtilityNet, pairs: np.ndarray, noise: np.ndarray):
    """The training loss rebuilt with torch autograd from the same noise (float64)."""
    mu = torch.tensor(net.params[0], dtype=torch.float64, requires_grad=True)
    rho = torch.tensor(net.params[1], dtype=torch.float64, requires_grad=True)
    sigma = F.softplus(rho)
    var = sigma**2
    noise = torch.tensor(noise, dtype=torch.float64)
    xa, xb = torch.tensor(pairs, dtype=torch.float64)
    n, at = xa.shape[0], 0
    for layer in net.layers[:-1]:
        i, o, off = layer.n_in, layer.n_out, layer.offset
        w_m, b_m = mu[off : off + i * o].view(i, o), mu[off + i * o : off + layer.size]
        w_v, b_v = var[off : off + i * o].view(i, o), var[off + i * o : off + layer.size]
        e = noise[at : at + 2 * n * o].view(2, n, o)
        at += 2 * n * o
        a_var, b_var, cov = xa**2 @ w_v + b_v, xb**2 @ w_v + b_v, (xa * xb) @ w_v + b_v
        l11 = a_var.sqrt()
        l21 = cov / l11
        l22 = (b_var - l21**2).clamp_min(1e-12).sqrt()
        xa, xb = (torch.relu(xa @ w_m + b_m + l11 * e[0]),
                  torch.relu(xb @ w_m + b_m + l21 * e[0] + l22 * e[1]))
    out = net.layers[-1]
    d = xb - xa
    w_m, w_v = mu[out.offset : out.offset + out.n_in], var[out.offset : out.offset + out.n_in]
    diff = d @ w_m + ((d**2) @ w_v).sqrt() * noise[at : at + n]
    p2 = net.prior_sigma**2
    kl = (np.log(net.prior_sigma) - torch.log(sigma) + (var + mu**2) / (2 * p2) - 0.5).sum()
    loss = F.softplus(diff).mean() + kl / n
    loss.backward()
    return loss.item(), mu.grad.numpy(), rho.grad.numpy()


@pytest.mark.parametrize("hidden", [(64,), (8, 6)])
def test_gradients_match_torch_autograd(hidden):
    net = UtilityNet(hidden, init_sigma=0.3, prior_sigma=0.8, seed=3)
    rng = np.random.default_rng(1)
    win, lose = navparams.sample(rng, 6), navparams.sample(rng, 6)
    pairs = net._pairs(win, lose)
    noise = rng.standard_normal(6 * (2 * sum(hidden) + 1)).astype(np.float32)
    nll = net._loss_grad(net.layers[0].prepare(pairs), noise)
    loss, g_mu, g_rho = _torch_loss(net, pairs, noise)
    assert nll + net.kl() / 6 == pytest.approx(loss, rel=1e-5)
    np.testing.assert_allclose(net._grad[0], g_mu, rtol=1e-3, atol=1e-6 * np.abs(g_mu).max())
    np.testing.assert_allclose(net._grad[1], g_rho, rtol=1e-3, atol=1e-6 * np.abs(g_rho).max())


def test_training_path_shares_one_weight_sample_within_a_pair():
    """Pairwise local reparameterisation == explicit shared weights, not independent ones.

    The two sides are close, so under one shared weight sample their difference has a
    small spread; sampling each side independently would make it far wider.
    """
    net = UtilityNet((16,), init_sigma=0.4, seed=0)
    rng = np.random.default_rng(2)
    w_a = navparams.sample(rng, 1)
    w_b = navparams.denormalize(np.clip(navparams.normalize(w_a) + 0.15, -1, 1))
    n = 4000
    lrt = net.pair_differences(np.repeat(w_a, n, 0), np.repeat(w_b, n, 0), rng=5)
    f = net.sample_functions(np.concatenate([w_a, w_b]), n, rng=6)
    explicit = f[:, 1] - f[:, 0]
    independent = f[:, 1] - np.roll(f[:, 0], 1)
    assert stats.ks_2samp(lrt, explicit).pvalue > 1e-3
    assert np.std(lrt) == pytest.approx(np.std(explicit), rel=0.1)
    assert np.std(independent) > 2 * np.std(explicit)
