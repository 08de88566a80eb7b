"""Soft actor-critic losses and the update step for the recurrent actor and twin critics.

Losses are plain functions of tensors so they can be tested on their own.
"""
from __future__ import annotations

import copy

import torch
from torch import nn

from policies.config import TrainConfig
from policies.networks import Actor, Critic, StateCritic
from sim import privileged


def critic_target(r, q1_next, q2_next, logp_next, alpha, gamma):
    """Soft Bellman target ``r + gamma (min Q' - alpha log pi')``; no terminal states (time-outs only)."""
    return r + gamma * (torch.min(q1_next, q2_next) - alpha * logp_next)


def actor_loss(q1_pi, q2_pi, logp, alpha):
    return (alpha * logp - torch.min(q1_pi, q2_pi)).mean()


def alpha_loss(log_alpha, logp, target_entropy):
    return -(log_alpha * (logp.detach() + target_entropy)).mean()


class SAC:
    """Networks, target copies, optimisers and the update on replayed sequences."""

    def __init__(self, cfg: TrainConfig, device: str | torch.device = "cpu"):
        self.cfg = cfg
        self.device = torch.device(device)
        self.actor = Actor(cfg.net)
        if cfg.privileged_critic:
            self.q1, self.q2 = StateCritic(cfg.net, privileged.DIM), StateCritic(cfg.net, privileged.DIM)
        else:
            self.q1, self.q2 = Critic(cfg.net), Critic(cfg.net)
        self.q1_t, self.q2_t = copy.deepcopy(self.q1), copy.deepcopy(self.q2)
        for p in list(self.q1_t.parameters()) + list(self.q2_t.parameters()):
            p.requires_grad_(False)
        # A slow average of the actor's weights: the acting policy swings from one update to the
        # next (all agents adapt to each other at once); its average is the steadier driver.
        self.actor_avg = copy.deepcopy(self.actor)
        for p in self.actor_avg.parameters():
            p.requires_grad_(False)
        for net in (self.actor, self.actor_avg, self.q1, self.q2, self.q1_t, self.q2_t):
            net.to(self.device)
        self.log_alpha = torch.tensor(float(torch.tensor(cfg.init_alpha).log()), requires_grad=True, device=self.device)
        # The update is overhead-bound (hundreds of tiny ops): fused Adam and multi-tensor
        # averaging apply one step to every parameter at once (fused Adam: ~5 % more updates/s).
        self.opt_actor = torch.optim.Adam(self.actor.parameters(), lr=cfg.lr_actor, fused=True)
        self.opt_critic = torch.optim.Adam(list(self.q1.parameters()) + list(self.q2.parameters()), lr=cfg.lr_critic,
                                           fused=True)
        self.opt_alpha = torch.optim.Adam([self.log_alpha], lr=cfg.lr_alpha)
        self._online = list(self.q1.parameters()) + list(self.q2.parameters())
        self._target = list(self.q1_t.parameters()) + list(self.q2_t.parameters())
        self.updates = 0

    def alpha(self) -> torch.Tensor:
        """The entropy weight in use: the tuned one, floored at ``min_alpha``."""
        return self.log_alpha.exp().detach().clamp_min(self.cfg.min_alpha)

    def _zeros(self, batch: int) -> torch.Tensor:
        return torch.zeros(1, batch, self.cfg.net.gru_hidden, device=self.device)

    def update(self, obs, w, act, rew, priv=None) -> dict[str, float]:
        """One gradient step on sequences: obs/w/priv ``(B, burn+L+1, .)``, act ``(B, burn+L, 2)``, rew ``(B, burn+L)``."""
        if self.cfg.privileged_critic:
            return self._update_privileged(obs, w, act, rew, priv)
        cfg = self.cfg
        b = cfg.burn_in
        obs, w, act, rew = (torch.as_tensor(x, device=self.device) for x in (obs, w, act, rew))
        B = obs.shape[0]
        alpha = self.alpha()
        with torch.no_grad():
            # Burn-in warms the GRU state; the target critics start from their online twin's
            # state (they differ by a slow Polyak average), which saves two recurrent passes.
            h = {}
            for name, net in (("a", self.actor.trunk), ("q1", self.q1.trunk), ("q2", self.q2.trunk)):
                h[name] = net(obs[:, :b], w[:, :b], self._zeros(B))[1] if b else self._zeros(B)
            h["t1"], h["t2"] = h["q1"], h["q2"]
        o, ww, a_data, r = obs[:, b:], w[:, b:], act[:, b:], rew[:, b:].unsqueeze(-1)

        mu, log_std, _ = self.actor(o, ww, h["a"])
        with torch.no_grad():
            a_next, logp_next = Actor.sample(mu[:, 1:], log_std[:, 1:])
            t1 = self.q1_t.q(self.q1_t.features(o, ww, h["t1"])[:, 1:], a_next)
            t2 = self.q2_t.q(self.q2_t.features(o, ww, h["t2"])[:, 1:], a_next)
            y = critic_target(r, t1, t2, logp_next, alpha, cfg.gamma)
        f1 = self.q1.features(o, ww, h["q1"])[:, :-1]
        f2 = self.q2.features(o, ww, h["q2"])[:, :-1]
        q1, q2 = self.q1.q(f1, a_data), self.q2.q(f2, a_data)
        loss_q = nn.functional.mse_loss(q1, y) + nn.functional.mse_loss(q2, y)
        self.opt_critic.zero_grad(set_to_none=True)
        loss_q.backward()
        nn.utils.clip_grad_norm_(list(self.q1.parameters()) + list(self.q2.parameters()), cfg.grad_clip)
        self.opt_critic.step()

        a_pi, logp = Actor.sample(mu[:, :-1], log_std[:, :-1])
        loss_pi = actor_loss(self.q1.q(f1.detach(), a_pi), self.q2.q(f2.detach(), a_pi), logp, alpha)
        self.opt_actor.zero_grad(set_to_none=True)
        loss_pi.backward()
        nn.utils.clip_grad_norm_(self.actor.parameters(), cfg.grad_clip)
        self.opt_actor.step()

        return self._finish(loss_q, loss_pi, logp, alpha, q1)

    def _update_privileged(self, obs, w, act, rew, priv) -> dict[str, float]:
        """The asymmetric update: the actor's GRU over the observations (burn-in, then the window),
        the critics feed-forward over the privileged state of every step at once."""
        cfg = self.cfg
        b = cfg.burn_in
        obs, w, act, rew, priv = (torch.as_tensor(x, device=self.device) for x in (obs, w, act, rew, priv))
        B = obs.shape[0]
        alpha = self.alpha()
        with torch.no_grad():
            h = self.actor.trunk(obs[:, :b], w[:, :b], self._zeros(B))[1] if b else self._zeros(B)
        o, ww, s, a_data, r = obs[:, b:], w[:, b:], priv[:, b:], act[:, b:], rew[:, b:].unsqueeze(-1)
        mu, log_std, _ = self.actor(o, ww, h)
        with torch.no_grad():
            a_next, logp_next = Actor.sample(mu[:, 1:], log_std[:, 1:])
            s1, w1 = s[:, 1:], ww[:, 1:]
            y = critic_target(r, self.q1_t(s1, w1, a_next), self.q2_t(s1, w1, a_next), logp_next, alpha, cfg.gamma)
        s0, w0 = s[:, :-1], ww[:, :-1]
        q1, q2 = self.q1(s0, w0, a_data), self.q2(s0, w0, a_data)
        loss_q = nn.functional.mse_loss(q1, y) + nn.functional.mse_loss(q2, y)
        self.opt_critic.zero_grad(set_to_none=True)
        loss_q.backward()
        nn.utils.clip_grad_norm_(self._online, cfg.grad_clip)
        self.opt_critic.step()

        a_pi, logp = Actor.sample(mu[:, :-1], log_std[:, :-1])
        for p in self._online:  # the actor's loss flows through the critics; their weights stay
            p.requires_grad_(False)
        loss_pi = actor_loss(self.q1(s0, w0, a_pi), self.q2(s0, w0, a_pi), logp, alpha)
        self.opt_actor.zero_grad(set_to_none=True)
        loss_pi.backward()
        for p in self._online:
            p.requires_grad_(True)
        nn.utils.clip_grad_norm_(self.actor.parameters(), cfg.grad_clip)
        self.opt_actor.step()
        return self._finish(loss_q, loss_pi, logp, alpha, q1)

    def _finish(self, loss_q, loss_pi, logp, alpha, q1) -> dict[str, float]:
        """The entropy weight's step, the target and averaged-actor updates, and the losses."""
        cfg = self.cfg
        loss_a = alpha_loss(self.log_alpha, logp, cfg.target_entropy)
        self.opt_alpha.zero_grad(set_to_none=True)
        loss_a.backward()
        self.opt_alpha.step()

        with torch.no_grad():
            torch._foreach_mul_(self._target, 1.0 - cfg.tau)
            torch._foreach_add_(self._target, self._online, alpha=cfg.tau)
            if cfg.actor_average:
                torch._foreach_lerp_(list(self.actor_avg.parameters()), list(self.actor.parameters()),
                                     1.0 - cfg.actor_average)
        self.updates += 1
        return {"loss_q": float(loss_q.detach()), "loss_pi": float(loss_pi.detach()), "alpha": float(alpha),
                "q": float(q1.detach().mean()), "entropy": float(-logp.detach().mean())}

    def state_dict(self) -> dict:
        return {
            "actor": self.actor.state_dict(), "actor_avg": self.actor_avg.state_dict(), "q1": self.q1.state_dict(), "q2": self.q2.state_dict(),
            "q1_t": self.q1_t.state_dict(), "q2_t": self.q2_t.state_dict(), "log_alpha": self.log_alpha.detach(),
            "opt_actor": self.opt_actor.state_dict(), "opt_critic": self.opt_critic.state_dict(),
            "opt_alpha": self.opt_alpha.state_dict(), "updates": self.updates,
        }

    def load_state_dict(self, d: dict) -> None:
        for k in ("actor", "q1", "q2", "q1_t", "q2_t"):
            getattr(self, k).load_state_dict(d[k])
        self.actor_avg.load_state_dict(d.get("actor_avg", d["actor"]))
        with torch.no_grad():
            self.log_alpha.copy_(d["log_alpha"])
        self.opt_actor.load_state_dict(d["opt_actor"])
        self.opt_critic.load_state_dict(d["opt_critic"])
        self.opt_alpha.load_state_dict(d["opt_alpha"])
        for opt in (self.opt_actor, self.opt_critic):
            for group in opt.param_groups:  # a state saved before fused Adam would switch it off
                group.update(fused=True, foreach=None)
        self.updates = int(d["updates"])
