"""Actor and critic of Fig. 2 (left): observation and w branches, concatenated, FC, GRU.

Shapes: observations ``(B, T, 26)``, w normalised ``(B, T, 7)``, GRU state ``(1, B, H)``.
The critic's action branch joins after the GRU: the recurrent state summarises what was
observed, and Q of any action at that state is one feed-forward head away, so target and
policy actions need no extra recurrent pass.
"""
from __future__ import annotations

import math

import torch
from torch import nn

from policies.config import NetConfig

OBS_DIM, W_DIM, ACT_DIM = 26, 7, 2
LOG_STD_MIN, LOG_STD_MAX = -5.0, 1.0


def scale_obs(obs: torch.Tensor) -> torch.Tensor:
    """Fixed affine map of the raw observation to roughly [-1, 1] (scan 0..3 m -> -1..1)."""
    scan = obs[..., :18] / 1.5 - 1.0
    return torch.cat([scan, obs[..., 18:]], dim=-1)


class RecurrentTrunk(nn.Module):
    """obs branch + w branch -> FC -> GRU."""

    def __init__(self, cfg: NetConfig):
        super().__init__()
        self.obs = nn.Sequential(nn.Linear(OBS_DIM, cfg.obs_hidden), nn.ReLU())
        self.w = nn.Sequential(nn.Linear(W_DIM, cfg.w_hidden), nn.ReLU())
        self.merge = nn.Sequential(nn.Linear(cfg.obs_hidden + cfg.w_hidden, cfg.merge_hidden), nn.ReLU())
        self.gru = nn.GRU(cfg.merge_hidden, cfg.gru_hidden, batch_first=True)
        self.hidden_size = cfg.gru_hidden

    def forward(self, obs, w, h0, reset=None):
        """Run over a sequence. ``reset (B, T)`` marks episode starts: the state is zeroed there.

        Returns (features ``(B, T, H)``, last state ``(1, B, H)``).
        """
        x = self.merge(torch.cat([self.obs(scale_obs(obs)), self.w(w)], dim=-1))
        if reset is None or not bool(reset.any()):
            return self.gru(x, h0)
        # Split at episode starts: never carry memory across an episode boundary.
        outs, h = [], h0
        for t in range(x.shape[1]):
            h = h * (1.0 - reset[:, t].float()).view(1, -1, 1)
            o, h = self.gru(x[:, t:t + 1], h)
            outs.append(o)
        return torch.cat(outs, dim=1), h


class Actor(nn.Module):
    """Tanh-Gaussian policy."""

    def __init__(self, cfg: NetConfig):
        super().__init__()
        self.trunk = RecurrentTrunk(cfg)
        self.head = nn.Sequential(nn.Linear(cfg.gru_hidden, cfg.head_hidden), nn.ReLU(),
                                  nn.Linear(cfg.head_hidden, 2 * ACT_DIM))

    def forward(self, obs, w, h0, reset=None):
        feat, h = self.trunk(obs, w, h0, reset)
        mu, log_std = self.head(feat).chunk(2, dim=-1)
        log_std = torch.clamp(log_std, LOG_STD_MIN, LOG_STD_MAX)
        return mu, log_std, h

    @staticmethod
    def sample(mu, log_std, generator: torch.Generator | None = None):
        """Reparameterised tanh-Gaussian sample and its log-probability ``(..., 1)``."""
        std = log_std.exp()
        noise = torch.randn_like(mu) if generator is None else torch.randn(mu.shape, generator=generator, dtype=mu.dtype)
        u = mu + std * noise
        a = torch.tanh(u)
        logp = (-0.5 * ((u - mu) / std) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1, keepdim=True)
        logp = logp - (2.0 * (math.log(2.0) - u - nn.functional.softplus(-2.0 * u))).sum(-1, keepdim=True)
        return a, logp


class Critic(nn.Module):
    """Q(o, w, a): recurrent trunk over (o, w), action branch joined after the GRU."""

    def __init__(self, cfg: NetConfig):
        super().__init__()
        self.trunk = RecurrentTrunk(cfg)
        self.action = nn.Sequential(nn.Linear(ACT_DIM, cfg.action_hidden), nn.ReLU())
        self.head = nn.Sequential(nn.Linear(cfg.gru_hidden + cfg.action_hidden, cfg.head_hidden), nn.ReLU(),
                                  nn.Linear(cfg.head_hidden, 1))

    def features(self, obs, w, h0, reset=None):
        return self.trunk(obs, w, h0, reset)[0]

    def q(self, feat, action):
        return self.head(torch.cat([feat, self.action(action)], dim=-1))


class StateCritic(nn.Module):
    """Q(s, w, a) of the asymmetric actor-critic: feed-forward over the privileged state
    (``sim.privileged``: true scan, neighbours' positions, velocities and time to collision), which
    is near-Markov, so the critic needs no memory; only training uses it, the actor never sees ``s``."""

    def __init__(self, cfg: NetConfig, state_dim: int):
        super().__init__()
        h = cfg.critic_hidden
        self.net = nn.Sequential(nn.Linear(state_dim + W_DIM + ACT_DIM, h), nn.ReLU(), nn.Linear(h, h), nn.ReLU(),
                                 nn.Linear(h, 1))

    def forward(self, state, w, action):
        return self.net(torch.cat([state, w, action], dim=-1))
