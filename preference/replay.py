"""Replay one Algorithm 2 cell of the oracle experiment and look inside its final posterior.

A cell file keeps what Algorithm 2 could have returned (``final_candidates``) but not its
comparisons or its net. Runs are deterministic, so this reruns the cell (same seeds, same
queries) and then reports what the file cannot: how often each candidate was in a query,
whether the top-1 by mu survives other posterior samples (Monte-Carlo noise of mu with
N_forward weight samples), and mu from many samples against the candidates' metric::

    python -m preference.replay waypointDist structured 1 [--results preference/results/policy-215k-sweep] [--out FILE.json]

With ``--results`` the folder must have been made by this controller on this simulator (its
``run.json``), and the rerun uses its budgets; otherwise it is refused before rerunning.

About a minute with the paper's budgets.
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
from .selection import rank_of_best_scored


def matches(cell: dict, stored: dict) -> bool:
    """Whether a rerun cell is the stored one: same top-1 w and metric at every iteration and
    the same final candidates (timings aside)."""
    def key(c):
        return ([(r["top1_w"], r["top1"], r["top10_mean"]) for r in c["iterations"]],
                c.get("final_candidates", {}).get("w"), c.get("final_candidates", {}).get("metric"))
    return key(cell) == key(stored)


def replay(metric: str, env: str, trial: int, controller, config: ExperimentConfig | None = None,
           posterior_draws: int = 20, big_forward: int = 2000, stored: dict | None = None) -> dict:
    from . import experiment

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
        "top1_metric": float(m[top]),
        "top1_rank": top_rank, "best_candidate_metric": float(m.max()),
        "comparisons_per_candidate_histogram": np.bincount(in_queries).tolist(),
        "top1_under_other_posterior_samples": [float(m[int(np.argmax(x))]) for x in mus],
        "same_top1_under_other_posterior_samples": int(sum(int(np.argmax(x)) == top for x in mus)),
        "mc_sd_of_mu_median": float(np.median(mus.std(axis=0))),
        "spearman_mu_metric": float(spearmanr(opt.collected_mu, m).statistic),
        f"spearman_mu{big_forward}_metric": float(spearmanr(mu_big, m).statistic),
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


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("metric", choices=METRICS)
    ap.add_argument("env", choices=ENVIRONMENTS)
    ap.add_argument("trial", type=int)
    ap.add_argument("--controller", choices=("policy", "scripted"), default="policy")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--results", type=Path, help="oracle-experiment folder whose stored cell the rerun must match")
    args = ap.parse_args(argv)
    if args.trial < 0:
        ap.error("trial must be >= 0")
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
    stored, config = None, ExperimentConfig()
    if args.results is not None:
        stored, config = stored_cell(args.results, args.metric, args.env, args.trial, identity, ap.error)
    doc = replay(args.metric, args.env, args.trial, controller, config=config, stored=stored)
    if doc["matches_stored_cell"] is False:
        print("replay: the rerun differs from the stored cell", file=sys.stderr)
    text = json.dumps(doc, indent=1)
    if args.out:
        args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
