"""The oracle preference experiment (SPEC §8, the paper's Fig. 5), resumable cell by cell.

For every metric x environment x trial x method (a *cell*), a query strategy
(:mod:`experiments.search`) runs ``iterations`` iterations against the noiseless
:class:`~experiments.oracle.MetricOracle`:

1. the strategy proposes ``n_query`` pairs;
2. both sides of all pairs are rendered in one batched rollout, 5 agents, 500 steps, with one
   env seed (:func:`query_seed`), or with ``pair_seeds`` one per pair
   (:func:`pair_query_seeds`); the same seeds for every method and metric at that trial and
   iteration; the oracle prefers the higher metric;
3. the strategy records the judgements and updates itself (``advance``; timed as the
   method's compute per iteration, together with ``propose``);
4. its top-``top_k`` parameters (top-1 = the w it would return) are scored on *fresh* seeds
   (:func:`eval_seeds`: ``eval_seeds`` env seeds, never a query seed, the same for every
   method, metric and iteration of a trial): the metric of w is its mean total over them.

The 9 Table II baselines are scored on the same fresh seeds, once per environment and trial
(all three metrics come from the same trajectories).

Every finished cell is written to ``OUT/cells/`` at once; a rerun with the same
configuration and controller skips what is there, so a long run can be stopped and resumed.
``OUT/run.json`` holds the configuration and the controller's identity; a rerun with another
raises :class:`ExperimentMismatch`. :func:`experiments.report.write_report` turns the cells
into ``results.json``, ``table.md`` and ``figure.png``.
"""
from __future__ import annotations

import dataclasses
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim import params as navparams

from .oracle import METRICS, ORACLE_AGENTS, ORACLE_STEPS, MetricEvaluator, MetricOracle, PairRenderer
from preference.optimizer import PreferenceConfig
from .search import METHODS, make_method

ENVIRONMENTS = ("structured", "unstructured", "mixed")
"""The three evaluation environments of SPEC §6/§8."""
RUN_FORMAT = "prefnav-oracle-run"
CELL_FORMAT = "prefnav-oracle-cell"
VERSION = 1


class ExperimentMismatch(ValueError):
    """``OUT`` already holds cells of another configuration or controller."""


@dataclass(frozen=True)
class ExperimentConfig:
    """Budgets of the oracle experiment; the defaults are the paper's (SPEC §7-8)."""

    iterations: int = 10
    """Iterations per trial (10 x 10 queries = 100)."""
    n_query: int = 10
    """Queries per iteration; Algorithm 2's N_query and N_top (both 10 in the paper)."""
    n_update: int = 10_000
    """Algorithm 2's N_update."""
    n_sample: int = 3_500
    """Algorithm 2's N_sample."""
    n_forward: int = 50
    """Algorithm 2's N_forward."""
    n_agents: int = ORACLE_AGENTS
    """Agents per rendered environment (SPEC §8: 5)."""
    steps: int = ORACLE_STEPS
    """Steps per trajectory (SPEC §8: 500)."""
    eval_seeds: int = 3
    """Fresh env seeds each evaluated w is scored on (mean of the totals; ours)."""
    top_k: int = 10
    """Size of the top set whose mean metric is reported (the paper's top-10)."""
    random_l2: float = 0.1
    """L2 penalty of random search's Bradley-Terry MLE (ours)."""
    gp_candidates: int = 200
    """Uniform candidates per top-mean point in PairwiseGP's EUBO search (ours)."""
    pair_seeds: bool = True
    """True: every pair of an iteration is rendered from its own env seed
    (:func:`pair_query_seeds`), as the study server renders a round, so no one episode decides
    a whole iteration; False: all pairs of an iteration share one (:func:`query_seed`), as every
    run before ``experiments/results/oracle/`` was made. Either way both sides of a pair share theirs
    (SPEC §8)."""

    def __post_init__(self):
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.type == "int" and (isinstance(value, bool) or not isinstance(value, (int, np.integer))):
                raise ValueError(f"{f.name} must be an integer, got {value!r}")
        for name in ("iterations", "n_update", "n_sample", "n_forward", "n_agents", "steps",
                     "eval_seeds", "top_k", "gp_candidates"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.n_query < 2:
            raise ValueError(f"n_query must be >= 2, got {self.n_query}")
        if self.iterations >= 1000:
            raise ValueError("iterations must be < 1000 (query seeds are 1000 * trial + iteration)")
        if not isinstance(self.pair_seeds, bool):
            raise ValueError(f"pair_seeds must be a boolean, got {self.pair_seeds!r}")
        if self.pair_seeds and self.n_query >= 1000:
            raise ValueError("n_query must be < 1000 with pair_seeds (see pair_query_seeds)")
        if not self.random_l2 > 0:
            raise ValueError(f"random_l2 must be > 0, got {self.random_l2}")
        # Fail here, not in the middle of a run, on what PreferenceConfig rejects.
        self.preference_config()

    def preference_config(self) -> PreferenceConfig:
        return PreferenceConfig(n_query=self.n_query, n_top=self.n_query, n_update=self.n_update,
                                n_sample=max(self.n_sample, self.n_query), n_forward=self.n_forward,
                                n_iterations=self.iterations)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "ExperimentConfig":
        """The config of a stored ``run.json``; a key it predates takes the behaviour of the code
        that wrote it: :data:`PREDATED` where the default has changed since, else the default."""
        return cls(**{**PREDATED, **data})

    def query_seeds(self, trial: int, iteration: int):
        """The env seed(s) of one iteration's queries: one int shared by all pairs, or with
        ``pair_seeds`` one per pair."""
        if self.pair_seeds:
            return pair_query_seeds(trial, iteration, self.n_query)
        return query_seed(trial, iteration)


PREDATED = {"pair_seeds": False}
"""Settings of a ``run.json`` written before the key existed, where today's default differs
(``pair_seeds`` came in, off, and was turned on later)."""


def query_seed(trial: int, iteration: int) -> int:
    """Env seed of all queries of one iteration of one trial."""
    return 1000 * int(trial) + int(iteration)


def pair_query_seeds(trial: int, iteration: int, n: int) -> list[int]:
    """One env seed per pair of one iteration (``pair_seeds``): ``10_000_000 * (trial + 1) +
    1000 * iteration + j``, disjoint across trials, iterations and pairs, and from every
    :func:`query_seed` and :func:`eval_seeds` (all below 10,000,000)."""
    base = 10_000_000 * (int(trial) + 1) + 1000 * int(iteration)
    return [base + j for j in range(int(n))]


def eval_seeds(trial: int, n: int) -> list[int]:
    """The fresh env seeds of one trial (disjoint from every :func:`query_seed`)."""
    return [1_000_000 + 1000 * int(trial) + k for k in range(int(n))]


def cell_name(metric: str, env: str, trial: int, method: str) -> str:
    return f"{metric}__{env}__t{int(trial)}__{method}.json"


def baselines_name(env: str, trial: int) -> str:
    return f"baselines__{env}__t{int(trial)}.json"


def write_text(path: Path, text: str) -> None:
    """Write ``text`` atomically (a per-process temporary file, then a rename), so several
    processes may share one output directory and a stopped run leaves no torn file."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def write_json(path: Path, data) -> None:
    """Write ``data`` as JSON atomically (:func:`write_text`)."""
    write_text(path, json.dumps(data, indent=1))


# ---------------------------------------------------------------------- one cell

def run_baselines(evaluator: MetricEvaluator) -> dict[str, dict[str, float]]:
    """Every SPEC §8 metric of every Table II baseline on the evaluator's seeds."""
    names = list(navparams.BASELINES)
    values = evaluator.metrics(np.stack([navparams.BASELINES[n] for n in names]))
    return {n: {m: float(values[m][i]) for m in METRICS} for i, n in enumerate(names)}


def run_trial(method: str, metric: str, renderer: PairRenderer, evaluator: MetricEvaluator,
              trial: int, config: ExperimentConfig, progress=None, env: str | None = None,
              preference_config: PreferenceConfig | None = None) -> dict:
    """One cell: ``config.iterations`` iterations of ``method`` against the ``metric`` oracle.

    ``preference_config``: Algorithm 2's whole config, instead of ``config.preference_config()``
    (the budgets of ``config``, the net's default settings); an Algorithm 2 cell records the
    one it ran with under ``model``.

    Returns a JSON-ready dict with one row per iteration: ``queries`` (judgements so far),
    ``top1`` and ``top10_mean`` (metric on the fresh seeds), ``top1_w``, and the seconds
    spent in the method (``compute_s``: propose + advance), in rendering and judging
    (``query_s``) and in evaluation (``eval_s``).
    """
    oracle = MetricOracle(metric)
    pref = preference_config or config.preference_config()
    strategy = make_method(method, pref, seed=trial,
                           random_l2=config.random_l2, gp_candidates=config.gp_candidates)
    rows = []
    queries = 0
    for it in range(config.iterations):
        t0 = time.perf_counter()
        pairs = strategy.propose()
        t_propose = time.perf_counter() - t0
        t0 = time.perf_counter()
        tie_rng = np.random.default_rng([int(trial), it, 0x71E])
        win, lose, _ = renderer.judge(oracle, pairs, config.query_seeds(trial, it), rng=tie_rng)
        t_query = time.perf_counter() - t0
        strategy.record(win, lose)
        queries += len(win)
        t0 = time.perf_counter()
        strategy.advance()
        t_advance = time.perf_counter() - t0
        top = strategy.top(config.top_k)
        t0 = time.perf_counter()
        values = evaluator.metric(top, metric)
        t_eval = time.perf_counter() - t0
        rows.append({
            "iteration": it + 1,
            "queries": queries,
            "top1": float(values[0]),
            "top10_mean": float(values.mean()),
            "top_k": int(len(values)),
            "top1_w": top[0].tolist(),
            "compute_s": t_propose + t_advance,
            "query_s": t_query,
            "eval_s": t_eval,
        })
        if progress is not None:
            progress(1)
    cell = {"format": CELL_FORMAT, "version": VERSION, "metric": metric, "env": env or renderer.layout,
            "trial": int(trial), "method": method, "query_seeds":
                [config.query_seeds(trial, it) for it in range(config.iterations)],
            "eval_seeds": list(evaluator.seeds), "iterations": rows, "machine": machine_identity()}
    if method == "alg2":
        cell["model"] = pref.to_dict()
    if hasattr(strategy, "candidates"):
        # Whether a shortfall is in what the method collected or in how it ranked it: every
        # w it could have returned at the end, its own score and its metric on the fresh seeds.
        t0 = time.perf_counter()
        W, score = strategy.candidates()
        cell["final_candidates"] = {"w": W.tolist(), "score": np.asarray(score, float).tolist(),
                                    "metric": evaluator.metric(W, metric).tolist(),
                                    "eval_s": time.perf_counter() - t0}
    return cell


# ---------------------------------------------------------------------- the grid

def plan(metrics, envs, trials: int, methods) -> list[tuple[str, int, str, str]]:
    """All cells ``(env, trial, metric, method)`` in run order (an environment at a time)."""
    return [(env, t, metric, method) for env in envs for t in range(int(trials))
            for metric in metrics for method in methods]


def machine_identity() -> dict:
    """What can make a rerun round differently: the CPU (its vector extensions choose torch's and
    numpy's kernels), the thread count and the library versions. A folder's cells are exact
    reruns of each other only on one machine; each cell records the one it was made on."""
    import platform

    import torch

    fields: dict[str, str] = {}
    try:  # Linux: the CPU's model name and flags (the first core's; all cores are alike)
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            fields.setdefault(key.strip(), value.strip())
    except OSError:
        pass
    return {"cpu": fields.get("model name") or platform.processor() or "unknown", "arch": platform.machine(),
            "avx512": "avx512f" in fields.get("flags", "").split(), "torch": torch.__version__,
            "numpy": np.__version__, "threads": torch.get_num_threads()}


def controller_identity(controller, checkpoint: Path | None = None, sha256: str | None = None) -> dict:
    """What a folder of results records about what rendered it: the controller (for a policy its
    checkpoint's file name and SHA-256) and the simulator (``sim.version.source_digest``), so that
    it is never resumed, or replayed, with another."""
    from sim.version import source_digest

    if checkpoint is None:
        return {"kind": "scripted", "simulator": source_digest()}
    if not sha256:
        raise ValueError("a policy's identity needs its checkpoint's SHA-256")
    return {"kind": "policy", "checkpoint": Path(checkpoint).name, "sha256": sha256, "name": controller.name,
            "simulator": source_digest()}


def other_simulator(theirs, mine: dict) -> str:
    """``"made on another simulator (...); "`` when the stored controller identity names another
    simulator than ``mine`` (or none: it predates the key), else ``""``: the reason a rerun
    after editing ``sim/`` is refused, said first."""
    theirs = theirs if isinstance(theirs, dict) else {}
    if theirs.get("simulator") == mine.get("simulator"):
        return ""
    return (f"made on another simulator (sim/ digest {theirs.get('simulator') or 'not recorded: an older folder'}, "
            f"this one {mine.get('simulator')}); ")


OPTION_OF = {"pair_seeds": {True: "--pair-seeds", False: "--iteration-seed"}}
"""The ``prefnav oracle`` flag that gives each value of a boolean setting."""


def settings_differ(theirs, mine: dict) -> str:
    """``"it ran with pair_seeds=False (--iteration-seed), this with True; "`` for each setting
    that differs, so the flag that would match the folder is said first; ``""`` when none does."""
    if not isinstance(theirs, dict):
        return ""
    parts = []
    for key in sorted(theirs.keys() & mine.keys()):
        if theirs[key] != mine[key]:
            flag = OPTION_OF.get(key, {}).get(theirs[key])
            parts.append(f"it ran with {key}={theirs[key]}{f' ({flag})' if flag else ''}, this with {mine[key]}")
    return "".join(p + "; " for p in parts)


def check_run(out_dir, config: ExperimentConfig, controller_id: dict) -> None:
    """Write ``out_dir/run.json``, or check that the one there is of this config and controller.

    Raises:
        ExperimentMismatch: it is not.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    run_file = out / "run.json"
    mine = {"format": RUN_FORMAT, "version": VERSION, "config": config.to_dict(),
            "controller": controller_id}
    if run_file.is_file():
        theirs = json.loads(run_file.read_text())
        their_config = theirs.get("config")
        if isinstance(their_config, dict) and their_config:
            try:  # a folder from before a config key was added ran as from_dict says (PREDATED)
                their_config = ExperimentConfig.from_dict(their_config).to_dict()
            except (TypeError, ValueError):
                pass
        if their_config != mine["config"] or theirs.get("controller") != mine["controller"]:
            raise ExperimentMismatch(
                f"{out} holds results of another run ({other_simulator(theirs.get('controller'), controller_id)}"
                f"{settings_differ(their_config, mine['config'])}"
                f"config {theirs.get('config')}, controller {theirs.get('controller')}); use another output "
                "directory or delete it")
    else:
        write_json(run_file, mine)


def cell_is_current(path: Path, model: dict | None = None) -> bool:
    """Whether a finished cell file was made by this code: an Algorithm 2 cell without
    ``final_candidates`` predates the rule that the last W_new is not returned, and one whose
    ``model`` is not ``model`` (when given) ran other net settings; either is run again rather
    than reported beside new ones."""
    if not path.is_file():
        return False
    if path.name.endswith("__alg2.json"):
        try:
            cell = json.loads(path.read_text())
        except ValueError:
            return False
        return alg2_cell_is_current(cell, model)
    return True


def alg2_cell_is_current(cell: dict, model: dict | None = None) -> bool:
    """An Algorithm 2 cell of this code (it keeps ``final_candidates``), and of the net
    settings ``model`` when given."""
    if "final_candidates" not in cell:
        return False
    # Cells from before PreferenceConfig.pairing existed drew their queries independently.
    stored = {"pairing": "independent", **cell["model"]} if isinstance(cell.get("model"), dict) else None
    return model is None or stored == model


def pending(out_dir, metrics, envs, trials: int, methods, model: dict | None = None) -> list[tuple[str, int, str, str]]:
    """The cells of the plan that ``out_dir`` does not have yet (or has from older code, or,
    with ``model``, from other Algorithm 2 net settings)."""
    cells = Path(out_dir) / "cells"
    return [c for c in plan(metrics, envs, trials, methods)
            if not cell_is_current(cells / cell_name(c[2], c[0], c[1], c[3]), model)]


def run_experiment(out_dir, *, metrics=METRICS, envs=ENVIRONMENTS, trials: int = 3,
                   methods=("alg2", "random"), controller, controller_id: dict,
                   config: ExperimentConfig | None = None, progress=None, worlds=None) -> list[str]:
    """Run every missing cell of ``metrics x envs x trials x methods`` into ``out_dir/cells``.

    Args:
        controller: the policy (or scripted controller) every trajectory is rendered with.
        controller_id: JSON-ready identity of it (kind, checkpoint hash, simulator digest) kept in ``run.json``.
        progress: called as ``progress(n_iterations_done, description)``.
        worlds: optional ``{env: World}`` (tests pass prebuilt ones); built on demand otherwise.
    Returns:
        The names of the cell files written by this call.

    Raises:
        ExperimentMismatch: ``out_dir`` holds a run of another configuration or controller.
    """
    config = config or ExperimentConfig()
    for m in metrics:
        if m not in METRICS:
            raise ValueError(f"unknown metric {m!r}; choose from {', '.join(METRICS)}")
    for e in envs:
        if e not in ENVIRONMENTS:
            raise ValueError(f"unknown environment {e!r}; choose from {', '.join(ENVIRONMENTS)}")
    for m in methods:
        if m not in METHODS:
            raise ValueError(f"unknown method {m!r}; choose from {', '.join(METHODS)}")
    out = Path(out_dir)
    cells = out / "cells"
    cells.mkdir(parents=True, exist_ok=True)
    check_run(out, config, controller_id)
    model = config.preference_config().to_dict()
    todo = pending(out, metrics, envs, trials, methods, model)
    worlds = dict(worlds or {})
    written = []
    for env in envs:
        for trial in range(int(trials)):
            mine = [c for c in todo if c[0] == env and c[1] == trial]
            base_file = cells / baselines_name(env, trial)
            if not mine and base_file.is_file():
                continue
            if env not in worlds:
                from sim.bank import World

                worlds[env] = World.named(env)
            renderer = PairRenderer(worlds[env], controller, n_agents=config.n_agents, steps=config.steps)
            evaluator = MetricEvaluator(renderer, eval_seeds(trial, config.eval_seeds))
            if not base_file.is_file():
                t0 = time.perf_counter()
                base = run_baselines(evaluator)
                write_json(base_file, {"format": CELL_FORMAT, "version": VERSION, "env": env,
                                        "trial": trial, "eval_seeds": evaluator.seeds,
                                        "baselines": base, "eval_s": time.perf_counter() - t0,
                                        "machine": machine_identity()})
                written.append(base_file.name)
            for _, _, metric, method in mine:
                name = cell_name(metric, env, trial, method)
                if cell_is_current(cells / name, model):
                    continue  # another process on the same folder finished it meanwhile
                desc = f"{metric}/{env}/t{trial}/{method}"

                def tick(n, desc=desc):
                    if progress is not None:
                        progress(n, desc)

                tick(0)
                t0 = time.perf_counter()
                cell = run_trial(method, metric, renderer, evaluator, trial, config, progress=tick,
                                 env=env)
                cell["wall_s"] = time.perf_counter() - t0
                write_json(cells / name, cell)
                written.append(name)
    return written
