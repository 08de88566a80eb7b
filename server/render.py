"""Rendering trajectories for queries: the shipped policy (or the scripted controller) in the study layout."""
from __future__ import annotations

import json
import logging
import threading
import zlib
from functools import lru_cache
from typing import Callable, Iterator

import numpy as np

from server import gzip_parts
from sim.bank import World
from sim.env import seed_list
from sim.rollout import rollout
from sim.trajectory import Trajectory, overlay_series

log = logging.getLogger("prefnav.render")

LAYOUT_SEED = 0  #: the study's cafe is always ``cafe`` seed 0; queries vary the env seed
#: Decimals of the poses a participant's browser gets: positions to the centimetre, headings to
#: 0.01 rad (0.6 degrees), finer than a robot's drawing shows. The overlay numbers keep
#: participant_view's 3 (the bots' features and the overlays' labels read them).
POSE_DECIMALS = 2
#: Pairs rendered in one batched rollout (2 environments each). The simulator's throughput
#: keeps rising up to about 64 environments; more would only hold more memory.
PAIRS_PER_BATCH = 32


@lru_cache(maxsize=8)
def world_for(layout: str) -> World:
    return World.named(layout, LAYOUT_SEED)


class Renderer:
    """Loads the controller once; renders both sides of a pair from one env seed."""

    def __init__(self, controller: str = "policy", policy_path=None):
        self.kind = controller
        self.policy_path = policy_path
        self._controller = None
        self._lock = threading.Lock()

    @property
    def controller(self):
        with self._lock:
            if self._controller is None:
                if self.kind == "scripted":
                    from sim.scripted import ScriptedController

                    self._controller = ScriptedController()
                else:
                    from policies import DEFAULT_CHECKPOINT, load_policy

                    path = self.policy_path or DEFAULT_CHECKPOINT
                    if self.policy_path is None and not path.is_file():
                        # A checkout without the trained policy still runs studies.
                        from sim.scripted import ScriptedController

                        log.warning("no policy checkpoint at %s: rendering with the scripted controller", path)
                        self.kind = "scripted"
                        self._controller = ScriptedController()
                    else:
                        self._controller = load_policy(path)
            return self._controller

    def render_pairs(self, layout: str, pairs, n_agents: int, steps: int, env_seeds,
                     progress: Callable[[float], None] | None = None) -> Iterator[tuple[Trajectory, Trajectory]]:
        """Both sides of every pair, in order, each pair from its own env seed, rendered in
        batches of up to :data:`PAIRS_PER_BATCH` pairs (one environment step and one policy
        call for the whole batch: about 4x faster than pair by pair for an iteration's 10).
        Pairs come out batch by batch, so a caller that encodes them as they come holds one
        batch's arrays at a time. ``progress`` gets the fraction done, about every 5%."""
        pairs, env_seeds = list(pairs), list(env_seeds)
        env_seeds = seed_list(env_seeds) if env_seeds else []
        if len(pairs) != len(env_seeds):
            raise ValueError(f"{len(pairs)} pairs but {len(env_seeds)} env seeds")
        return self._batches(layout, pairs, n_agents, steps, env_seeds, progress)

    def _batches(self, layout, pairs, n_agents, steps, env_seeds, progress):
        total, reported = len(pairs) * steps, 0.0
        for start in range(0, len(pairs), PAIRS_PER_BATCH):
            chunk = pairs[start:start + PAIRS_PER_BATCH]

            def tick(done_steps: int, start=start, size=len(chunk)) -> None:
                nonlocal reported
                frac = (start * steps + size * done_steps) / total
                if progress is not None and (frac - reported >= 0.05 or frac >= 1.0):
                    reported = frac
                    progress(frac)

            W = np.asarray([np.asarray(w, float) for pair in chunk for w in pair])
            trajs = rollout(world_for(layout), self.controller, W, n_agents=n_agents, steps=steps,
                            seed=env_seeds[start:start + len(chunk)], progress=tick)
            yield from zip(trajs[0::2], trajs[1::2])


def participant_view(traj: Trajectory) -> dict:
    """What a participant's browser gets for one side: motion and overlay numbers, never w."""
    ov = overlay_series(traj)
    r3 = lambda a: np.round(np.asarray(a, dtype=float), 3).tolist()  # noqa: E731
    return {
        "layout": traj.layout,
        "steps": traj.steps,
        "n_agents": traj.n_agents,
        "dt": traj.dt,
        "poses": r3(traj.poses),
        "stop": (traj.stop | traj.collision).astype(int).tolist(),
        "overlay": {k: r3(v) for k, v in ov.items()},
    }


def json_bytes(obj) -> bytes:
    """``obj`` as the API's JSON answers encode it (Starlette's ``JSONResponse.render``)."""
    return json.dumps(obj, ensure_ascii=False, allow_nan=False, indent=None, separators=(",", ":")).encode("utf-8")


def side_json(data: bytes) -> bytes:
    """One side of a pair as ``GET /api/me/next`` sends it, from the trajectory's stored file,
    without its ``trajectory_id`` (not known before the row is stored): the worker stores it at
    render, the server builds it for a pair rendered before migration 0008, the same bytes."""
    view = participant_view(Trajectory.from_bytes(data))
    view["poses"] = np.round(np.asarray(view["poses"], dtype=float), POSE_DECIMALS).tolist()
    return json_bytes(view)


def stored_side(data: bytes) -> bytes:
    """:func:`side_json` as ``trajectory.payload`` keeps it: after its opening brace (the
    route puts the ``trajectory_id`` there), as a gzip-ready segment (:mod:`server.gzip_parts`),
    so that ``GET /api/me/next`` sends it compressed without compressing it (the JSON is about
    twice the trajectory's own file: the scripted controller's 10 robots, 500 steps: 223 kB
    against 100 kB; 51 kB deflated at level 6, 33 ms here in the worker).

    Before migration 0009 it stored ``zlib.compress(side_json(data))``; such payloads are still
    read (:func:`side_part`), and a repeat of such a pair gets a new one built from the file."""
    return gzip_parts.stored_segment(side_json(data)[1:])


def side_part(payload: bytes | None, data: Callable[[], bytes]) -> bytes | gzip_parts.Segment:
    """A side's JSON after its opening brace: its stored segment where ``payload`` is one, else
    the bytes, inflated from 0008's zlib format or built from the trajectory's file (``data()``)
    where nothing was stored."""
    seg = gzip_parts.segment(payload)
    if seg is not None:
        return seg
    return (zlib.decompress(payload) if payload is not None else side_json(data()))[1:]


def is_stored_side(payload: bytes | None) -> bool:
    """Whether ``payload`` is a side as :func:`stored_side` stores it now (not 0008's, not None)."""
    return gzip_parts.segment(payload) is not None
