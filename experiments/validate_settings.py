"""Choose the utility net's settings on a layout the oracle experiment does not test.

Our own choices for the net (width, prior, learning rate; SPEC §7 leaves them open) were
made on a synthetic utility (:mod:`experiments.ranking_study`), where the defaults ranked as
well as anything tried. The oracle cells show the ranking of what Algorithm 2 collected is
the weak part there. Tuning on those 9 cells would be tuning on the test, so this runs the
same oracle experiment on the cafe (the study's layout, never one of Fig. 5's three
environments), with its own seeds (trials 100 and up), for each setting of
:data:`experiments.ranking_study.SETTINGS`, and reports per setting, over metrics and trials:
the top-1's rank among the candidates, the Spearman correlation of mu with the metric over
them, and the top-1's metric. Run from the repository root::

    python -m experiments.validate_settings --out out/validation [--trials 2] [--jobs 2]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from .experiment import ExperimentConfig, alg2_cell_is_current, eval_seeds, run_trial, write_json
from .oracle import METRICS, MetricEvaluator, PairRenderer
from preference.optimizer import PreferenceConfig
from .ranking_study import SETTINGS, parse_settings
from preference.selection import rank_of_best_scored

LAYOUT = "cafe"
TRIAL_OFFSET = 100  #: validation trials use seeds no test trial (0, 1, 2) uses


def run_cell(setting: str, metric: str, trial: int, out_dir: str) -> dict:
    import torch

    torch.set_num_threads(1)
    path = Path(out_dir) / "cells" / f"{setting}__{metric}__t{trial}.json"
    # One env seed per iteration, as every committed cell of this study was made (and a cell
    # on disk is reused by its model settings alone): the oracle's default changed later.
    config = ExperimentConfig(pair_seeds=False)
    pref = dataclasses.replace(config.preference_config(), **SETTINGS[setting])
    if path.is_file():
        cell = json.loads(path.read_text())
        if alg2_cell_is_current(cell, pref.to_dict()):
            return cell  # done before with these settings
    from policies import DEFAULT_CHECKPOINT, load_policy

    renderer = PairRenderer(LAYOUT, load_policy(DEFAULT_CHECKPOINT))
    evaluator = MetricEvaluator(renderer, eval_seeds(trial, config.eval_seeds))
    cell = run_trial("alg2", metric, renderer, evaluator, trial, config, env=LAYOUT, preference_config=pref)
    cell["setting"] = setting
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json(path, cell)
    return cell


def score(cell: dict) -> dict:
    c = cell["final_candidates"]
    m, mu = np.asarray(c["metric"]), np.asarray(c["score"])
    top, rank = rank_of_best_scored(mu, m)
    rho = spearmanr(mu, m).statistic if np.ptp(m) > 0 and np.ptp(mu) > 0 else np.nan
    return {"top1_rank": rank, "spearman": float(rho),
            "top1_percentile_among_candidates": float(100 * np.mean(m < m[top])), "top1": float(m[top])}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--trials", type=int, default=2)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--settings", default=",".join(SETTINGS))
    args = ap.parse_args(argv)
    settings = parse_settings(ap, args.settings)
    if args.trials < 1 or args.jobs < 1:
        ap.error("--trials and --jobs must be >= 1")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    jobs = [(s, m, TRIAL_OFFSET + t) for t in range(args.trials) for m in METRICS for s in settings]
    with ProcessPoolExecutor(args.jobs) as pool:
        cells = list(pool.map(run_cell, *zip(*jobs), [str(args.out)] * len(jobs)))
    rows = [{"setting": c["setting"], "metric": c["metric"], "trial": c["trial"], **score(c)} for c in cells]
    summary = {}
    for s in settings:
        mine = [r for r in rows if r["setting"] == s]
        summary[s] = {k: float(np.nanmean([r[k] for r in mine]))
                      for k in ("top1_rank", "spearman", "top1_percentile_among_candidates")}
        summary[s]["top1_by_metric"] = {m: float(np.mean([r["top1"] for r in mine if r["metric"] == m]))
                                        for m in METRICS}
    write_json(args.out / "validation.json", {"layout": LAYOUT, "trials": [TRIAL_OFFSET + t for t in range(args.trials)],
                                              "settings": {s: SETTINGS[s] for s in settings},
                                              "rows": rows, "summary": summary})
    lines = [f"# Utility-net settings on the {LAYOUT} (validation; not a Fig. 5 environment)", "",
             f"Algorithm 2 with the paper's budgets, the shipped policy, trials "
             f"{', '.join(str(TRIAL_OFFSET + t) for t in range(args.trials))}, all three metrics; means over "
             "metrics and trials. Candidates: what the top-1 is chosen from (D_params without the last W_new).", "",
             "| setting | top-1 rank among ~100 candidates | top-1 percentile among them (share strictly below) | "
             "Spearman(mu, metric) | "
             + " | ".join(f"top-1 {m}" for m in METRICS) + " |", "|---" * (4 + len(METRICS)) + "|"]
    for s, x in summary.items():
        lines.append(f"| {s} | {x['top1_rank']:.1f} | {x['top1_percentile_among_candidates']:.1f} | {x['spearman']:.2f} | "
                     + " | ".join(f"{x['top1_by_metric'][m]:.1f}" for m in METRICS) + " |")
    (args.out / "validation.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
