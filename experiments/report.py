"""Results of the oracle experiment: ``results.json``, ``table.md`` and a Fig. 5-style figure.

Everything is computed from the cell files in ``OUT/cells`` (:mod:`experiments.experiment`),
all of them, so cells run by separate commands into one directory end up in one report.
Means and standard deviations are over trials (sd with ``ddof=1``; 0 for a single trial).
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from .experiment import CELL_FORMAT, ENVIRONMENTS, RUN_FORMAT, VERSION, write_json, write_text
from .oracle import METRICS
from .search import METHODS
from preference.selection import rank_of_best_scored

RESULTS_FORMAT = "prefnav-oracle-results"
BUDGETS = (20, 50, 100)
"""Query budgets the table reports (those the run reached)."""
LABELS = {"alg2": "Algorithm 2", "random": "random search (BT-MLE)", "pairwisegp": "PairwiseGP + EUBO"}


def _sd(x) -> float:
    x = np.asarray(x, dtype=np.float64)
    return float(x.std(ddof=1)) if len(x) > 1 else 0.0


def load_cells(out_dir) -> tuple[dict, list[dict], list[dict]]:
    """``(run, cells, baselines)`` read from ``out_dir``."""
    out = Path(out_dir)
    run = json.loads((out / "run.json").read_text())
    if run.get("format") != RUN_FORMAT:
        raise ValueError(f"{out / 'run.json'} is not an oracle-experiment run file")
    cells, baselines = [], []
    for path in sorted((out / "cells").glob("*.json")):
        data = json.loads(path.read_text())
        if data.get("format") != CELL_FORMAT:
            continue
        (baselines if "baselines" in data else cells).append(data)
    return run, cells, baselines


def baseline_means(bases: list[dict], metric: str) -> dict[str, float]:
    """Each Table II baseline's ``metric``, mean over the trials' baseline files (their ``baselines``)."""
    return {n: float(np.mean([b[n][metric] for b in bases])) for n in bases[0]}


def summarize(run: dict, cells: list[dict], baselines: list[dict]) -> dict:
    """The whole ``results.json`` document (see the module doc of :mod:`experiments.experiment`)."""
    order = lambda seq, ref: [x for x in ref if x in seq]  # noqa: E731
    metrics = order({c["metric"] for c in cells}, METRICS)
    envs = order({c["env"] for c in cells}, ENVIRONMENTS)
    methods = order({c["method"] for c in cells}, METHODS)
    base_by = {(b["env"], b["trial"]): b["baselines"] for b in baselines}
    summary: dict = {}
    for metric in metrics:
        for env in envs:
            mine = [c for c in cells if c["metric"] == metric and c["env"] == env]
            if not mine:
                continue
            trials = sorted({c["trial"] for c in mine})
            entry: dict = {"trials": trials, "methods": {}}
            bases = [base_by[(env, t)] for t in trials if (env, t) in base_by]
            if bases:
                names = list(bases[0])
                means = baseline_means(bases, metric)
                best = max(means, key=means.get)
                entry["baselines"] = {n: {"mean": means[n], "sd": _sd([b[n][metric] for b in bases])}
                                      for n in names}
                entry["best_baseline"] = {"name": best, "mean": means[best],
                                          "sd": entry["baselines"][best]["sd"]}
            for method in methods:
                runs = sorted((c for c in mine if c["method"] == method), key=lambda c: c["trial"])
                if not runs:
                    continue
                n_it = min(len(c["iterations"]) for c in runs)
                top1 = np.array([[r["top1"] for r in c["iterations"][:n_it]] for c in runs])
                top10 = np.array([[r["top10_mean"] for r in c["iterations"][:n_it]] for c in runs])
                compute = np.array([[r["compute_s"] for r in c["iterations"][:n_it]] for c in runs])
                entry["methods"][method] = {
                    "trials": [c["trial"] for c in runs],
                    "queries": [r["queries"] for r in runs[0]["iterations"][:n_it]],
                    "top1_mean": top1.mean(axis=0).tolist(),
                    "top1_sd": [_sd(col) for col in top1.T],
                    "top10_mean": top10.mean(axis=0).tolist(),
                    "top10_sd": [_sd(col) for col in top10.T],
                    "compute_s_per_iteration": float(compute.mean()),
                    "compute_s_per_iteration_sd": _sd(compute.ravel()),
                    "final_top1_w": [c["iterations"][n_it - 1]["top1_w"] for c in runs],
                }
                diag = [c["final_candidates"] for c in runs if "final_candidates" in c]
                if diag:
                    best_c = [float(np.max(d["metric"])) for d in diag]
                    # None when either side is constant (e.g. every candidate has social 0).
                    rho = [float(spearmanr(d["score"], d["metric"]).statistic)
                           if np.ptp(d["score"]) > 0 and np.ptp(d["metric"]) > 0 else None for d in diag]
                    entry["methods"][method]["candidates"] = {
                        "n": [len(d["metric"]) for d in diag],
                        "best_mean": float(np.mean(best_c)), "best_sd": _sd(best_c), "best": best_c,
                        "spearman_score_metric": rho,
                        "top1_rank": [rank_of_best_scored(d["score"], d["metric"])[1] for d in diag],
                    }
            summary.setdefault(metric, {})[env] = entry
    return {"format": RESULTS_FORMAT, "version": VERSION, "config": run["config"],
            "controller": run["controller"], "metrics": metrics, "envs": envs, "methods": methods,
            "summary": summary, "checks": checks(summary), "cells": cells, "baselines": baselines}


def _at(method_entry: dict, budget: int):
    """``(mean, sd)`` of top-1 at ``budget`` queries, or None when the run did not get there."""
    q = method_entry["queries"]
    if budget not in q:
        return None
    i = q.index(budget)
    return method_entry["top1_mean"][i], method_entry["top1_sd"][i]


def checks(summary: dict) -> dict:
    """The issue's acceptance counts at the largest budget every cell reached (100 in the full run).

    ``alg2_ge_best_baseline``: cells where Algorithm 2's top-1 (mean over trials) is at least
    the best Table II baseline's mean; ``alg2_ge_random``: at least random search's top-1.
    """
    entries = [(m, e, entry) for m, by_env in summary.items() for e, entry in by_env.items()]
    alg = [(m, e, x) for m, e, x in entries if "alg2" in x["methods"]]
    if not alg:
        return {}
    budget = min(x["methods"]["alg2"]["queries"][-1] for _, _, x in alg)
    out = {"budget": budget, "cells": len(alg)}
    ge_base = [f"{m}/{e}" for m, e, x in alg if "best_baseline" in x
               and x["methods"]["alg2"]["top1_mean"][x["methods"]["alg2"]["queries"].index(budget)]
               >= x["best_baseline"]["mean"]]
    out["alg2_ge_best_baseline"] = {"count": len(ge_base), "of": sum("best_baseline" in x for _, _, x in alg),
                                    "cells": ge_base}
    with_c = [(m, e, x) for m, e, x in alg if "candidates" in x["methods"]["alg2"] and "best_baseline" in x]
    if with_c:
        ge_c = [f"{m}/{e}" for m, e, x in with_c
                if x["methods"]["alg2"]["candidates"]["best_mean"] >= x["best_baseline"]["mean"]]
        out["alg2_candidates_ge_best_baseline"] = {"count": len(ge_c), "of": len(with_c), "cells": ge_c}
    for other in ("random", "pairwisegp"):
        both = [(m, e, x) for m, e, x in alg if other in x["methods"]
                and budget in x["methods"][other]["queries"]]
        if not both:
            continue
        ge = [f"{m}/{e}" for m, e, x in both
              if _at(x["methods"]["alg2"], budget)[0] >= _at(x["methods"][other], budget)[0]]
        out[f"alg2_ge_{other}"] = {"count": len(ge), "of": len(both), "cells": ge}
    return out


def _fmt(v) -> str:
    return "—" if v is None else f"{v[0]:.1f} ± {v[1]:.1f}"


def table_markdown(results: dict) -> str:
    """Top-1 metric at 20, 50 and 100 queries (mean ± sd over trials) and compute per iteration."""
    summary = results["summary"]
    reached = sorted({q for by_env in summary.values() for x in by_env.values()
                      for me in x["methods"].values() for q in me["queries"]})
    budgets = [b for b in BUDGETS if b in reached] or reached[-1:]
    ctrl = results["controller"]
    cfg = results["config"]
    lines = [
        "# Oracle preference experiment (SPEC §8, Fig. 5)",
        "",
        f"Controller: {ctrl.get('kind')}" + (f" ({ctrl.get('checkpoint')}, sha256 {ctrl.get('sha256', '')[:12]})"
                                              if ctrl.get("kind") == "policy" else "")
        + (f"; simulator {ctrl['simulator']} (digest of sim/*.py)" if ctrl.get("simulator") else "") + ". "
        f"{cfg['n_agents']} agents, {cfg['steps']} steps; {cfg['iterations']} iterations of "
        f"{cfg['n_query']} queries; N_update {cfg['n_update']}, N_sample {cfg['n_sample']}, "
        f"N_forward {cfg['n_forward']}; every w scored on {cfg['eval_seeds']} fresh env seeds; "
        + ("every query pair rendered from its own env seed (--pair-seeds)." if cfg.get("pair_seeds")
           else "the queries of an iteration rendered from one env seed (--iteration-seed)."),
        "",
        "Top-1 parameter's metric (mean ± sd over trials) after the given number of queries; "
        "the best Table II baseline on the same fresh seeds; the method's own compute per "
        "iteration (propose + update, rendering excluded), mean over iterations and trials.",
        "",
        "| metric | env | method | " + " | ".join(f"{b} queries" for b in budgets) + " | s / iteration |",
        "|---|---|---|" + "---|" * len(budgets) + "---|",
    ]
    for metric, by_env in summary.items():
        for env, x in by_env.items():
            if "best_baseline" in x:
                bb = x["best_baseline"]
                lines.append(f"| {metric} | {env} | best baseline `{bb['name']}` | "
                             + " | ".join(_fmt((bb["mean"], bb["sd"])) for _ in budgets) + " | — |")
            for method, me in x["methods"].items():
                lines.append(f"| {metric} | {env} | {LABELS.get(method, method)} (n={len(me['trials'])}) | "
                             + " | ".join(_fmt(_at(me, b)) for b in budgets)
                             + f" | {me['compute_s_per_iteration']:.2f} |")
    diag = [(metric, env, method, me["candidates"], x.get("best_baseline"))
            for metric, by_env in summary.items() for env, x in by_env.items()
            for method, me in x["methods"].items() if "candidates" in me]
    if diag:
        lines += ["", "What the method could have returned at the end: the w it ranks (for Algorithm 2 "
                  "D_params without the last W_new, by mu), each scored on the same fresh seeds. "
                  "*best candidate*: the highest metric among them (mean ± sd over the trials that kept "
                  "their candidates); the maximum of ~100 noisy scores is biased upwards, so it is an "
                  "optimistic bound on what a perfect ranking would have returned. *top-1 rank*: where "
                  "the w it returned stands among them by metric (1 = the best); *Spearman*: its score "
                  "against the metric over them.", "",
                  "| metric | env | method | candidates | best candidate (n) | best baseline | top-1 rank per trial | "
                  "Spearman(score, metric) per trial |", "|---|---|---|---|---|---|---|---|"]
        for metric, env, method, c, bb in diag:
            counts = sorted(set(c["n"]))
            lines.append(f"| {metric} | {env} | {LABELS.get(method, method)} | "
                         f"{'-'.join(str(n) for n in (counts[0], counts[-1]) if len(counts) > 1) or counts[0]} | "
                         f"{c['best_mean']:.1f} ± {c['best_sd']:.1f} ({len(c['n'])}) | "
                         + (f"{bb['mean']:.1f} |" if bb else "— |")
                         + " " + ", ".join(str(r) for r in c["top1_rank"]) + " | "
                         + ", ".join("—" if r is None else f"{r:.2f}" for r in c["spearman_score_metric"]) + " |")
    old_rule = sum(c["method"] == "alg2" and "final_candidates" not in c for c in results["cells"])
    if old_rule:
        lines += ["", f"{old_rule} Algorithm 2 cells predate the rule that the W_new drawn after the last "
                  "votes is not returned (their top-1 could be such an unshown w); `prefnav oracle` on this "
                  "folder runs them again."]
    ch = results.get("checks") or {}
    if ch:
        lines += ["", f"At {ch['budget']} queries:"]
        b = ch["alg2_ge_best_baseline"]
        lines.append(f"- Algorithm 2's top-1 ≥ the best baseline in {b['count']} of {b['of']} cells.")
        if "alg2_candidates_ge_best_baseline" in ch:
            c = ch["alg2_candidates_ge_best_baseline"]
            lines.append(f"- Algorithm 2's best candidate (the best w it could have returned; an optimistic "
                         f"bound) ≥ the best baseline in {c['count']} of {c['of']} cells.")
        for other in ("random", "pairwisegp"):
            if f"alg2_ge_{other}" in ch:
                o = ch[f"alg2_ge_{other}"]
                lines.append(f"- Algorithm 2's top-1 ≥ {LABELS[other]}'s in {o['count']} of {o['of']} cells.")
    return "\n".join(lines) + "\n"


def figure(results: dict, path) -> None:
    """One panel per metric x environment: top-1 and top-10 curves, best baseline as a line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    summary = results["summary"]
    metrics, envs = results["metrics"], results["envs"]
    fig, axes = plt.subplots(len(metrics), len(envs), figsize=(max(6.5, 4.2 * len(envs)), 3.2 * len(metrics) + 0.6),
                             squeeze=False)
    colours = {"alg2": "C0", "random": "C1", "pairwisegp": "C2"}
    for i, metric in enumerate(metrics):
        for j, env in enumerate(envs):
            ax = axes[i][j]
            x = summary.get(metric, {}).get(env)
            ax.set_title(f"{metric} · {env}", fontsize=10)
            if x is None:
                ax.set_axis_off()
                continue
            for method, me in x["methods"].items():
                q = np.array(me["queries"])
                m1, s1 = np.array(me["top1_mean"]), np.array(me["top1_sd"])
                c = colours.get(method, "C4")
                ax.plot(q, m1, "-o", color=c, ms=3, label=f"{LABELS.get(method, method)} top-1")
                ax.fill_between(q, m1 - s1, m1 + s1, color=c, alpha=0.15, lw=0)
                if method == "alg2":
                    ax.plot(q, me["top10_mean"], "--", color=c, label="Algorithm 2 top-10 mean")
            if "best_baseline" in x:
                bb = x["best_baseline"]
                ax.axhline(bb["mean"], color="k", ls=":", lw=1.2, label="best Table II baseline")
                ax.annotate(bb["name"], (0.02, bb["mean"]), xycoords=("axes fraction", "data"),
                            ha="left", va="bottom", fontsize=7)
            if i == len(metrics) - 1:
                ax.set_xlabel("queries")
            if j == 0:
                ax.set_ylabel(f"R_{metric}")
            ax.grid(alpha=0.3)
    handles, labels = {}, {}
    for ax in axes.ravel():
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    ncol = min(len(handles), max(2, len(envs) + 1))
    fig.legend(list(handles.values()), list(handles), loc="lower center", ncol=ncol, fontsize=8, frameon=False)
    ctrl = results["controller"].get("kind", "")
    fig.suptitle(f"Oracle preference experiment (controller: {ctrl})", fontsize=11)
    # the legend's rows below the x labels, reserved in inches: a fixed fraction of a one-panel
    # figure's height drew the legend over "queries"
    height = fig.get_size_inches()[1]
    legend_rows = -(-len(handles) // max(ncol, 1))
    fig.tight_layout(rect=(0, (0.1 + 0.2 * legend_rows) / height, 1, 0.97))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(out_dir) -> dict:
    """Write ``results.json``, ``table.md`` and ``figure.png`` into ``out_dir``; return the results."""
    out = Path(out_dir)
    results = summarize(*load_cells(out))
    write_json(out / "results.json", results)
    write_text(out / "table.md", table_markdown(results))
    if results["summary"]:
        png = out / f".figure.{os.getpid()}.tmp.png"
        figure(results, png)
        os.replace(png, out / "figure.png")
    return results
