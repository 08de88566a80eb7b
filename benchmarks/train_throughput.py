"""Training speed of the shipped settings beside issue 3's design, measured in the same run: SAC
updates/s (and samples/s) on one core, environment steps/s of the training collector, their
estimate together; with ``--with-runs`` also updates/s of real training runs with the
environments stepped in turn or by the collector process; and the latency of one batched ``act``
for 20 agents (rendering one pair costs T of these).

Medians over repeats; one JSON object per measurement; the latest output is kept in
benchmarks/results/train_throughput.jsonl. Run it on an otherwise idle machine.
"""
from __future__ import annotations

import csv
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from policies.collector import InlineCollector, n_streams
from policies.config import TrainConfig
from policies.networks import Actor
from policies.policy import Policy
from policies.replay import SequenceReplay
from policies.sac import SAC
from policies.train import actor_weights, train, training_world
from sim import params as P
from sim import privileged
from sim.bank import World
from sim.layout import make_layout

ROOT = Path(__file__).resolve().parent.parent


def median_rate(fn, n: int, repeats: int) -> float:
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        rates.append(n / (time.perf_counter() - t0))
    return float(np.median(rates))


def training_run_rates(parallel: bool, pool: Path, minutes: float) -> list[float]:
    """updates/s of one fresh training run at the shipped sizes (a 4-layout pool), read from its
    metrics rows: each is the rate over the 5 s before an episode ended."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        out.mkdir()
        shutil.copy(pool, out / "layout_pool.pkl")
        cfg = TrainConfig(n_mazes=2, n_rooms=2, parallel_collection=parallel, keep_snapshots=False)
        train(cfg, out, minutes=minutes, progress=False)
        rows = list(csv.DictReader((out / "metrics.csv").open()))
    return [float(r["updates_per_s"]) for r in rows if float(r["updates_per_s"]) > 0]


def compare_collection(minutes: float = 1.5, repeats: int = 2) -> list[dict]:
    with tempfile.TemporaryDirectory() as tmp:
        pool = Path(tmp) / "pool.pkl"
        training_world(TrainConfig(n_mazes=2, n_rooms=2), cache=pool, progress=False)
        rates: dict[bool, list[float]] = {False: [], True: []}
        for _ in range(repeats):  # alternate, so that drift in the machine's load hits both
            for parallel in (False, True):
                rates[parallel] += training_run_rates(parallel, pool, minutes)
    inline, process = (float(np.median(rates[p])) for p in (False, True))
    return [{"benchmark": "training_updates_per_s", "collection": "in turn (parallel_collection=False)",
             "value": round(inline, 2), "windows": len(rates[False])},
            {"benchmark": "training_updates_per_s", "collection": "collector process (parallel_collection=True)",
             "value": round(process, 2), "windows": len(rates[True]), "speedup": round(process / inline, 2)}]


def issue3_config() -> TrainConfig:
    """Issue 3's design: recurrent critics over the observation, no relabelling, uniform w, 10
    agents everywhere, batch 32 (what a config saved before issue 29's levers means)."""
    d = TrainConfig().to_dict()
    for key in TrainConfig._BEFORE_LEVERS:
        d.pop(key)
    return TrainConfig.from_dict(d)


def update_rate(cfg: TrainConfig, repeats: int) -> float:
    """Median updates/s of SAC on a replay of random data at ``cfg``'s sizes (relabelling included)."""
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    sac = SAC(cfg)
    S = n_streams(cfg)
    L = cfg.burn_in + cfg.train_len
    rb = SequenceReplay(500, S, 26, 7, 2, cfg.episode_steps, priv_dim=privileged.DIM if cfg.privileged_critic else 0)
    for _ in range(200):
        rb.add(rng.uniform(0, 3, (S, 26)), rng.uniform(-1, 1, (S, 7)), rng.uniform(-1, 1, (S, 2)), rng.normal(size=S),
               rng.normal(size=S), rng.random(S) < 0.1, rng.uniform(0, 4, S), rng.normal(size=(S, privileged.DIM)))

    def one():
        b = rb.sample(rng, cfg.batch_sequences, L, cfg.relabel_share)
        sac.update(b.obs, b.w, b.act, b.rew, b.priv)

    for _ in range(3):
        one()
    return median_rate(one, 10, repeats)


def collection_rate(cfg: TrainConfig, world: World, repeats: int) -> float:
    """Median env steps/s of the training collector (policy sampling, every environment's step and,
    with the privileged critic, the privileged state)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        weights = actor_weights(Actor(cfg.net))
    col = InlineCollector(cfg, world, run_seed=0, warmup_steps=0)
    col.collect(weights, 5)
    return median_rate(lambda: col.collect(weights, 10), 2, repeats) * 10


def main(repeats: int = 5, with_runs: bool = False) -> list[dict]:
    cfg = TrainConfig()
    torch.set_num_threads(cfg.torch_threads)
    out = []
    world = World.build([make_layout("maze", 0), make_layout("room", 0)])
    rates = {}
    for name, c in (("issue 3", issue3_config()), ("shipped settings", cfg)):
        ups, sps = update_rate(c, repeats), collection_rate(c, world, repeats)
        rates[name] = ups
        samples = ups * c.batch_sequences * c.train_len
        out.append({"benchmark": "sac_updates_per_s", "design": name, "value": round(ups, 2),
                    "samples_per_s": round(samples), "batch_sequences": c.batch_sequences,
                    "privileged_critic": c.privileged_critic, "critic_hidden": c.net.critic_hidden,
                    "relabel_share": c.relabel_share, "torch_threads": c.torch_threads})
        out.append({"benchmark": "env_steps_per_s", "design": name, "value": round(sps, 2),
                    "agent_steps_per_s": round(sps * n_streams(c)), "streams": n_streams(c),
                    "small_crowds": c.small_crowds, "includes": "policy sampling + env.step (+ privileged state)"})
        # With the collector process the slower side sets the pace: updates_per_step updates per env step.
        out.append({"benchmark": "training_updates_per_s_estimate", "design": name,
                    "value": round(min(sps * c.updates_per_step, ups), 2),
                    "note": "collector process: min(env steps/s * updates_per_step, updates/s)"})
    out.append({"benchmark": "updates_per_s_ratio", "value": round(rates["shipped settings"] / rates["issue 3"], 2),
                "note": "shipped settings / issue 3, SAC updates on one core, same run"})
    if with_runs:
        out += compare_collection()
    sac = SAC(cfg)
    rng = np.random.default_rng(0)
    pol = Policy(sac.actor, cfg.net)
    o20 = rng.uniform(0, 3, (2, 10, 26))
    w20 = np.broadcast_to(P.BASELINES["mid_mid"], (2, 10, 7))
    h = pol.initial_hidden((2, 10))
    lat = [0.0]

    def act():
        t0 = time.perf_counter()
        pol.act(o20, w20, h)
        lat.append(time.perf_counter() - t0)

    median_rate(act, 200, 1)
    out.append({"benchmark": "act_latency_20_agents_ms", "value": round(float(np.median(lat[1:])) * 1000, 3)})
    load = os.getloadavg()[0]
    lines = [json.dumps({**o, "loadavg_1m": round(load, 2)}) for o in out]
    for line in lines:
        print(line)
    res = ROOT / "benchmarks" / "results" / "train_throughput.jsonl"
    res.parent.mkdir(parents=True, exist_ok=True)
    res.write_text("\n".join(lines) + "\n")
    return out


if __name__ == "__main__":
    import sys

    main(with_runs="--with-runs" in sys.argv[1:])
