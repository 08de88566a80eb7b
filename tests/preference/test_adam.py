"""The flat-array Adam follows torch.optim.Adam step for step."""
import numpy as np
import torch

from preference.adam import Adam


def test_matches_torch_adam_on_a_quadratic():
    rng = np.random.default_rng(0)
    target = rng.normal(size=(2, 5))
    x = np.zeros((2, 5), dtype=np.float64)
    ours = Adam(x.shape, lr=0.05, betas=(0.8, 0.99), eps=1e-6, dtype=np.float64)
    ref = torch.zeros(2, 5, dtype=torch.float64, requires_grad=True)
    theirs = torch.optim.Adam([ref], lr=0.05, betas=(0.8, 0.99), eps=1e-6)
    for _ in range(60):
        ours.step(x, 2 * (x - target) * np.abs(target))
        theirs.zero_grad()
        ((ref - torch.tensor(target)) ** 2 * torch.tensor(np.abs(target))).sum().backward()
        theirs.step()
    np.testing.assert_allclose(x, ref.detach().numpy(), rtol=1e-10, atol=1e-12)
    restored = Adam(x.shape, lr=1.0, dtype=np.float64)
    restored.load_state_dict(ours.state_dict())
    y = x.copy()
    ours.step(x, x - target)
    restored.step(y, y - target)
    assert np.array_equal(x, y)
