"""Issue 29's lever probes: short training runs at an equal budget of updates, one lever off at a
time, each scored by the same quick check (:func:`probe_check`). The plan, the gate and the
decision rule are in ``policies/checkpoints/ablation/PLAN.md``; the results go beside it.

    python -m experiments.policy_probes run --out DIR --updates 20000 [--only NAME ...]
    python -m experiments.policy_probes report --out DIR

The budget is counted in updates (collection rounds), not minutes, so that a busy machine does
not shorten one probe more than another; the speed of each design is measured separately
(benchmarks/train_throughput.py).
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from policies.config import TrainConfig
from policies.policy import load_policy
from sim import params as P
from sim.bank import World
from sim.rollout import rollout
from sim.scripted import ScriptedController
from sim.trajectory import summary

#: Every lever on (the config's defaults, batch 64), then one off at a time, batch 32, and the four
#: levers off (issue 3's design but for its batch of 32: the committed ``issue3`` probe ran at 64).
PROBES: dict[str, dict] = {
    "all": {},
    "no_privileged": {"privileged_critic": False},
    "no_relabel": {"relabel_share": 0.0},
    "no_corners": {"corner_share": 0.0},
    "no_crowds": {"small_crowds": 0},
    "batch32": {"batch_sequences": 32},
    "issue3": {"privileged_critic": False, "relabel_share": 0.0, "corner_share": 0.0, "small_crowds": 0},
}
#: The check: seeds no other evaluation uses (prefnav evaluate: 2020 and 7; select: 90_00x).
CHECK_ENVS = (("mixed", 5), ("cafe", 10))
CHECK_SEED = 2929
CHECK_W_SEED = 29
N_CHECK_W = 12
STEPS = 500


def probe_check(policy, steps: int = STEPS, n_w: int = N_CHECK_W) -> dict:
    """Table III wins against the scripted controller, collisions and adaptation, in mixed (5
    agents) and the cafe (10 agents, the study's setting), on one env seed."""
    names = list(P.BASELINES)
    W_base = np.stack([P.BASELINES[n] for n in names])
    W_rand = P.sample(np.random.default_rng(CHECK_W_SEED), n_w)
    scripted = ScriptedController()
    out: dict = {}
    for env_name, n_agents in CHECK_ENVS:
        world = World.named(env_name)
        pol = [summary(t) for t in rollout(world, policy, np.concatenate([W_base, W_rand]), n_agents=n_agents,
                                           steps=steps, seed=CHECK_SEED)]
        scr = [summary(t) for t in rollout(world, scripted, W_base, n_agents=n_agents, steps=steps, seed=CHECK_SEED)]
        rand = pol[len(names):]
        speeds = [r["mean_speed"] for r in rand]
        out[env_name] = {
            "wins": int(sum(p["score"] > s["score"] for p, s in zip(pol, scr))),
            "max_collisions_per_agent": float(max(r["collisions_per_agent"] for r in pol)),
            "spearman_maxV_speed": _rho(W_rand[:, P.MAX_V], speeds),
            "spearman_maxW_abs_angular": _rho(W_rand[:, P.MAX_W], [r["mean_abs_angular"] for r in rand]),
            "speed_range": [float(min(speeds)), float(max(speeds))],
            "stops_per_agent": float(np.mean([r["stops_per_agent"] for r in pol])),
            "scores": {n: round(p["score"], 2) for n, p in zip(names, pol)},
            "scripted_scores": {n: round(s["score"], 2) for n, s in zip(names, scr)},
        }
    out["probe_score"] = probe_score(out)
    return out


def _rho(x, y) -> float:
    if np.ptp(y) == 0:
        return 0.0
    return float(spearmanr(x, y)[0])


def probe_score(check: dict) -> float:
    """One number per probe (the decision rule's): wins in both environments (18 at most), plus 5
    per unit of each Spearman (maxV in both, maxW in mixed), less 20 per collision per agent above
    the 0.1 limit."""
    s = 0.0
    for env_name, _ in CHECK_ENVS:
        c = check[env_name]
        s += c["wins"] + 5 * c["spearman_maxV_speed"] - 20 * max(0.0, c["max_collisions_per_agent"] - 0.1)
    return round(s + 5 * check["mixed"]["spearman_maxW_abs_angular"], 3)


def run_probe(name: str, out: Path, updates: int, seed: int = 0) -> dict:
    from policies.train import train

    cfg = TrainConfig(seed=seed, keep_snapshots=False, checkpoint_minutes=5.0).with_overrides(
        [f"{k}={v}" for k, v in PROBES[name].items()])
    run_dir = out / name
    # updates = rounds * collect_steps * updates_per_step, less the warm-up's steps
    rounds = math.ceil((updates / cfg.updates_per_step + cfg.warmup_steps) / cfg.collect_steps)
    resume = (run_dir / "train_state.pt").is_file()
    if resume:
        import torch

        done = torch.load(run_dir / "train_state.pt", weights_only=False)["counters"]["env_steps"]
        rounds = max(0, rounds - done // cfg.collect_steps)
    policy_path = train(cfg, run_dir, minutes=24 * 60, rounds=rounds, resume=resume, progress=False)
    pol = load_policy(policy_path)
    result = {"probe": name, "levers_off": PROBES[name], "updates": pol.meta["updates"],
              "train_wall_s": pol.meta["train_wall_s"], **probe_check(pol)}
    (run_dir / "check.json").write_text(json.dumps(result, indent=1))
    return result


def report(out: Path) -> str:
    rows = [json.loads(p.read_text()) for p in sorted(out.glob("*/check.json"))]
    order = list(PROBES)
    rows.sort(key=lambda r: order.index(r["probe"]) if r["probe"] in order else 99)
    lines = ["| probe | updates | train min | score | wins mixed | wins cafe | ρ maxV mixed | ρ maxV cafe | ρ maxW mixed | max coll. | cafe speeds (m/s) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        m, c = r["mixed"], r["cafe"]
        lines.append(f"| {r['probe']} | {r['updates']} | {r['train_wall_s'] / 60:.1f} | {r['probe_score']:.1f} | {m['wins']} | "
                     f"{c['wins']} | {m['spearman_maxV_speed']:.2f} | {c['spearman_maxV_speed']:.2f} | "
                     f"{m['spearman_maxW_abs_angular']:.2f} | {max(m['max_collisions_per_agent'], c['max_collisions_per_agent']):.2f} | "
                     f"{c['speed_range'][0]:.2f}-{c['speed_range'][1]:.2f} |")
    table = "\n".join(lines)
    (out / "ablation.md").write_text("# Lever probes (equal updates)\n\n" + table + "\n")
    return table


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m experiments.policy_probes", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="train and check the probes (resumes a probe that has a train state)")
    r.add_argument("--out", type=Path, required=True)
    r.add_argument("--updates", type=int, default=20_000)
    r.add_argument("--only", nargs="*", choices=list(PROBES), help="these probes only (default: all)")
    r.add_argument("--seed", type=int, default=0)
    rep = sub.add_parser("report", help="the ablation table of the checked probes")
    rep.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    if args.cmd == "run":
        if args.updates < 1:
            ap.error("--updates must be at least 1")
        for name in args.only or list(PROBES):
            if (args.out / name / "check.json").is_file():
                continue
            res = run_probe(name, args.out, args.updates, args.seed)
            print(json.dumps({k: res[k] for k in ("probe", "updates", "train_wall_s", "probe_score")}), flush=True)
    print(report(args.out))


if __name__ == "__main__":
    main()
