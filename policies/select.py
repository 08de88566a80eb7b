"""Checkpoint selection on held-out validation layouts.

Training is not monotone (the return of a multi-agent SAC run can fall as all agents grow
bolder together), so the shipped checkpoint is the best of the run's snapshots by its score
on validation layouts: procedural maze and room seeds 90001-90004. The training pool uses seeds
``1000 * cfg.seed + i`` (outside that range for every seed but 90), and the evaluation layouts
(structured, unstructured, mixed, cafe) stay untouched by the choice.
"""
from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

import numpy as np

from policies.policy import file_sha256, fixed_w_name, load_policy
from sim import params as P
from sim.bank import World
from sim.layout import make_layout
from sim.rollout import rollout
from sim.version import source_digest
from sim.trajectory import summary

VALIDATION_LAYOUTS = (("maze", 90_001), ("room", 90_002), ("maze", 90_003), ("room", 90_004))
VALIDATION_SEED = 4242


#: What a score was measured at (the ``scored_at`` of a row): the 9 Table II baselines, or a
#: fixed-w policy's own w. Rows cached before there were two kinds were all at the baselines.
AT_BASELINES = "baselines"


class SelectionError(ValueError):
    """Checkpoints whose scores do not compare (trained for different w)."""


def scored_at(controller) -> str:
    return fixed_w_name(controller) or AT_BASELINES


def validation_params(controller) -> np.ndarray:
    """The w a checkpoint is scored at: a fixed-w policy (``prefnav train --fixed``) only at its
    own, the only one it was trained for; any other at the 9 Table II baselines."""
    fixed = fixed_w_name(controller)
    return P.parse(fixed)[None] if fixed else np.stack(list(P.BASELINES.values()))


@lru_cache(maxsize=None)
def validation_world(name: str, seed: int) -> World:
    """Compiled once per process: building a layout's tables (about 1.5 s) took longer than
    scoring a checkpoint on it, and every checkpoint is scored on the same four."""
    return World.build(make_layout(name, seed))


def validation_score(policy, n_agents: int = 5, steps: int = 500) -> dict:
    """Mean score and collisions per agent on the validation layouts, at ``validation_params``."""
    W = validation_params(policy)
    scores, coll = [], []
    for name, seed in VALIDATION_LAYOUTS:
        world = validation_world(name, seed)
        for s in (summary(t) for t in rollout(world, policy, W, n_agents=n_agents, steps=steps, seed=VALIDATION_SEED)):
            scores.append(s["score"])
            coll.append(s["collisions_per_agent"])
    return {"score": float(np.mean(scores)), "collisions_per_agent": float(np.mean(coll))}


def _score(path: Path) -> dict:
    import torch

    torch.set_num_threads(1)  # one process per core

    pol = load_policy(path)
    return {"checkpoint": str(path), "updates": pol.meta.get("updates"),
            "averaged": bool(pol.meta.get("averaged")), "scored_at": scored_at(pol), **validation_score(pol)}


_ROW_FIELDS = ("sha256", "score", "collisions_per_agent")


def json_objects(text: str):
    """The JSON objects of a JSON-lines text, one per line; other lines (a torn last line, say)
    are skipped."""
    for line in text.splitlines():
        try:
            row = json.loads(line)
        except ValueError:
            continue
        if isinstance(row, dict):
            yield row


def _parse_scores(text: str, at: str, simulator: str) -> dict[str, dict]:
    """Cached rows by SHA-256, of those scored at ``at`` on ``simulator`` (a row without
    ``scored_at`` was scored at the baselines; one without ``simulator`` predates the key).
    A line that is not a complete row (say, the last one of a process killed while writing)
    is ignored, so its checkpoint is scored again."""
    return {row["sha256"]: row for row in json_objects(text)
            if all(k in row for k in _ROW_FIELDS)
            and row.get("scored_at", AT_BASELINES) == at and row.get("simulator") == simulator}


#: A checkpoint that collides more than this per agent per 500 steps on the validation layouts
#: (the mean over the layouts and ``validation_params``, so one baseline may exceed it) is not chosen,
#: whatever its score: a bold policy's score can rise while it starts to hit things. (The
#: issue's limit, 0.1 at every baseline, is checked by ``prefnav evaluate``.)
MAX_VALIDATION_COLLISIONS = 0.1


def select(paths: list[Path], progress=None, jobs: int = 1, cache: Path | None = None,
           max_collisions: float = MAX_VALIDATION_COLLISIONS) -> tuple[Path, list[dict]]:
    """Score every checkpoint (``jobs`` processes); return the best and the table.

    The best is the highest mean validation score among the checkpoints with at most
    ``max_collisions`` collisions per agent (all of them when none qualifies); each row says
    whether it was ``eligible``.

    ``cache``: a JSON-lines file of earlier scores keyed by the checkpoint's SHA-256, so a run's
    snapshots can be scored while it trains and only new ones are scored later; a row measured
    at other w than ``validation_params`` now gives, or on another simulator (``simulator``,
    :func:`sim.version.source_digest`; rows without it predate the key), is scored again.

    Raises ``SelectionError`` for checkpoints trained for different w (their scores are at
    different w), before scoring any.
    """
    from concurrent.futures import ProcessPoolExecutor
    from contextlib import nullcontext

    kinds = {}
    for p in paths:
        kinds.setdefault(scored_at(load_policy(p)), []).append(str(p))
    if len(kinds) > 1:
        raise SelectionError("the checkpoints were trained for different w ("
                             + "; ".join(f"{k}: {len(v)}, e.g. {v[0]}" for k, v in kinds.items())
                             + "); select among the snapshots of one run")
    (at,) = kinds
    if cache is not None:  # before any scoring: a score that cannot be kept would be lost
        Path(cache).parent.mkdir(parents=True, exist_ok=True)
    text = cache.read_text() if cache is not None and cache.is_file() else ""
    simulator = source_digest()
    known = _parse_scores(text, at, simulator)
    if text and not text.endswith("\n"):
        with cache.open("a") as f:  # after a torn last line, new rows start on a line of their own
            f.write("\n")
    digests = [file_sha256(p) for p in paths]
    todo = {d: p for p, d in zip(paths, digests) if d not in known}  # a file given twice is scored once
    with ProcessPoolExecutor(jobs) if jobs > 1 and len(todo) > 1 else nullcontext() as pool:
        for digest, row in zip(todo, (pool.map if pool else map)(_score, todo.values())):
            row["sha256"], row["simulator"] = digest, simulator
            known[digest] = row
            if cache is not None:
                with cache.open("a") as f:
                    f.write(json.dumps(row) + "\n")
            if progress:
                progress(row)
    rows = [{**known[d], "scored_at": at, "checkpoint": str(p)} for p, d in zip(paths, digests)]
    for r in rows:
        r["eligible"] = r["collisions_per_agent"] <= max_collisions
    best = max((r for r in rows if r["eligible"]), key=lambda r: r["score"], default=None)
    best = best or max(rows, key=lambda r: r["score"])
    return Path(best["checkpoint"]), rows
