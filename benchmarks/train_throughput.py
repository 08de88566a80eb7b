"""Training speed: SAC updates/s at the shipped network size, environment steps/s of the
training environment (E x 10 agents, acting with the policy), updates/s of real training runs
with the environments stepped in turn or by the collector process (policies.collector), and the
latency of one batched ``act`` for 20 agents (rendering one pair costs T of these).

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

from policies.config import TrainConfig
from policies.networks import Actor
from policies.policy import Policy
from policies.replay import SequenceReplay
from policies.sac import SAC
from policies.train import train, training_world
from sim import params as P
from sim.bank import World
from sim.env import NavEnv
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


def main(repeats: int = 5) -> list[dict]:
    cfg = TrainConfig()
    torch.set_num_threads(cfg.torch_threads)
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    out = []
    sac = SAC(cfg)
    S = cfg.n_envs * cfg.n_agents
    L = cfg.burn_in + cfg.train_len
    rb = SequenceReplay(500, S, 26, 7, 2, cfg.episode_steps)
    for _ in range(200):
        rb.add(rng.uniform(0, 3, (S, 26)), rng.uniform(-1, 1, (S, 7)), rng.uniform(-1, 1, (S, 2)), rng.normal(size=S))
    batch = rb.sample(rng, cfg.batch_sequences, L)
    for _ in range(3):
        sac.update(*batch)
    ups = median_rate(lambda: sac.update(*batch), 10, repeats)
    out.append({"benchmark": "sac_updates_per_s", "value": round(ups, 2), "batch_sequences": cfg.batch_sequences,
                "seq_len": L, "gru_hidden": cfg.net.gru_hidden, "torch_threads": cfg.torch_threads})

    world = World.build([make_layout("maze", 0), make_layout("room", 0)])
    env = NavEnv(world, n_envs=cfg.n_envs, n_agents=cfg.n_agents, max_steps=cfg.episode_steps, seed=0,
                 layout_sampler=lambda r: int(r.integers(len(world))), params_sampler=lambda r, n: P.sample(r, n))
    obs = env.reset()
    hidden = torch.zeros(1, S, cfg.net.gru_hidden)

    def env_step():
        nonlocal obs, hidden
        with torch.no_grad():
            w = torch.from_numpy(P.normalize(env.w).reshape(S, 1, 7).astype(np.float32))
            mu, log_std, hidden = sac.actor(torch.from_numpy(obs.reshape(S, 1, 26)), w, hidden)
            a = Actor.sample(mu, log_std)[0][:, 0].numpy()
        obs = env.step(a.reshape(cfg.n_envs, cfg.n_agents, 2)).obs

    for _ in range(5):
        env_step()
    sps = median_rate(env_step, 50, repeats)
    out.append({"benchmark": "env_steps_per_s", "value": round(sps, 2), "agent_steps_per_s": round(sps * S),
                "n_envs": cfg.n_envs, "n_agents": cfg.n_agents, "includes": "policy sampling + env.step"})
    cycle = 1.0 / (1.0 / sps / cfg.updates_per_step + 1.0 / ups)
    out.append({"benchmark": "training_updates_per_s_estimate", "value": round(cycle, 2),
                "overlapped": round(min(sps * cfg.updates_per_step, ups), 2),
                "note": f"{cfg.updates_per_step} updates per env step; in turn 1/(1/(sps*ups_per_step) + 1/ups), "
                        "overlapped (collector process) min(sps*ups_per_step, ups)"})

    out += compare_collection()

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
    main()
