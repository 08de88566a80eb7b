"""Replay one Algorithm 2 cell of the oracle experiment and look inside its final posterior.

A cell file keeps what Algorithm 2 could have returned (``final_candidates``) but not its
comparisons or its net. Runs are deterministic, so this reruns the cell (same seeds, same
queries) and then reports what the file cannot: how often each candidate was in a query,
whether the top-1 by mu survives other posterior samples (Monte-Carlo noise of mu with
N_forward weight samples), and mu from many samples against the candidates' metric::

    python -m experiments.replay waypointDist structured 1 [--results experiments/results/oracle] [--out FILE.json]

With ``--results`` the folder must have been made by this controller on this simulator (its
``run.json``), and the rerun uses its budgets; otherwise it is refused before rerunning.
``--all --results DIR --out FILE.jsonl`` replays every Algorithm 2 cell of DIR, one JSON line
each (appended; a rerun skips the cells already there), then prints a table: the top-1 at the
last iteration as Algorithm 2 returns it (mu from N_forward samples) and by mu from
``--big-forward`` samples, against the folder's best baseline.

About a minute per cell with the paper's budgets. A rerun on another machine need not be the
stored cell (``matches_stored_cell``): float32 arithmetic can round differently on another
CPU, and over 10 iterations the posterior, then the queries, drift apart. What a line compares
comes from its own rerun.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from .experiment import ENVIRONMENTS, ExperimentConfig, controller_identity, eval_seeds, other_simulator, run_trial
from .oracle import METRICS, MetricEvaluator, PairRenderer
from .report import baseline_means, load_cells
from preference.selection import rank_of_best_scored


def matches(cell: dict, stored: dict) -> bool:
    """Whether a rerun cell is the stored one: same top-1 w and metric at every iteration and
    the same final candidates (timings aside)."""
    def key(c):
        return ([(r["top1_w"], r["top1"], r["top10_mean"]) for r in c["iterations"]],
                c.get("final_candidates", {}).get("w"), c.get("final_candidates", {}).get("metric"))
    return key(cell) == key(stored)


def replay(metric: str, env: str, trial: int, controller, config: ExperimentConfig | None = None,
           posterior_draws: int = 20, big_forward: int = 2000, stored: dict | None = None) -> dict:
    from experiments import experiment

    config = config or ExperimentConfig()
    renderer = PairRenderer(env, controller, n_agents=config.n_agents, steps=config.steps)
    evaluator = MetricEvaluator(renderer, eval_seeds(trial, config.eval_seeds))
    made = {}
    original = experiment.make_method

    def keep(*args, **kwargs):
        made["strategy"] = original(*args, **kwargs)
        return made["strategy"]

    experiment.make_method = keep
    try:
        cell = run_trial("alg2", metric, renderer, evaluator, trial, config, env=env)
    finally:
        experiment.make_method = original
    opt = made["strategy"].optimizer
    W = opt.collected_params
    m = np.asarray(cell["final_candidates"]["metric"])
    mus = np.array([opt.model.mean_std(W, config.n_forward, 1000 + k)[0] for k in range(posterior_draws)])
    mu_big, _ = opt.model.mean_std(W, big_forward, 99)
    win, lose = opt.preferences
    counts: dict[bytes, int] = {}
    for w in np.concatenate([win, lose]):
        counts[w.tobytes()] = counts.get(w.tobytes(), 0) + 1
    in_queries = np.array([counts.get(w.tobytes(), 0) for w in W])
    best5 = np.argsort(-m)[:5]
    top, top_rank = rank_of_best_scored(opt.collected_mu, m)
    return {
        "metric": metric, "env": env, "trial": trial,
        "matches_stored_cell": None if stored is None else matches(cell, stored),
        # A rerun on another machine may round differently (None: the stored cell predates the key).
        "same_machine_as_stored": None if stored is None or "machine" not in stored
        else stored["machine"] == cell["machine"],
        "top1_metric": float(m[top]),
        "top1_rank": top_rank, "best_candidate_metric": float(m.max()),
        "comparisons_per_candidate_histogram": np.bincount(in_queries).tolist(),
        "top1_under_other_posterior_samples": [float(m[int(np.argmax(x))]) for x in mus],
        "same_top1_under_other_posterior_samples": int(sum(int(np.argmax(x)) == top for x in mus)),
        "mc_sd_of_mu_median": float(np.median(mus.std(axis=0))),
        "spearman_mu_metric": float(spearmanr(opt.collected_mu, m).statistic),
        f"spearman_mu{big_forward}_metric": float(spearmanr(mu_big, m).statistic),
        # The return with a precise mu: how much of the top-1 is Monte-Carlo noise in mu.
        "big_forward": int(big_forward), "top1_metric_big_forward": float(m[int(np.argmax(mu_big))]),
        "same_top1_big_forward": int(np.argmax(mu_big)) == top,
        "five_best_candidates": {"metric": m[best5].tolist(), "comparisons": in_queries[best5].tolist(),
                                 "mu_rank": [int(1 + np.sum(opt.collected_mu > opt.collected_mu[j])) for j in best5]},
    }


def stored_cell(results: Path, metric: str, env: str, trial: int, identity: dict, error) -> tuple[dict, ExperimentConfig]:
    """The stored Algorithm 2 cell and the run's budgets, or ``error(message)`` before a minute of
    rerunning when the folder was made by another controller or simulator (its rerun could not
    match) or lacks the cell."""
    run_file = results / "run.json"
    if not run_file.is_file():
        error(f"--results: {results} is not an oracle-experiment folder (no run.json)")
    run = json.loads(run_file.read_text())
    theirs = run.get("controller")
    if theirs != identity:
        error(f"--results: {results} was {other_simulator(theirs, identity) or 'made with another controller; '}"
              f"it records {theirs}, this replay would use {identity}")
    path = results / "cells" / f"{metric}__{env}__t{trial}__alg2.json"
    if not path.is_file():
        error(f"--results: no Algorithm 2 cell {path}")
    return json.loads(path.read_text()), ExperimentConfig.from_dict(run["config"])


def summarize(rows: list[dict], results: Path) -> str:
    """Markdown: per metric x environment (3 trials), the top-1 at the last iteration as returned
    and by mu from many samples, against the best of the stored baselines (mean over trials)."""
    big = rows[0]["big_forward"] if rows else "?"
    lines = [f"| metric | env | best baseline | top-1 (mu from N_forward samples) | top-1 (mu from {big}) "
             "| same w | rerun = stored cell |", "|---|---|---|---|---|---|---|"]
    wins = [0, 0]
    _, _, baselines = load_cells(results)
    base_by = {(b["env"], b["trial"]): b["baselines"] for b in baselines}
    for metric in METRICS:
        for env in ENVIRONMENTS:
            cell = [r for r in rows if r["metric"] == metric and r["env"] == env]
            if not cell:
                continue
            best = max(baseline_means([base_by[(env, r["trial"])] for r in cell], metric).values())
            a = np.array([r["top1_metric"] for r in cell])
            b = np.array([r["top1_metric_big_forward"] for r in cell])
            wins[0] += a.mean() >= best
            wins[1] += b.mean() >= best
            lines.append(f"| {metric} | {env} | {best:.1f} | {a.mean():.1f} | {b.mean():.1f} "
                         f"| {sum(r['same_top1_big_forward'] for r in cell)} of {len(cell)} "
                         f"| {sum(bool(r['matches_stored_cell']) for r in cell)} of {len(cell)} |")
    lines.append(f"\nTop-1 at least the best baseline: {wins[0]} cells as returned, {wins[1]} with mu from {big} samples.")
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("metric", nargs="?", choices=METRICS)
    ap.add_argument("env", nargs="?", choices=ENVIRONMENTS)
    ap.add_argument("trial", nargs="?", type=int)
    ap.add_argument("--all", action="store_true", help="every Algorithm 2 cell of --results (then --out FILE.jsonl)")
    ap.add_argument("--controller", choices=("policy", "scripted"), default="policy")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--results", type=Path, help="oracle-experiment folder whose stored cell the rerun must match")
    ap.add_argument("--big-forward", type=int, default=2000, help="weight samples of the precise mu")
    args = ap.parse_args(argv)
    if args.all:
        if args.results is None or args.out is None:
            ap.error("--all needs --results DIR and --out FILE.jsonl")
        if args.metric is not None:
            ap.error("--all replays every cell: give no METRIC ENV TRIAL")
    elif args.metric is None or args.env is None or args.trial is None:
        ap.error("give METRIC ENV TRIAL, or --all")
    elif args.trial < 0:
        ap.error("trial must be >= 0")
    if args.big_forward < 2:
        ap.error("--big-forward must be >= 2")
    import torch

    torch.set_num_threads(1)
    if args.controller == "policy":
        from policies import DEFAULT_CHECKPOINT, load_policy
        from policies.policy import file_sha256

        controller = load_policy(DEFAULT_CHECKPOINT)
        identity = controller_identity(controller, DEFAULT_CHECKPOINT, file_sha256(DEFAULT_CHECKPOINT))
    else:
        from sim.scripted import ScriptedController

        controller = ScriptedController()
        identity = controller_identity(controller)
    if args.all:
        keys = sorted(tuple(p.name.split("__")[:3]) for p in (args.results / "cells").glob("*__alg2.json"))
        done = [json.loads(x) for x in args.out.read_text().splitlines()] if args.out.is_file() else []
        seen = {(r["metric"], r["env"], f"t{r['trial']}") for r in done}
        for metric, env, t in keys:
            if (metric, env, t) in seen:
                continue
            stored, config = stored_cell(args.results, metric, env, int(t[1:]), identity, ap.error)
            doc = replay(metric, env, int(t[1:]), controller, config=config, stored=stored, big_forward=args.big_forward)
            with args.out.open("a") as f:
                f.write(json.dumps(doc) + "\n")
            done.append(doc)
            print(f"{metric}/{env}/{t}: top-1 {doc['top1_metric']:.1f}, with mu from {args.big_forward} samples "
                  f"{doc['top1_metric_big_forward']:.1f}", flush=True)
        print(summarize(done, args.results))
        return
    stored, config = None, ExperimentConfig()
    if args.results is not None:
        stored, config = stored_cell(args.results, args.metric, args.env, args.trial, identity, ap.error)
    doc = replay(args.metric, args.env, args.trial, controller, config=config, stored=stored,
                 big_forward=args.big_forward)
    if doc["matches_stored_cell"] is False:
        print("replay: the rerun differs from the stored cell", file=sys.stderr)
    text = json.dumps(doc, indent=1)
    if args.out:
        args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
