"""Speed of the preference model with the paper's hyperparameters (issue 4).

Measures, as medians over repeats:

* ``advance``: one ``PreferenceOptimizer.advance()`` on 100 recorded preferences with the
  default config (N_update = 10,000 Adam steps, then N_sample = 3,500 candidates x
  N_forward = 50 weight samples for W_new, then D_params scoring and the next queries).
  Target: under 3 s.
* ``fit_step``: one training step (loss, gradients, Adam) on 100 preferences. 10,000 of
  them are most of ``advance``.
* ``mean_std``: ``UtilityNet.mean_std`` over 3,500 w x 50 weight samples. Target: 0.5 s.
* ``pairwisegp_advance``: the comparison on the same 100 preferences, BoTorch's PairwiseGP
  fit (Laplace MLL) plus the choice of the next 10 queries by analytic EUBO over
  10 x 200 candidate pairs (``experiments.search.PairwiseGPSearch.advance``, as the oracle
  experiment runs it). Needs the ``bench`` extra; without it the row says ``skipped``.

Prints one JSON object per configuration per line and writes the same lines to
``benchmarks/results/preference_speed.jsonl``. Run from the repository root::

    python benchmarks/preference_speed.py [--repeats 3] [--only advance,pairwisegp_advance]

(``--only`` prints the chosen rows and leaves the results file alone.)
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from preference import PreferenceConfig, PreferenceOptimizer  # noqa: E402
from preference.synthetic import QuadraticUtility, comparisons  # noqa: E402
from sim import params as navparams  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "preference_speed.jsonl"


def _environment() -> dict:
    return {
        "cpu_count": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "openblas_threads_env": os.environ.get("OPENBLAS_NUM_THREADS"),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "torch": torch.__version__,
    }


def _timed(fn, repeats: int, per: int = 1) -> tuple[list[float], list[float]]:
    """Wall-clock and process CPU seconds of each of ``repeats`` calls, divided by ``per``.

    The work is single-threaded, so CPU time is what it costs on an idle core; wall time
    also counts waiting for the core when other jobs share the machine.
    """
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        fn()
        wall.append((time.perf_counter() - start) / per)
        cpu.append((time.process_time() - start_cpu) / per)
    return wall, cpu


def _record(name: str, timed, target_s: float | None, **fields) -> dict:
    wall, cpu = timed
    median = statistics.median(wall)
    row = {"benchmark": "preference_speed", "name": name, **fields,
           "repeats": len(wall), "median_s": round(median, 6), "min_s": round(min(wall), 6),
           "max_s": round(max(wall), 6), "median_cpu_s": round(statistics.median(cpu), 6),
           "load_avg_1min": round(os.getloadavg()[0], 2)}
    if target_s is not None:
        row["target_s"] = target_s
        row["meets_target"] = median < target_s
    return row


def _optimizer_with_preferences(n: int, seed: int = 0) -> PreferenceOptimizer:
    """Default-config optimizer with ``n`` synthetic Bradley-Terry judgements recorded."""
    opt = PreferenceOptimizer(PreferenceConfig(), seed=seed)
    rng = np.random.default_rng(seed)
    win, lose = comparisons(QuadraticUtility(), navparams.sample(rng, n),
                            navparams.sample(rng, n), rng, temperature=0.5)
    for w, l in zip(win, lose):
        opt.record(w, l)
    return opt


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="repeats of advance()")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch intra-op threads (the training loop runs on one core)")
    parser.add_argument("--only", default=None,
                        help="comma-separated rows to run (advance, fit_step, mean_std, "
                             "pairwisegp_advance); the results file is then not written")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    env = _environment()
    config = PreferenceConfig()
    names = ("advance", "fit_step", "mean_std", "pairwisegp_advance")
    only = set(names) if args.only is None else {n.strip() for n in args.only.split(",")}
    if only - set(names):
        parser.error(f"--only: unknown rows {sorted(only - set(names))}; choose from {', '.join(names)}")
    rows = []

    # advance(): every repeat starts from the same state, so each does identical work.
    opt = _optimizer_with_preferences(100)
    state = opt.state_dict()

    def advance_once():
        opt.load_state_dict(state)
        opt.advance()

    if "advance" in only:
        rows.append(_record("advance", _timed(advance_once, args.repeats), 3.0, n_preferences=100,
                            n_update=config.n_update, n_sample=config.n_sample,
                            n_forward=config.n_forward, hidden=list(config.hidden), **env))

    model = opt.model
    win, lose = opt.preferences
    if "fit_step" in only:
        steps = 1000
        timed = _timed(lambda: model.fit(win, lose, steps), 3, per=steps)
        rows.append(_record("fit_step", timed, None, n_preferences=100, steps_per_repeat=steps,
                            hidden=list(config.hidden), **env))

    if "mean_std" in only:
        candidates = navparams.sample(np.random.default_rng(1), config.n_sample)
        model.mean_std(candidates, config.n_forward, rng=0)  # warm-up
        timed = _timed(lambda: model.mean_std(candidates, config.n_forward, rng=0), 20)
        rows.append(_record("mean_std", timed, 0.5, n_points=config.n_sample,
                            n_forward=config.n_forward, hidden=list(config.hidden), **env))

    if "pairwisegp_advance" in only:
        rows.append(_pairwisegp_row(win, lose, config, args.repeats, env))

    lines = [json.dumps(row) for row in rows]
    for line in lines:
        print(line)
    if args.only is None:
        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        RESULTS.write_text("\n".join(lines) + "\n")
    return 0


def _pairwisegp_row(win, lose, config: PreferenceConfig, repeats: int, env: dict) -> dict:
    """PairwiseGP fit + EUBO choice of the next queries on the same preferences."""
    from experiments.search import PairwiseGPSearch, botorch_available

    fields = dict(n_preferences=len(win), n_query=config.n_query, n_top=config.n_top)
    if not botorch_available():
        return {"benchmark": "preference_speed", "name": "pairwisegp_advance", **fields,
                "skipped": "BoTorch not installed (pip install 'prefnav[bench]')", **env}
    import botorch

    def advance_once():
        gp = PairwiseGPSearch(config.n_query, n_top=config.n_top, seed=0)
        gp.record(win, lose)
        gp.advance()

    n_candidates = PairwiseGPSearch(config.n_query, n_top=config.n_top).n_candidates
    return _record("pairwisegp_advance", _timed(advance_once, repeats), None, **fields,
                   n_candidates=n_candidates, eubo_pairs=config.n_top * n_candidates,
                   botorch=botorch.__version__, **env)


if __name__ == "__main__":
    raise SystemExit(main())
