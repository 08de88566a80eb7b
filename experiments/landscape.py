"""How the SPEC §8 oracle metrics are spread over the parameter box: the context of Fig. 5.

The oracle experiment asks whether ~100 judgements find a w at least as good as the best
Table II baseline. Whether that is hard depends on the landscape the controller makes: how
many w beat that baseline at all, which of the 7 numbers the metric follows, and how much a
single rendered episode (what one judgement sees) disagrees with the metric's mean over seeds.
This module measures that directly, with no preference model involved:

- ``samples`` parameters drawn uniformly from Table I's box (``p_W``, seeded), and the 9
  baselines, are each rendered on ``eval_seeds`` env seeds (those of trial ``trial`` of the
  oracle experiment, never a query seed), 5 agents x 500 steps: all three metrics per seed;
- optionally the top-1 w that each method of an oracle run returned after its last iteration
  (read from that run's ``cells/``), rendered on the same seeds, so its rank among uniform
  draws can be read off.

One ``OUT/<env>.npz`` per environment (written when it is done, so a stopped run resumes an
environment at a time), ``OUT/run.json`` (configuration and controller), the methods' top-1
in ``OUT/<env>__top1.npz`` (rendered again only when the oracle run's top-1 w change, e.g.
after its cells were rerun), and from them ``OUT/landscape.json``, ``landscape.md`` and
``landscape.png``.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import textwrap
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from sim import params as navparams

from .experiment import ENVIRONMENTS, ExperimentMismatch, eval_seeds, other_simulator, write_json, write_text
from .oracle import METRICS, ORACLE_AGENTS, ORACLE_STEPS, PairRenderer
from .report import LABELS
from .search import METHODS

LANDSCAPE_FORMAT = "prefnav-oracle-landscape"
VERSION = 1
BASELINE_NAMES = tuple(navparams.BASELINES)


@dataclass(frozen=True)
class LandscapeConfig:
    samples: int = 2000
    """Uniform draws from p_W per environment."""
    seed: int = 0
    """Seed of the uniform draws."""
    trial: int = 0
    """Whose fresh evaluation seeds to render on (those of this oracle-experiment trial)."""
    eval_seeds: int = 3
    """How many of them."""
    n_agents: int = ORACLE_AGENTS
    steps: int = ORACLE_STEPS
    chunk: int = 250
    """Parameters per batched rollout (bounds memory; results do not depend on it: every
    trajectory is independent of what else is in its rollout, see ``policies.policy.MIN_ACT_ROWS``)."""

    def __post_init__(self):
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise ValueError(f"{f.name} must be an integer, got {value!r}")
        for name in ("samples", "eval_seeds", "n_agents", "steps", "chunk"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.seed < 0 or self.trial < 0:
            raise ValueError("seed and trial must be >= 0")

    @property
    def seeds(self) -> list[int]:
        return eval_seeds(self.trial, self.eval_seeds)


def uniform_params(n: int, seed: int) -> np.ndarray:
    """``(n, 7)`` draws from Table I's uniform p_W."""
    return navparams.sample(np.random.default_rng([seed, 8]), int(n))


def method_top1(results_dir) -> list[dict]:
    """The top-1 w after the last iteration of every method cell of an oracle run."""
    out = []
    for path in sorted((Path(results_dir) / "cells").glob("*.json")):
        cell = json.loads(path.read_text())
        if "method" not in cell or not cell.get("iterations"):
            continue
        last = cell["iterations"][-1]
        out.append({"metric": cell["metric"], "env": cell["env"], "trial": cell["trial"],
                    "method": cell["method"], "queries": last["queries"], "w": last["top1_w"],
                    "top1_in_run": last["top1"]})
    return out


def render_metrics(renderer: PairRenderer, W: np.ndarray, seeds, chunk: int, progress=None) -> dict:
    """``{metric: (n, len(seeds))}``: every metric of every row of W on every seed."""
    from sim.trajectory import oracle_metrics

    out = {m: np.zeros((len(W), len(seeds))) for m in METRICS}
    for k, seed in enumerate(seeds):
        for lo in range(0, len(W), chunk):
            trajs = renderer.render(W[lo:lo + chunk], seed)
            for i, traj in enumerate(trajs):
                for m, v in oracle_metrics(traj).items():
                    if m in out:
                        out[m][lo + i, k] = v
            if progress is not None:
                progress(len(trajs))
    return out


def check_run(out_dir, config: LandscapeConfig, controller_id: dict) -> None:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    mine = {"format": LANDSCAPE_FORMAT, "version": VERSION, "config": dataclasses.asdict(config),
            "controller": controller_id}
    path = out / "run.json"
    if path.is_file():
        theirs = json.loads(path.read_text())
        if {k: theirs.get(k) for k in mine} != mine:
            raise ExperimentMismatch(f"{out} holds a landscape of another configuration or controller "
                                     f"({other_simulator(theirs.get('controller'), controller_id)}"
                                     f"{theirs.get('config')}, {theirs.get('controller')}); "
                                     f"use another directory or delete it")
    else:
        write_json(path, mine)


def _save_npz(path: Path, arrays: dict) -> None:
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)


def _tops_key(tops: list[dict]) -> str:
    blob = json.dumps([[t["metric"], t["method"], t["trial"], t["queries"], t["w"]] for t in tops])
    return hashlib.sha256(blob.encode()).hexdigest()


def _needs(out: Path, env: str, tops: list[dict]) -> tuple[bool, bool]:
    """Whether ``env`` still needs its uniform draws, and its methods' top-1 (``tops``) rendered."""
    top_path = out / f"{env}__top1.npz"
    need_tops = bool(tops) and (not top_path.is_file()
                                or str(load_env(out, env, "__top1")["key"]) != _tops_key(tops))
    return not (out / f"{env}.npz").is_file(), need_tops


def pending_trajectories(out_dir, envs, config: LandscapeConfig, results_dir=None) -> int:
    """How many trajectories :func:`run_landscape` will render (for a progress bar)."""
    tops = method_top1(results_dir) if results_dir else []
    total = 0
    for env in envs:
        mine = [t for t in tops if t["env"] == env]
        need_uniform, need_tops = _needs(Path(out_dir), env, mine)
        total += ((config.samples + len(BASELINE_NAMES)) * need_uniform + len(mine) * need_tops) * config.eval_seeds
    return total


def run_landscape(out_dir, *, controller, controller_id: dict, envs=ENVIRONMENTS,
                  config: LandscapeConfig | None = None, results_dir=None, progress=None,
                  worlds=None) -> list[str]:
    """Render every environment not yet in ``out_dir``; return the environments done now.

    Args:
        results_dir: an oracle-experiment folder whose methods' final top-1 w to place.
        progress: called with the number of trajectories just rendered.
    """
    config = config or LandscapeConfig()
    for e in envs:
        if e not in ENVIRONMENTS:
            raise ValueError(f"unknown environment {e!r}; choose from {', '.join(ENVIRONMENTS)}")
    check_run(out_dir, config, controller_id)
    out = Path(out_dir)
    W = uniform_params(config.samples, config.seed)
    B = np.stack([navparams.BASELINES[n] for n in BASELINE_NAMES])
    tops = method_top1(results_dir) if results_dir else []
    done = []
    for env in envs:
        path, top_path = out / f"{env}.npz", out / f"{env}__top1.npz"
        mine = [t for t in tops if t["env"] == env]
        key = _tops_key(mine)
        need_uniform, need_tops = _needs(out, env, mine)
        if not (need_uniform or need_tops):
            continue
        if worlds and env in worlds:
            world = worlds[env]
        else:
            from sim.bank import World

            world = World.named(env)
        renderer = PairRenderer(world, controller, n_agents=config.n_agents, steps=config.steps)
        if need_uniform:
            got = render_metrics(renderer, np.concatenate([W, B]), config.seeds, config.chunk, progress)
            arrays = {"W": W, "seeds": np.array(config.seeds)}
            for m in METRICS:
                arrays[f"uniform_{m}"] = got[m][:len(W)]
                arrays[f"baseline_{m}"] = got[m][len(W):]
            _save_npz(path, arrays)
        if need_tops:
            T = np.array([t["w"] for t in mine], dtype=np.float64).reshape(-1, navparams.DIM)
            got = render_metrics(renderer, T, config.seeds, config.chunk, progress)
            arrays = {"key": np.array(key), "results": np.array(str(results_dir)), "top1_w": T,
                      "top1_metric": np.array([t["metric"] for t in mine], dtype="U16"),
                      "top1_method": np.array([t["method"] for t in mine], dtype="U16"),
                      "top1_trial": np.array([t["trial"] for t in mine], dtype=np.int64),
                      "top1_queries": np.array([t["queries"] for t in mine], dtype=np.int64),
                      **{f"top1_{m}": got[m] for m in METRICS}}
            _save_npz(top_path, arrays)
        done.append(env)
    return done


# ------------------------------------------------------------------------------ analysis

def percentile_of(values: np.ndarray, x: float) -> float:
    """Percentage of ``values`` strictly below ``x`` plus half of those equal to it."""
    values = np.asarray(values, dtype=np.float64)
    return float(100.0 * (np.sum(values < x) + 0.5 * np.sum(values == x)) / len(values))


def single_seed_agreement(per_seed: np.ndarray, rng: np.random.Generator, n_pairs: int = 20_000) -> float | None:
    """How often one episode's comparison of two w (what one oracle judgement sees) agrees
    with the comparison of their means over the *other* seeds; random pairs of distinct rows,
    ties on either side left out. 1 without episode noise, 0.5 when episodes are pure noise.
    None when there is nothing to compare (one seed, or every w scores the same)."""
    n, s = per_seed.shape
    if n < 2 or s < 2:
        return None
    i = rng.integers(0, n, n_pairs)
    j = rng.integers(0, n, n_pairs)
    k = rng.integers(0, s, n_pairs)
    keep = i != j
    i, j, k = i[keep], j[keep], k[keep]
    rest = (per_seed.sum(axis=1)[:, None] - per_seed) / (s - 1)  # mean over the other seeds
    one = per_seed[i, k] - per_seed[j, k]
    others = rest[i, k] - rest[j, k]
    decided = (one != 0) & (others != 0)
    if not decided.any():
        return None
    return float(np.mean((one[decided] > 0) == (others[decided] > 0)))


def _finite(x) -> float | None:
    """JSON has no NaN: an undefined statistic is None."""
    return float(x) if x is not None and np.isfinite(x) else None


def analyse_env(data: dict) -> dict:
    """Per metric: the uniform distribution, the baselines' and methods' places in it."""
    W = data["W"]
    out = {}
    for m in METRICS:
        per_seed = data[f"uniform_{m}"]
        u = per_seed.mean(axis=1)
        base = data[f"baseline_{m}"].mean(axis=1)
        bi = int(np.argmax(base))
        best = float(base[bi])
        rho = {name: _finite(spearmanr(W[:, d], u).statistic) if np.ptp(u) > 0 else None
               for d, name in enumerate(navparams.NAMES)}
        entry = {
            "uniform": {"n": int(len(u)), "mean": float(u.mean()),
                        **{f"p{q}": float(np.percentile(u, q)) for q in (10, 50, 90, 99)},
                        "max": float(u.max())},
            "best_baseline": {"name": BASELINE_NAMES[bi], "value": best,
                              "percentile": percentile_of(u, best),
                              "uniform_at_least": int(np.sum(u >= best))},
            "baselines": {n: float(v) for n, v in zip(BASELINE_NAMES, base)},
            "spearman_with_w": rho,
            "single_seed_agreement": single_seed_agreement(per_seed, np.random.default_rng(0)),
            "seed_sd_over_spread": float(per_seed.std(axis=1, ddof=1).mean() / u.std())
            if per_seed.shape[1] > 1 and u.std() > 0 else None,
            "methods": {},
        }
        if "top1_metric" not in data:
            out[m] = entry
            continue
        mask = data["top1_metric"] == m
        present = set(data["top1_method"][mask].tolist())
        for method in [x for x in METHODS if x in present] + sorted(present - set(METHODS)):
            sel = mask & (data["top1_method"] == method)
            vals = data[f"top1_{m}"][sel].mean(axis=1)
            entry["methods"][method] = {
                "queries": int(data["top1_queries"][sel].max()),
                "trials": data["top1_trial"][sel].tolist(),
                "values": vals.tolist(),
                "percentiles": [percentile_of(u, v) for v in vals],
                "mean_percentile": float(np.mean([percentile_of(u, v) for v in vals])),
                "mean": float(vals.mean()),
            }
        out[m] = entry
    return out


def load_env(out_dir, env: str, part: str = "") -> dict:
    """``<env>.npz`` (uniform draws and baselines), with ``<env>__top1.npz`` merged in when
    it exists; ``part="__top1"`` reads that file alone."""
    out = Path(out_dir)
    names = [f"{env}{part}.npz"] + (["%s__top1.npz" % env] if not part else [])
    data: dict = {}
    for name in names:
        if (out / name).is_file():
            with np.load(out / name, allow_pickle=False) as z:
                data.update({k: z[k] for k in z.files})
    return data


def summarize(out_dir) -> dict:
    out = Path(out_dir)
    run = json.loads((out / "run.json").read_text())
    envs = [e for e in ENVIRONMENTS if (out / f"{e}.npz").is_file()]
    data = {env: load_env(out, env) for env in envs}
    results = sorted({str(d["results"]) for d in data.values() if "results" in d})
    # A top-1 file is stale when its oracle run's cells have changed since it was rendered.
    stale = [env for env, d in data.items() if "results" in d and (Path(str(d["results"])) / "cells").is_dir()
             and _tops_key([t for t in method_top1(str(d["results"])) if t["env"] == env]) != str(d["key"])]
    return {"format": LANDSCAPE_FORMAT, "version": VERSION, "config": run["config"],
            "controller": run["controller"], "results": ", ".join(results) or None, "envs": envs,
            "stale_top1": stale, "cells": {env: analyse_env(d) for env, d in data.items()}}


def _f(x: float | None, fmt: str = ".1f") -> str:
    return "—" if x is None or not np.isfinite(x) else format(x, fmt)


def landscape_markdown(summary: dict) -> str:
    cfg = summary["config"]
    ctrl = summary["controller"]
    lines = [
        "# Oracle metrics over the parameter box (context of Fig. 5)",
        "",
        f"Controller: {ctrl.get('kind')}"
        + (f" ({ctrl['checkpoint']} sha256 {str(ctrl.get('sha256', ''))[:12]}). " if ctrl.get("checkpoint") else ". ")
        +
        f"{cfg['samples']} w drawn uniformly from Table I's box (seed {cfg['seed']}) and the 9 Table II "
        f"baselines, each rendered on the {cfg['eval_seeds']} fresh evaluation seeds of oracle trial "
        f"{cfg['trial']} ({cfg['n_agents']} agents, {cfg['steps']} steps); a w's metric is its mean over them.",
        "",
        "- *best baseline's percentile*: share of uniform w below it (ties count half); *uniform ≥ it*: "
        "how many of them reach it.",
        "- *one-episode agreement*: how often the comparison of two random w on one episode (what one "
        "oracle judgement sees) agrees with the comparison of their means over the other seeds "
        "(1: episodes agree; 0.5: one episode says nothing). Pairs of random w differ more than "
        "the close pairs a search ends up comparing, so this is an upper bound for those.",
        "- *seed sd / spread*: mean sd over seeds of one w, over the sd of the means across w.",
        "",
        "| metric | env | uniform p50 / p90 / p99 / max | best baseline | its percentile | uniform ≥ it | "
        "one-episode agreement | seed sd / spread |",
        "|---|---|---|---|---|---|---|---|",
    ]
    cells = summary["cells"]
    for m in METRICS:
        for env in summary["envs"]:
            c = cells[env][m]
            u, bb = c["uniform"], c["best_baseline"]
            lines.append(f"| {m} | {env} | {_f(u['p50'])} / {_f(u['p90'])} / {_f(u['p99'])} / {_f(u['max'])} | "
                         f"`{bb['name']}` {_f(bb['value'])} | {bb['percentile']:.2f} | "
                         f"{bb['uniform_at_least']} of {u['n']} | {_f(c['single_seed_agreement'], '.3f')} | "
                         f"{_f(c['seed_sd_over_spread'], '.2f')} |")
    if any(cells[env][m]["methods"] for env in summary["envs"] for m in METRICS):
        stale = summary.get("stale_top1") or []
        lines += ["", f"Final top-1 w of each method of `{summary['results']}`, rendered on the same seeds: "
                  "its metric and its percentile among the uniform w (one per trial; mean percentile last)."
                  + (f" **Stale for {', '.join(stale)}**: that run's cells changed since; run "
                     "`prefnav landscape` with `--results` again." if stale else ""),
                  "", "| metric | env | method | queries | metric per trial | percentile per trial | mean percentile |",
                  "|---|---|---|---|---|---|---|"]
        for m in METRICS:
            for env in summary["envs"]:
                for method, x in cells[env][m]["methods"].items():
                    lines.append(f"| {m} | {env} | {LABELS.get(method, method)} | {x['queries']} | "
                                 + ", ".join(_f(v) for v in x["values"]) + " | "
                                 + ", ".join(f"{p:.1f}" for p in x["percentiles"])
                                 + f" | {x['mean_percentile']:.1f} |")
    lines += ["", "Spearman correlation of each number of w with the metric over the uniform draws "
              "(which knobs the metric follows):", "",
              "| metric | env | " + " | ".join(navparams.NAMES) + " |", "|---|---|" + "---|" * navparams.DIM]
    for m in METRICS:
        for env in summary["envs"]:
            rho = cells[env][m]["spearman_with_w"]
            lines.append(f"| {m} | {env} | " + " | ".join(_f(rho[n], "+.2f") for n in navparams.NAMES) + " |")
    return "\n".join(lines) + "\n"


def landscape_figure(summary: dict, out_dir, path) -> None:
    """Histogram per metric x environment; baselines as ticks, the best dotted, methods' top-1 as lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = summary["envs"]
    fig, axes = plt.subplots(len(METRICS), len(envs), figsize=(4.3 * len(envs) + 0.4, 3.0 * len(METRICS) + 0.7),
                             squeeze=False)
    colours = {"alg2": "C0", "random": "C1", "pairwisegp": "C2"}
    for j, env in enumerate(envs):
        data = load_env(out_dir, env)
        for i, m in enumerate(METRICS):
            ax = axes[i][j]
            c = summary["cells"][env][m]
            u = data[f"uniform_{m}"].mean(axis=1)
            # The left tails are long; what matters is the right one, where the best baseline sits.
            bb = c["best_baseline"]
            marked = [bb["value"]] + [v for x in c["methods"].values() for v in x["values"]]
            lo = min(float(np.percentile(u, 5)), min(marked))
            hi = max(float(u.max()), max(marked))
            ax.hist(u, bins=np.linspace(lo, hi, 50) if hi > lo else 10, color="0.75",
                    label=f"uniform w (n={len(u)})")
            for v in c["baselines"].values():
                ax.axvline(v, color="k", lw=0.6, alpha=0.35, ymax=0.12)
            ax.axvline(bb["value"], color="k", ls=":", lw=1.4, label="best Table II baseline")
            ax.annotate(f"{bb['name']} ({bb['percentile']:.1f}%)", (bb["value"], 0.95),
                        xycoords=("data", "axes fraction"), ha="right", va="top", fontsize=7, rotation=90)
            for method, x in c["methods"].items():
                for k, v in enumerate(x["values"]):
                    ax.axvline(v, color=colours.get(method, "C4"), lw=1.1, alpha=0.85,
                               label=f"{LABELS.get(method, method)} top-1" if k == 0 else None)
            if hi > lo:
                ax.set_xlim(lo - 0.03 * (hi - lo), hi + 0.03 * (hi - lo))
            ax.set_title(f"{m} · {env}", fontsize=10)
            if i == len(METRICS) - 1:
                ax.set_xlabel("metric (mean over seeds; from the 5th percentile)")
            if j == 0:
                ax.set_ylabel("uniform w")
            ax.grid(alpha=0.3)
    handles = {}
    for ax in axes.ravel():
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    # one environment makes a narrow figure: fewer legend columns, a wrapped title, and the
    # room both need reserved in inches (a fixed fraction cut them off at the sides)
    width, height = fig.get_size_inches()
    ncol = min(len(handles), max(2, 2 * len(envs)))
    fig.legend(list(handles.values()), list(handles), loc="lower center", ncol=ncol, fontsize=8, frameon=False)
    title = textwrap.fill(f"Oracle metrics of uniform w, the baselines (ticks) and each method's final top-1 "
                          f"(controller: {summary['controller'].get('kind')})", width=int(width * 11))
    fig.suptitle(title, fontsize=10)
    legend_rows = -(-len(handles) // ncol)
    fig.tight_layout(rect=(0, (0.1 + 0.2 * legend_rows) / height, 1, 1 - (0.1 + 0.2 * title.count("\n") + 0.2) / height))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_landscape_report(out_dir) -> dict:
    out = Path(out_dir)
    summary = summarize(out)
    write_json(out / "landscape.json", summary)
    write_text(out / "landscape.md", landscape_markdown(summary))
    if summary["envs"]:
        png = out / f".landscape.{os.getpid()}.tmp.png"
        landscape_figure(summary, out, png)
        os.replace(png, out / "landscape.png")
    return summary
