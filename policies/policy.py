"""The shipped policy: a trained actor behind the numpy ``act`` interface every controller has.

A checkpoint is a plain dict (``torch.save``): format tag, version, network sizes, actor
weights and metadata. Loading needs none of the training state.
"""
from __future__ import annotations

import hashlib
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from policies.config import NetConfig
from policies.networks import Actor
from sim import params as P

FORMAT = "prefnav-policy"
VERSION = 1
#: ``act`` pads smaller batches to this many rows. torch's CPU kernels take another path for
#: 1-5 rows, whose float32 rounding differs (~1e-7); over 500 steps that changes whole
#: trajectories, so a w rendered alone (one environment of 5 agents) would score differently
#: from the same w rendered beside others. From 6 rows up the rows come out bit for bit the
#: same whatever the batch size and order (checked to 3,000), so padding makes every
#: trajectory independent of what else is in its rollout (tests/policies/test_policy_parts.py).
MIN_ACT_ROWS = 8
DEFAULT_CHECKPOINT = Path(__file__).parent / "checkpoints" / "adaptable.pt"


def file_sha256(path) -> str:
    """SHA-256 of a file (a checkpoint), read in blocks: what results record to name the policy
    that made them."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class PolicyLoadError(ValueError):
    """A checkpoint file is missing or not a prefnav policy."""


def fixed_w_name(controller) -> str | None:
    """What a fixed-w policy (``prefnav train --fixed``) was trained at, else None (adaptable,
    or a controller without metadata)."""
    return getattr(controller, "meta", {}).get("fixed_params")


class Policy:
    """``act(obs (..., 26), w (..., 7) physical units, hidden) -> (action (..., 2), hidden)``."""

    def __init__(self, actor: Actor, net: NetConfig, meta: dict | None = None):
        self.actor = actor.eval()
        self.net = net
        self.meta = dict(meta or {})
        self.name = self.meta.get("name", "adaptable")

    def initial_hidden(self, batch_shape: tuple[int, ...]) -> torch.Tensor:
        return torch.zeros(1, int(np.prod(batch_shape)), self.net.gru_hidden)

    @torch.no_grad()
    def act(self, obs, w, hidden=None, deterministic: bool = True):
        obs = np.asarray(obs, dtype=np.float32)
        lead = obs.shape[:-1]
        w = np.broadcast_to(np.asarray(w, dtype=np.float64), lead + (P.DIM,))
        o = torch.from_numpy(obs.reshape(-1, 1, obs.shape[-1]))
        z = torch.from_numpy(P.normalize(w).reshape(-1, 1, P.DIM).astype(np.float32))
        if hidden is None:
            hidden = self.initial_hidden(lead)
        rows = o.shape[0]
        pad = MIN_ACT_ROWS - rows
        if pad > 0:
            o = torch.cat([o, o.new_zeros((pad,) + o.shape[1:])])
            z = torch.cat([z, z.new_zeros((pad,) + z.shape[1:])])
            hidden = torch.cat([hidden, hidden.new_zeros((hidden.shape[0], pad, hidden.shape[2]))], dim=1)
        mu, log_std, hidden = self.actor(o, z, hidden)
        if pad > 0:
            mu, log_std, hidden = mu[:rows], log_std[:rows], hidden[:, :rows].contiguous()
        a = torch.tanh(mu) if deterministic else Actor.sample(mu, log_std)[0]
        return a.reshape(lead + (2,)).numpy().astype(np.float64), hidden

    def save(self, path: str | Path) -> None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        torch.save({"format": FORMAT, "version": VERSION, "net": asdict(self.net),
                    "actor": self.actor.state_dict(), "meta": self.meta}, path)


def load_policy(path: str | Path | None = None) -> Policy:
    """Load a policy checkpoint (default: the shipped ``policies/checkpoints/adaptable.pt``)."""
    path = Path(path) if path is not None else DEFAULT_CHECKPOINT
    if not path.is_file():
        raise PolicyLoadError(f"no policy checkpoint at {path}")
    try:
        d = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is a load error
        # torch's own text ("KeyError: 101", or lines of advice to load with weights_only=False,
        # unsafe for a file that is not ours) helps nobody holding a file that is no checkpoint
        raise PolicyLoadError(f"{path} is not a prefnav policy checkpoint (torch cannot read it: "
                              f"{type(exc).__name__})") from None
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise PolicyLoadError(f"{path} is not a prefnav policy checkpoint")
    if d.get("version") != VERSION:
        raise PolicyLoadError(f"{path}: policy format version {d.get('version')}, this code reads {VERSION}")
    net = NetConfig(**d["net"])
    actor = Actor(net)
    actor.load_state_dict(d["actor"])
    return Policy(actor, net, d.get("meta"))
