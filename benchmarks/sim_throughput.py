"""Simulator throughput: full ``NavEnv.step`` calls with random actions, in agent-steps per second.

A full step is everything training pays for: commands to velocities, obstacle and agent TTC,
dynamics, collision resolution, waypoints, rewards, the 18-bin scan with other agents, noise
and the observation (and the auto-reset at the truncation step, T = 500).

For each layout (``cafe``, ``maze`` seed 0) and E in {1, 16, 64} environments of N = 10 agents:
a warm-up, then ``--repeats`` timed runs of a fixed number of steps; the median is reported
(``agent_steps_per_s`` by wall clock; ``cpu_agent_steps_per_s`` per second of this process's
CPU time, the steadier figure when others share the machine; the 1-minute load average says
how shared it was).
Prints one JSON object per configuration per line and writes the same lines to
``benchmarks/results/sim_throughput.jsonl``.

    .venv/bin/python benchmarks/sim_throughput.py [--repeats 5] [--envs 1 16 64]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from sim.bank import World
from sim.env import NavEnv

RESULTS = Path(__file__).parent / "results" / "sim_throughput.jsonl"
LAYOUTS = (("cafe", 0), ("maze", 0))
#: agent-steps timed per repeat (about 0.3-1 s each on a 2-core machine)
AGENT_STEPS_PER_REPEAT = 20_000


def measure(world: World, layout: str, seed: int, n_envs: int, n_agents: int, repeats: int) -> dict:
    env = NavEnv(world, n_envs=n_envs, n_agents=n_agents, max_steps=500, seed=0)
    env.reset()
    steps = max(20, AGENT_STEPS_PER_REPEAT // (n_envs * n_agents))
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1.0, 1.0, (steps, n_envs, n_agents, 2))
    for a in actions[: min(steps, 20)]:  # warm-up: caches, first allocations
        env.step(a)
    rates, cpu_rates = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        for a in actions:
            env.step(a)
        rates.append(steps * n_envs * n_agents / (time.perf_counter() - t0))
        cpu_rates.append(steps * n_envs * n_agents / max(time.process_time() - c0, 1e-9))
    return {
        "benchmark": "sim_throughput",
        "layout": layout,
        "layout_seed": seed,
        "n_envs": n_envs,
        "n_agents": n_agents,
        "steps_per_repeat": steps,
        "repeats": repeats,
        "agent_steps_per_s": round(statistics.median(rates)),
        "min_agent_steps_per_s": round(min(rates)),
        "max_agent_steps_per_s": round(max(rates)),
        # Per second of this process's CPU time: steadier than wall time on a shared machine.
        "cpu_agent_steps_per_s": round(statistics.median(cpu_rates)),
        "load_avg_1min": round(os.getloadavg()[0], 2),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--envs", type=int, nargs="+", default=[1, 16, 64])
    ap.add_argument("--agents", type=int, default=10)
    ap.add_argument("--layouts", nargs="+", default=[name for name, _ in LAYOUTS])
    ap.add_argument("--out", type=Path, default=RESULTS, help="JSON-lines file to (over)write")
    args = ap.parse_args()
    lines = []
    for name, seed in LAYOUTS:
        if name not in args.layouts:
            continue
        world = World.named(name, seed)
        for n_envs in args.envs:
            line = json.dumps(measure(world, name, seed, n_envs, args.agents, args.repeats))
            print(line, flush=True)
            lines.append(line)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("".join(line + "\n" for line in lines))


if __name__ == "__main__":
    main()
