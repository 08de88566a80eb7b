"""SPEC §6 evaluation: Table III scores and how behaviour follows w.

Everything runs with 5 agents for 500 steps, deterministic actions, and one env seed per
layout, so every controller and every w starts from the same positions with the same
waypoints and the same sensor noise (``shared_episodes``).
"""
from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from sim import params as P
from sim.bank import World
from sim.layout import EVALUATION_LAYOUTS
from sim.rollout import rollout
from sim.scripted import ScriptedController
from sim.trajectory import summary

N_AGENTS, STEPS = 5, 500
EVAL_SEED = 2020  #: env seed of every evaluation rollout
RANDOM_W_SEED = 7  #: the 20 random w of the adaptation table
N_RANDOM_W = 20
ADAPT_COLUMNS = ["mean_speed", "mean_abs_angular", "waypoints_per_agent", "stops_per_agent",
                 "collisions_per_agent", "mean_t_social", "min_t_social"]


@dataclass
class Evaluation:
    table3: dict  # env -> controller -> baseline -> score
    collisions: dict  # env -> baseline -> collisions per agent (policy)
    adaptation: list[dict]  # one row per w (physical w + measured columns)
    correlations: dict


def _run(world, controller, W):
    return [summary(t) for t in rollout(world, controller, W, n_agents=N_AGENTS, steps=STEPS, seed=EVAL_SEED)]


def evaluate(policy, progress=None) -> Evaluation:
    names = list(P.BASELINES)
    W_base = np.stack([P.BASELINES[n] for n in names])
    W_rand = P.sample(np.random.default_rng(RANDOM_W_SEED), N_RANDOM_W)
    W_all = np.concatenate([W_base, W_rand])
    table3, collisions = {}, {}
    per_env = []
    scripted = ScriptedController()
    for env_name in EVALUATION_LAYOUTS:
        world = World.named(env_name)
        pol = _run(world, policy, W_all)
        scr = _run(world, scripted, W_base)
        table3[env_name] = {"policy": {n: s["score"] for n, s in zip(names, pol)},
                            "scripted": {n: s["score"] for n, s in zip(names, scr)}}
        collisions[env_name] = {n: s["collisions_per_agent"] for n, s in zip(names, pol)}
        per_env.append(pol)
        if progress:
            progress(env_name)
    rows = []
    for k, w in enumerate(W_all):
        row = {"w_name": names[k] if k < len(names) else f"random_{k - len(names):02d}"}
        row.update({n: float(v) for n, v in zip(P.NAMES, w)})
        for col in ADAPT_COLUMNS:
            vals = [env_rows[k][col] for env_rows in per_env]
            row[col] = float(np.min(vals) if col == "min_t_social" else np.mean(vals))
        rows.append(row)
    rand = rows[len(names):]
    social = [r for r in rand if r["w_social"] < -0.5]
    corr = {
        "maxV_vs_speed": float(spearmanr([r["w_maxV"] for r in rand], [r["mean_speed"] for r in rand])[0]),
        "maxW_vs_abs_angular": float(spearmanr([r["w_maxW"] for r in rand], [r["mean_abs_angular"] for r in rand])[0]),
        "socialLimit_vs_t_social": float(spearmanr([r["w_socialLimit"] for r in social],
                                                   [r["mean_t_social"] for r in social])[0]) if len(social) > 2 else float("nan"),
        "n_social_w": len(social),
    }
    return Evaluation(table3, collisions, rows, corr)


def wins(ev: Evaluation) -> dict[str, int]:
    """Cells per environment where the policy's score beats the scripted controller's."""
    return {env: sum(t["policy"][n] > t["scripted"][n] for n in P.BASELINES) for env, t in ev.table3.items()}


def write_report(ev: Evaluation, out: Path, title: str = "adaptable policy") -> None:
    out.mkdir(parents=True, exist_ok=True)
    names = list(P.BASELINES)
    w = wins(ev)
    with (out / "table3.csv").open("w", newline="") as f:
        wr = csv.writer(f)
        wr.writerow(["environment", "controller", *names])
        for env, t in ev.table3.items():
            for ctl in ("policy", "scripted"):
                wr.writerow([env, ctl, *[f"{t[ctl][n]:.2f}" for n in names]])
    with (out / "adaptation.csv").open("w", newline="") as f:
        wr = csv.DictWriter(f, fieldnames=list(ev.adaptation[0]))
        wr.writeheader()
        wr.writerows(ev.adaptation)
    max_coll = max(max(c.values()) for c in ev.collisions.values())
    lines = [f"# Evaluation of the {title}", "",
             f"{N_AGENTS} agents, {STEPS} steps, deterministic actions, env seed {EVAL_SEED} "
             "(same starts, waypoints and noise for every controller and w).", "",
             "## Table III: score (sum of all agents' rewards), policy / scripted controller", "",
             "| environment | " + " | ".join(names) + " | policy wins |",
             "|---" * (len(names) + 2) + "|"]
    for env, t in ev.table3.items():
        cells = [f"{'**' if t['policy'][n] > t['scripted'][n] else ''}{t['policy'][n]:.1f}"
                 f"{'**' if t['policy'][n] > t['scripted'][n] else ''} / {t['scripted'][n]:.1f}" for n in names]
        lines.append(f"| {env} | " + " | ".join(cells) + f" | {w[env]}/9 |")
    lines += ["", f"Largest collisions per agent per {STEPS} steps at a baseline w (policy): {max_coll:.2f}", "",
              "## Adaptation: measured behaviour against w (mean over the four environments)", "",
              "| w | " + " | ".join(["maxV", "maxW", "socialLimit", "social"] + ADAPT_COLUMNS) + " |",
              "|---" * (5 + len(ADAPT_COLUMNS)) + "|"]
    for r in ev.adaptation:
        lines.append(f"| {r['w_name']} | {r['w_maxV']:.2f} | {r['w_maxW']:.2f} | {r['w_socialLimit']:.2f} | {r['w_social']:.2f} | "
                     + " | ".join(f"{r[c]:.2f}" for c in ADAPT_COLUMNS) + " |")
    c = ev.correlations
    lines += ["", "## Spearman correlations over the 20 random w", "",
              f"- w_maxV vs mean speed: {c['maxV_vs_speed']:.3f} (target >= 0.9)",
              f"- w_maxW vs mean |omega|: {c['maxW_vs_abs_angular']:.3f} (target >= 0.7)",
              f"- w_socialLimit vs mean t_social, {c['n_social_w']} w with w_social < -0.5: "
              f"{c['socialLimit_vs_t_social']:.3f} (target >= 0.5)", ""]
    (out / "evaluation.md").write_text("\n".join(lines))
    (out / "evaluation.json").write_text(json.dumps({"table3": ev.table3, "wins": w, "collisions": ev.collisions,
                                                      "correlations": c, "adaptation": ev.adaptation}, indent=1))
    _figure(ev, out / "evaluation.png")


def _figure(ev: Evaluation, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(P.BASELINES)
    fig, axes = plt.subplots(2, 4, figsize=(17, 7.5))
    x = np.arange(len(names))
    for ax, (env, t) in zip(axes[0], ev.table3.items()):
        ax.bar(x - 0.2, [t["policy"][n] for n in names], 0.4, label="adaptable policy")
        ax.bar(x + 0.2, [t["scripted"][n] for n in names], 0.4, label="scripted")
        ax.set_xticks(x, names, rotation=60, fontsize=7)
        ax.set_title(f"{env}: score")
        ax.axhline(0, c="k", lw=0.5)
    axes[0][0].legend(fontsize=7)
    rand = ev.adaptation[len(names):]
    pairs = [("w_maxV", "mean_speed", "max speed w_maxV (m/s)", "mean speed (m/s)"),
             ("w_maxW", "mean_abs_angular", "w_maxW (rad/s)", "mean |omega| (rad/s)"),
             ("w_socialLimit", "mean_t_social", "w_socialLimit (s), w_social < -0.5", "mean t_social (s)"),
             ("w_stop", "stops_per_agent", "w_stop", "stops per agent")]
    for ax, (a, b, la, lb) in zip(axes[1], pairs):
        rows = [r for r in rand if r["w_social"] < -0.5] if a == "w_socialLimit" else rand
        ax.scatter([r[a] for r in rows], [r[b] for r in rows])
        ax.set_xlabel(la)
        ax.set_ylabel(lb)
        ax.grid(alpha=0.3)
    fig.suptitle("Table III scores (top) and adaptation to w over 20 random parameters (bottom)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
