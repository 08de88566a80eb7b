"""How well Algorithm 2 ranks what it has collected, on a synthetic utility: no simulator.

The oracle experiment's Algorithm 2 cells keep every w they could have returned
(``final_candidates``); in most cells some of them beat the best baseline, but the top-1 by mu
ranks far down (the report's *top-1 rank*). This study asks whether our own choices for the
utility net (width, prior, learning rate; the paper fixes none of them) change that, on
ground truth that has nothing to do with the oracle's seeds or layouts:
:class:`preference.synthetic.QuadraticUtility`, judged with Bradley-Terry noise at a
temperature calibrated so that one judgement of a random pair agrees with the noiseless order
as often as one oracle episode agrees with the other seeds' mean (``--agreement``, 0.85;
the landscape's one-episode agreement is 0.74-0.85, so the default is its easiest end).

For each setting and seed, Algorithm 2 runs its 10 iterations of 10 queries with the paper's
N_update, N_sample and N_forward; at the end, over the w it could return: the true utility of
the returned top-1, its rank, the Spearman correlation of mu with the truth, and the regret
(best collected minus returned). Run from the repository root::

    python -m experiments.ranking_study --out out/ranking [--seeds 4] [--jobs 2]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from scipy.optimize import brentq
from scipy.special import expit
from scipy.stats import spearmanr

from sim import params as navparams

from preference.optimizer import PreferenceConfig, PreferenceOptimizer
from preference.selection import rank_of_best_scored
from preference.synthetic import QuadraticUtility, comparisons

#: The settings compared: the defaults, and one change of ours at a time.
SETTINGS = {
    "default": {},
    "prior_sigma=0.3": {"prior_sigma": 0.3},
    "prior_sigma=3": {"prior_sigma": 3.0},
    "hidden=16": {"hidden": (16,)},
    "lr=1e-3": {"lr": 1e-3},
    "pairing=stratified": {"pairing": "stratified"},
    "hidden=16+lr=1e-3": {"hidden": (16,), "lr": 1e-3},
}


def parse_settings(ap: argparse.ArgumentParser, text: str) -> list[str]:
    """``--settings`` as a list of :data:`SETTINGS` names; an unknown one is a usage error."""
    settings = [s for s in text.split(",") if s]
    bad = [s for s in settings if s not in SETTINGS]
    if bad:
        ap.error(f"unknown --settings {bad}; choose from {', '.join(SETTINGS)}")
    return settings


def calibrate_temperature(utility, agreement: float, rng: np.random.Generator, n: int = 20_000) -> float:
    """The Bradley-Terry temperature at which one judgement of a random pair of uniform w
    agrees with the noiseless order with probability ``agreement``."""
    d = np.abs(utility(navparams.sample(rng, n)) - utility(navparams.sample(rng, n)))
    return float(brentq(lambda t: float(np.mean(expit(d / t))) - agreement, 1e-3, 1e3))


def run_one(setting: str, seed: int, temperature: float, iterations: int) -> dict:
    import torch

    torch.set_num_threads(1)
    utility = QuadraticUtility()
    config = PreferenceConfig(**SETTINGS[setting])
    opt = PreferenceOptimizer(config, seed=seed)
    rng = np.random.default_rng([seed, 0xA11])
    t0 = time.perf_counter()
    for _ in range(iterations):
        pairs = opt.propose()
        w1 = np.stack([a for a, _ in pairs])
        w2 = np.stack([b for _, b in pairs])
        for win, lose in zip(*comparisons(utility, w1, w2, rng, temperature)):
            opt.record(win, lose)
        opt.advance()
    W, mu = opt.collected_params, opt.collected_mu
    u = utility(W)
    top, rank = rank_of_best_scored(mu, u)
    box = utility(navparams.sample(np.random.default_rng(12345), 20_000))
    return {"setting": setting, "seed": seed, "model": config.to_dict(), "top1_u": float(u[top]), "best_collected_u": float(u.max()),
            "regret": float(u.max() - u[top]), "top1_rank": rank,
            "n_collected": int(len(u)), "spearman_mu_u": float(spearmanr(mu, u).statistic),
            "top1_percentile_in_box": float(100 * np.mean(box < u[top])), "wall_s": time.perf_counter() - t0}


def summarize(rows: list[dict]) -> dict:
    out = {}
    for setting in SETTINGS:
        mine = [r for r in rows if r["setting"] == setting]
        if not mine:
            continue
        out[setting] = {k: {"mean": float(np.mean([r[k] for r in mine])), "sd": float(np.std([r[k] for r in mine], ddof=1))
                            if len(mine) > 1 else 0.0}
                        for k in ("top1_u", "best_collected_u", "regret", "top1_rank", "spearman_mu_u",
                                  "top1_percentile_in_box")}
        out[setting]["n"] = len(mine)
    return out


def markdown(doc: dict) -> str:
    lines = ["# Algorithm 2's ranking of what it collected, synthetic utility", "",
             f"QuadraticUtility, Bradley-Terry temperature {doc['temperature']:.3f} (one judgement of a random "
             f"pair agrees with the noiseless order {doc['agreement']:.2f} of the time); {doc['iterations']} "
             f"iterations of 10 queries, N_update 10,000, N_sample 3,500, N_forward 50; {doc['seeds']} seeds per "
             "setting; mean ± sd over seeds. Candidates: D_params without the last W_new (what best() ranks).", "",
             "| setting | true utility of top-1 | best collected | regret | top-1 rank | Spearman(mu, u) | "
             "top-1 percentile in the box |", "|---|---|---|---|---|---|---|"]
    for setting, x in doc["summary"].items():
        f = lambda k, p=2: f"{x[k]['mean']:.{p}f} ± {x[k]['sd']:.{p}f}"  # noqa: E731
        lines.append(f"| {setting} | {f('top1_u')} | {f('best_collected_u')} | {f('regret')} | {f('top1_rank', 1)} | "
                     f"{f('spearman_mu_u')} | {f('top1_percentile_in_box', 1)} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--agreement", type=float, default=0.85)
    ap.add_argument("--settings", default=",".join(SETTINGS))
    args = ap.parse_args(argv)
    settings = parse_settings(ap, args.settings)
    if args.seeds < 1 or args.jobs < 1 or args.iterations < 1 or not 0.5 < args.agreement < 1:
        ap.error("--seeds, --jobs, --iterations must be >= 1 and --agreement in (0.5, 1)")
    temperature = calibrate_temperature(QuadraticUtility(), args.agreement, np.random.default_rng(7))
    jobs = [(s, seed) for seed in range(args.seeds) for s in settings]
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    with ProcessPoolExecutor(args.jobs) as pool:
        rows = list(pool.map(run_one, *zip(*jobs), [temperature] * len(jobs), [args.iterations] * len(jobs)))
    doc = {"temperature": temperature, "agreement": args.agreement, "iterations": args.iterations,
           "seeds": args.seeds, "config_defaults": dataclasses.asdict(PreferenceConfig()),
           "settings": {s: SETTINGS[s] for s in settings}, "rows": rows, "summary": summarize(rows)}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "ranking.json").write_text(json.dumps(doc, indent=1))
    (args.out / "ranking.md").write_text(markdown(doc))
    print(markdown(doc))


if __name__ == "__main__":
    main()
