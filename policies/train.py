"""Algorithm 1: train one policy on randomised w (or a fixed w) with SAC and recurrent replay.

Each of the E x N agents samples its own w from p_W at every episode start; each episode runs
on a layout drawn from a pool of procedurally generated mazes and furnished rooms (never the
evaluation layouts). Collection runs in rounds, beside the updates (policies.collector). The
run checkpoints itself every few minutes and resumes from the
checkpoint (network, optimiser and counters; the replay memory is refilled, not saved).
"""
from __future__ import annotations

import csv
import json
import math
import multiprocessing
import os
import pickle
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from policies.collector import InlineCollector, ProcessCollector, n_streams
from policies.config import TrainConfig
from policies.policy import Policy
from policies.replay import SequenceReplay
from policies.sac import SAC
from sim import params as P
from sim import privileged
from sim.bank import World
from sim.layout import make_layout

POOL_VERSION = 1
METRIC_FIELDS = ["wall_s", "env_steps", "updates", "episodes", "episode_return", "waypoints", "stops",
                 "collisions", "loss_q", "loss_pi", "alpha", "entropy", "updates_per_s", "env_steps_per_s"]


def training_world(cfg: TrainConfig, cache: Path | None = None, progress: bool = True) -> World:
    """The layout pool: ``n_mazes`` mazes and ``n_rooms`` rooms, compiled once and cached."""
    key = {"version": POOL_VERSION, "mazes": cfg.n_mazes, "rooms": cfg.n_rooms, "seed": cfg.seed,
           "growth": cfg.layout_growth}
    if cache is not None and cache.is_file():
        with cache.open("rb") as f:
            stored = pickle.load(f)
        if stored.get("key") == key:
            return stored["world"]
    names = [("maze", cfg.seed * 1000 + i) for i in range(cfg.n_mazes)]
    names += [("room", cfg.seed * 1000 + i) for i in range(cfg.n_rooms)]
    layouts = [make_layout(n, s, cfg.layout_growth) for n, s in tqdm(names, desc="layouts", disable=not progress)]
    from sim.world import compile_layout

    # Compiling (distance fields, segment tables) dominates and grows with area: use both cores.
    with ProcessPoolExecutor(max_workers=min(2, os.cpu_count() or 1),
                             mp_context=multiprocessing.get_context("spawn")) as pool:  # no fork after torch
        compiled = list(tqdm(pool.map(compile_layout, layouts), total=len(layouts), desc="compiling",
                             disable=not progress))
    world = World.from_compiled(compiled)
    if cache is not None:  # whole or not at all: a run killed while writing leaves no half a pool
        partial = cache.with_name(cache.name + ".partial")
        with partial.open("wb") as f:
            pickle.dump({"key": key, "world": world}, f)
        os.replace(partial, cache)
    return world


def _learning_curve(csv_path: Path, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(csv_path.open()))
    rows = [r for r in rows if r["episode_return"] != ""]
    if not rows:
        return
    x = np.array([float(r["updates"]) for r in rows])
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for ax, key, label in zip(axes, ("episode_return", "waypoints", "stops"),
                              ("return per agent per episode", "waypoints per agent", "stops per agent")):
        ax.plot(x, [float(r[key]) for r in rows], "-o", ms=3)
        ax.set_xlabel("gradient updates")
        ax.set_title(label)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)


def actor_weights(actor: torch.nn.Module) -> dict[str, np.ndarray]:
    """The actor's weights as plain arrays (what a round hands the collector)."""
    return {k: v.detach().cpu().numpy().copy() for k, v in actor.state_dict().items()}


def train(cfg: TrainConfig, out_dir: str | Path, minutes: float, resume: bool = False,
          progress: bool = True, rounds: int | None = None, device: str = "cpu") -> Path:
    """Train for ``minutes`` of wall time (or ``rounds`` collection rounds, if given, whichever
    ends first); returns the policy checkpoint path. ``device``: where the updates run ("cuda"
    on a GPU machine); the environments and the acting actor always run on the CPU, and a run
    may resume on another device than it started on."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    state_path = out / "train_state.pt"
    torch.set_num_threads(cfg.torch_threads)
    counters = {"env_steps": 0, "updates": 0, "episodes": 0, "wall_s": 0.0}
    if resume and state_path.is_file():
        saved = torch.load(state_path, map_location="cpu", weights_only=False)
        cfg = TrainConfig.from_dict(saved["config"])
    torch.manual_seed(cfg.seed)
    sac = SAC(cfg, device)
    resumed = False
    if resume and state_path.is_file():
        sac.load_state_dict(saved["sac"])
        counters = saved["counters"]
        resumed = True
    (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2))

    run_seed = cfg.seed + 7 * counters["episodes"] + 1  # a resumed run sees fresh episodes
    warmup = cfg.warmup_steps if not resumed and counters["env_steps"] < cfg.warmup_steps else 0
    if cfg.collect_steps < 1:
        raise ValueError(f"collect_steps must be >= 1, got {cfg.collect_steps}")
    rng = np.random.default_rng(run_seed)
    S = n_streams(cfg)
    seq_len = cfg.burn_in + cfg.train_len
    replay = SequenceReplay(cfg.replay_steps, S, 26, P.DIM, 2, cfg.episode_steps,
                            priv_dim=privileged.DIM if cfg.privileged_critic else 0)
    metrics_path = out / "metrics.csv"
    new_file = not metrics_path.is_file() or not resumed
    mf = metrics_path.open("w" if new_file else "a", newline="")
    writer = csv.DictWriter(mf, fieldnames=METRIC_FIELDS)
    if new_file:
        writer.writeheader()
    last_losses: dict[str, float] = {}
    last_episode: dict[str, float] = {}
    budget = minutes * 60.0
    update_credit, owed = 0.0, 0
    rates = {"updates_per_s": 0.0, "env_steps_per_s": 0.0}
    bar = tqdm(total=int(budget), unit="s", desc="train", disable=not progress,
               bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt}s {postfix}")

    def checkpoint():
        counters["wall_s"] += time.perf_counter() - checkpoint.mark
        checkpoint.mark = time.perf_counter()
        meta = {"name": "fixed-" + cfg.fixed_params if cfg.fixed_params else "adaptable",
                "updates": counters["updates"], "env_steps": counters["env_steps"],
                "train_wall_s": round(counters["wall_s"], 1), "fixed_params": cfg.fixed_params}
        latest = Policy(sac.actor, cfg.net, meta)
        latest.save(out / "policy.pt")
        if cfg.keep_snapshots:
            (out / "snapshots").mkdir(exist_ok=True)
            stem = out / "snapshots" / f"policy_{counters['updates']:06d}"
            latest.save(stem.with_suffix(".pt"))
            if cfg.actor_average:
                Policy(sac.actor_avg, cfg.net, {**meta, "averaged": cfg.actor_average}).save(
                    stem.with_name(stem.name + "_avg.pt"))
        torch.save({"config": cfg.to_dict(), "sac": sac.state_dict(), "counters": dict(counters)}, state_path)
        mf.flush()
        _learning_curve(metrics_path, out / "learning_curve.png")

    def spend(n: int) -> None:
        nonlocal last_losses
        for _ in range(n):
            batch = replay.sample(rng, cfg.batch_sequences, seq_len, cfg.relabel_share)
            last_losses = sac.update(batch.obs, batch.w, batch.act, batch.rew, batch.priv)
            counters["updates"] += 1
            window["updates"] += 1

    # Learning starts once the replay holds whole sequences (and, in a fresh run, after the
    # random-action warm-up).
    first_update_after = warmup if warmup else seq_len + 1
    steps_this_run = 0
    rounds_done = 0
    pool_cache = out / "layout_pool.pkl"
    if cfg.parallel_collection:
        collector = ProcessCollector(cfg, pool_cache, run_seed, warmup, progress)
    else:
        collector = InlineCollector(cfg, training_world(cfg, cache=pool_cache, progress=progress), run_seed, warmup)
    start = checkpoint.mark = last_ckpt = time.perf_counter()  # building the pool is not training
    window = {"t": start, "updates": 0, "steps": 0}
    try:
        while True:
            now = time.perf_counter()
            if now - start >= budget or (rounds is not None and rounds_done >= rounds):
                break
            collector.start(actor_weights(sac.actor), cfg.collect_steps)
            spend(owed)  # what the last round earned, while this one is collected
            data = collector.finish()
            rounds_done += 1
            ends = {e["step"]: e for e in data.episode_ends}
            for k in range(len(data.rew)):
                replay.add(data.obs[k], data.w[k], data.act[k], data.rew[k], data.free[k], data.stop[k],
                           data.t_social[k], None if data.priv is None else data.priv[k])
                if k in ends:
                    e = ends[k]
                    last_episode = {key: e[key] for key in ("episode_return", "waypoints", "stops", "collisions")}
                    counters["episodes"] += e["episodes"]
                    writer.writerow({"wall_s": round(counters["wall_s"] + time.perf_counter() - checkpoint.mark, 1),
                                     "env_steps": counters["env_steps"], "updates": counters["updates"],
                                     "episodes": counters["episodes"], **last_episode,
                                     **{key: last_losses.get(key, "") for key in ("loss_q", "loss_pi", "alpha", "entropy")},
                                     **rates})
                counters["env_steps"] += 1
                steps_this_run += 1
                window["steps"] += 1
                if replay.can_sample(seq_len) and steps_this_run > first_update_after:
                    update_credit += cfg.updates_per_step
            owed = int(update_credit)
            update_credit -= owed

            now = time.perf_counter()
            if now - window["t"] >= 5.0:
                dt = now - window["t"]
                rates = {"updates_per_s": round(window["updates"] / dt, 2), "env_steps_per_s": round(window["steps"] / dt, 2)}
                window = {"t": now, "updates": 0, "steps": 0}
                bar.n = int(min(budget, now - start))
                bar.set_postfix_str(
                    f"upd/s {rates['updates_per_s']:.1f} | updates {counters['updates']} | "
                    f"ret {last_episode.get('episode_return', math.nan):.1f} | "
                    f"wp {last_episode.get('waypoints', math.nan):.1f} | stops {last_episode.get('stops', math.nan):.1f}")
                bar.refresh()
            if now - last_ckpt >= cfg.checkpoint_minutes * 60.0:
                checkpoint()
                last_ckpt = now
        spend(owed)  # what the last round earned: spent, so a stop and resume loses none
    finally:
        collector.close()
    checkpoint()
    bar.close()
    mf.close()
    return out / "policy.pt"
