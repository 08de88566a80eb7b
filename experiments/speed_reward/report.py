"""``table.md`` and ``figure.png`` of the speed-reward experiment, and the plan's decision."""
from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import matplotlib
import numpy as np
from scipy.stats import spearmanr

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

MARGIN = 10.0  #: return per agent by which a controller must beat the policy (PLAN.md)
FOLLOWS = 0.8  #: Spearman(w_maxV, speed) along the sweep that counts as following
COLUMNS = ("return", "mean_speed", "progress", "stop", "social")


def seed_means(rows: list[dict]) -> dict:
    """(env, part, controller, cap, w_maxV) -> the mean of each column over the seeds."""
    groups = defaultdict(list)
    for r in rows:
        groups[(r["env"], r["part"], r["controller"], r.get("cap"), r["w_maxV"])].append(r)
    return {k: {c: float(np.mean([r[c] for r in g])) for c in COLUMNS} for k, g in groups.items()}


def lines(rows: list[dict]) -> dict:
    """(env, part) -> controller -> list over w_maxV of (w_maxV, cap, means); ``best cap`` is the
    cap with the highest mean return at each w_maxV."""
    means = seed_means(rows)
    out = defaultdict(lambda: defaultdict(list))
    for (env, part, ctl, cap, mv), m in sorted(means.items(), key=lambda kv: kv[0][4]):
        if ctl != "scripted@cap":
            out[env, part][ctl].append((mv, None, m))
    best = {}
    for (env, part, ctl, cap, mv), m in means.items():
        if ctl == "scripted@cap" and ((env, part, mv) not in best or m["return"] > best[env, part, mv][1]["return"]):
            best[env, part, mv] = (cap, m)
    for (env, part, mv), (cap, m) in sorted(best.items(), key=lambda kv: kv[0][2]):
        out[env, part]["best cap"].append((mv, cap, m))
    return out


def _rho(x, y) -> float:
    return float(spearmanr(x, y)[0]) if np.ptp(x) > 0 and np.ptp(y) > 0 else float("nan")


def figures(line: dict) -> dict:
    """controller -> mean return over the sweep and Spearman(w_maxV, mean speed) along it."""
    return {ctl: {"return": float(np.mean([m["return"] for _, _, m in pts])),
                  "rho": _rho([mv for mv, _, _ in pts], [m["mean_speed"] for _, _, m in pts])}
            for ctl, pts in line.items()}


def decide(fig: dict) -> str:
    """PLAN.md's rule at reward part max, for one environment."""
    pol = fig["policy"]["return"]
    if fig["brake"]["return"] >= pol + MARGIN and fig["brake"]["rho"] >= FOLLOWS:
        if fig["best cap"]["return"] >= pol + MARGIN:
            return "1a: scan-only control beats the freeze too (a learning failure): seed replay with moving behaviour"
        return "1b: only perception of the others beats the freeze: auxiliary t_social head"
    return ("2: no reference beats the freeze; speed following w_maxV at strong social terms is not shown to pay "
            "under SPEC §4's reward")


def write_report(doc: dict, out: Path) -> str:
    ln = lines(doc["rows"])
    md = ["# What SPEC §4's reward asks for at strong social terms: results", "",
          f"Policy `{doc['policy']}`; {doc['steps']} steps, env seeds {doc['seeds']} (means over them); "
          "all agents of a rollout at one w: Table II's reward part, motion part mid, w_maxV on the sweep. "
          "Return, progress (0.1 r_waypointDist + r_waypoint), r_stop and r_social are per agent per rollout. "
          "Plan and rule: `PLAN.md`. Command: `python -m experiments.speed_reward run --out experiments/speed_reward`.", "",
          "## Over the sweep", "",
          "| env | reward part | controller | mean return | Spearman(w_maxV, speed) |", "|---|---|---|---|---|"]
    decisions = []
    for (env, part), line in sorted(ln.items()):
        fig = figures(line)
        for ctl in ("policy", "best cap", "brake"):
            md.append(f"| {env} | {part} | {ctl} | {fig[ctl]['return']:.1f} | {fig[ctl]['rho']:.2f} |")
        if part == "max":
            decisions.append(f"- **{env}**: brake {fig['brake']['return'] - fig['policy']['return']:+.1f}, best cap "
                             f"{fig['best cap']['return'] - fig['policy']['return']:+.1f} against the policy's return; "
                             f"brake's Spearman {fig['brake']['rho']:.2f}. Rule: {decide(fig)}.")
    md += ["", "## Decision (PLAN.md's rule, reward part max)", "", *decisions, "", "## Per w_maxV", ""]
    for (env, part), line in sorted(ln.items()):
        md += [f"### {env}, reward part {part}", "",
               "| w_maxV | controller | cap | return | speed | progress | r_stop | r_social |", "|---|---|---|---|---|---|---|---|"]
        for ctl in ("policy", "best cap", "brake"):
            for mv, cap, m in line[ctl]:
                md.append(f"| {mv:.2f} | {ctl} | {'' if cap is None else f'{cap:.2f}'} | {m['return']:.1f} | "
                          f"{m['mean_speed']:.3f} | {m['progress']:.1f} | {m['stop']:.1f} | {m['social']:.1f} |")
        md.append("")
    (out / "table.md").write_text("\n".join(md) + "\n")
    _plot(ln, out / "figure.png")
    return "\n".join(decisions)


def _plot(ln: dict, path: Path) -> None:
    envs = sorted({env for env, _ in ln})
    parts = ("min", "mid", "max")
    fig, axes = plt.subplots(2 * len(envs), 3, figsize=(12, 5.5 * len(envs)), sharex=True, squeeze=False)
    style = {"policy": ("C0", "o"), "best cap": ("C1", "s"), "brake": ("C2", "^")}
    for i, env in enumerate(envs):
        for j, part in enumerate(parts):
            for ctl, (c, mk) in style.items():
                pts = ln.get((env, part), {}).get(ctl, [])
                x = [mv for mv, _, _ in pts]
                axes[2 * i, j].plot(x, [m["return"] for *_, m in pts], color=c, marker=mk, label=ctl)
                axes[2 * i + 1, j].plot(x, [m["mean_speed"] for *_, m in pts], color=c, marker=mk, label=ctl)
            axes[2 * i, j].set_title(f"{env}, reward part {part}")
            axes[2 * i, j].set_ylabel("return per agent")
            axes[2 * i + 1, j].set_ylabel("mean speed (m/s)")
            axes[2 * i + 1, j].set_xlabel("w_maxV (m/s)")
    axes[0, 0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
