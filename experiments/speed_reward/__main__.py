"""Run the speed-reward experiment (``PLAN.md``) or rewrite its report from ``results.json``."""
from __future__ import annotations

import argparse
import json
import sys
from functools import lru_cache
from pathlib import Path

import numpy as np
from tqdm import tqdm

from experiments.speed_reward.controllers import Brake, Capped
from experiments.speed_reward.report import write_report
from policies.policy import PolicyLoadError, load_policy
from sim import params as P
from sim.bank import World
from sim.env import REWARD_PARTS, NavEnv

ENVS = {"mixed": 5, "cafe": 10}  #: layout -> agents (the evaluation's and the study's)
SEEDS = (11, 12, 13)  #: env seeds no other evaluation uses
STEPS = 500
PARTS = ("min", "mid", "max")
MAX_V = np.linspace(P.LOW[P.MAX_V], P.HIGH[P.MAX_V], 8)  #: `prefnav evaluate`'s sweep grid
CAPS = (0.05, 0.1, 0.2, 0.35, 0.6, 0.9)  #: absolute speed caps (m/s); w_maxV itself is the last


@lru_cache(maxsize=None)
def world(name: str) -> World:
    """A layout compiled once per process (compiling is most of a short run's time)."""
    return World.named(name)


def sweep_w(part: str) -> np.ndarray:
    W = np.repeat(P.BASELINES[f"{part}_mid"][None], len(MAX_V), 0)
    W[:, P.MAX_V] = MAX_V
    return W


def measure(world: World, n_agents: int, W: np.ndarray, controller, seed: int, steps: int = STEPS) -> list[dict]:
    """Roll out one environment per row of ``W`` (all agents at that w, one shared env seed) and
    return per row: return, its parts and the progress per agent, and the mean speed."""
    B = len(W)
    env = NavEnv(world, n_envs=B, n_agents=n_agents, max_steps=steps + 1, seed=seed, shared_episodes=True)
    w = np.repeat(W[:, None, :], n_agents, axis=1)
    obs = env.reset(w)
    hidden = controller.initial_hidden((B, n_agents))
    sums = {k: np.zeros(B) for k in (*REWARD_PARTS, "return")}
    speed = np.zeros(B)
    for _ in range(steps):
        if isinstance(controller, Brake):
            action = controller.act_env(env, obs, w)
        else:
            action, hidden = controller.act(obs, w, hidden)
        out = env.step(action)
        obs = out.obs
        for k in REWARD_PARTS:
            sums[k] += out.parts[k].sum(axis=1)
        sums["return"] += out.reward.sum(axis=1)
        speed += np.abs(env.v).mean(axis=1)
    rows = []
    for b in range(B):
        r = {k: float(v[b] / n_agents) for k, v in sums.items()}
        r["progress"] = r["return"] - r["base"] - r["stop"] - r["social"]
        r["mean_speed"] = float(speed[b] / steps)
        rows.append(r)
    return rows


def run(out: Path, policy_path: str | None, seeds=SEEDS, steps: int = STEPS, envs=ENVS, parts=PARTS) -> list[dict]:
    policy = load_policy(policy_path)
    results = []
    jobs = [(e, part, seed) for e in envs for part in parts for seed in seeds]
    for env_name, part, seed in tqdm(jobs, desc="speed-reward rollouts", unit="rollout set"):
        layout, n = world(env_name), envs[env_name]
        W = sweep_w(part)
        base = {"env": env_name, "part": part, "seed": seed}
        for k, r in enumerate(measure(layout, n, W, policy, seed, steps)):
            results.append({**base, "controller": "policy", "w_maxV": float(MAX_V[k]), **r})
        for k, r in enumerate(measure(layout, n, W, Brake(), seed, steps)):
            results.append({**base, "controller": "brake", "w_maxV": float(MAX_V[k]), **r})
        caps = [(k, c) for k, mv in enumerate(MAX_V) for c in [*(c for c in CAPS if c < mv), mv]]
        rows = measure(layout, n, W[[k for k, _ in caps]], Capped([c for _, c in caps]), seed, steps)
        for (k, c), r in zip(caps, rows):
            results.append({**base, "controller": "scripted@cap", "cap": float(c), "w_maxV": float(MAX_V[k]), **r})
    out.mkdir(parents=True, exist_ok=True)
    doc = {"policy": policy_path or "policies/checkpoints/adaptable.pt", "seeds": list(seeds), "steps": steps,
           "envs": envs, "rows": results}
    (out / "results.json").write_text(json.dumps(doc, indent=1) + "\n")
    return results


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.speed_reward", description=__doc__)
    ap.add_argument("command", choices=("run", "report"))
    ap.add_argument("--out", type=Path, default=Path("experiments/speed_reward"))
    ap.add_argument("--policy", default=None, help="policy checkpoint (default: the shipped one)")
    ap.add_argument("--steps", type=int, default=STEPS, help="steps per rollout (default 500)")
    args = ap.parse_args(argv)
    if args.steps < 1:
        ap.error(f"--steps must be at least 1, got {args.steps}")
    if args.command == "run":
        try:
            run(args.out, args.policy, steps=args.steps)
        except PolicyLoadError as exc:
            ap.error(f"--policy: {exc}")
    results = args.out / "results.json"
    if not results.is_file():
        ap.error(f"--out: no results.json in {args.out} (run `python -m experiments.speed_reward run` first)")
    print(write_report(json.loads(results.read_text()), args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
