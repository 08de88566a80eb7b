"""``prefnav oracle``: the oracle preference experiment of SPEC §8 (Fig. 5).

Bad options are reported as :class:`typer.BadParameter` naming the option (exit code 2).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from prefnav_cli.out_paths import out_dir

app = typer.Typer(add_completion=False)

_METRICS = ("waypointDist", "social", "mixed")
_ENVS = ("structured", "unstructured", "mixed")
_METHODS = ("alg2", "random", "pairwisegp")


def _choice(value: str, allowed: tuple[str, ...], what: str) -> list[str]:
    if value == "all":
        return list(allowed)
    items = [v.strip() for v in value.split(",") if v.strip()]
    bad = [v for v in items if v not in allowed]
    if not items or bad:
        raise typer.BadParameter(f"unknown {what} {', '.join(map(repr, bad)) or repr(value)}; "
                                 f"choose from {', '.join(allowed)}, a comma-separated list, or all")
    return list(dict.fromkeys(items))


def _metric_cb(value: str) -> list[str]:
    return _choice(value, _METRICS, "metric")


def _env_cb(value: str) -> list[str]:
    return _choice(value, _ENVS, "environment")


def _methods_cb(value: Optional[str]) -> Optional[list[str]]:
    return None if value is None else _choice(value, _METHODS, "method")


def _controller_cb(value: Optional[str]) -> Optional[str]:
    if value is not None and value not in ("policy", "scripted"):
        raise typer.BadParameter(f"{value!r} is not a controller; choose policy or scripted")
    return value


def pick_controller(kind: Optional[str], policy: Optional[Path]):
    """``(controller, identity, message)``; policy when asked or when the checkpoint exists.

    The identity names the simulator too (``sim.version.source_digest``), so that a folder of
    results is never resumed on another simulator."""
    from policies import DEFAULT_CHECKPOINT
    from experiments.experiment import controller_identity

    path = Path(policy) if policy is not None else DEFAULT_CHECKPOINT
    if kind is None:
        kind = "policy" if path.is_file() else "scripted"
        reason = (f"checkpoint {path} found" if kind == "policy"
                  else f"no checkpoint at {path}; pass --controller policy --policy PATH for a trained one")
    else:
        reason = "--controller " + kind
    if kind == "scripted":
        from sim.scripted import ScriptedController

        controller = ScriptedController()
        return controller, controller_identity(controller), f"controller: scripted ({reason})"
    from policies import PolicyLoadError, load_policy
    from policies.policy import file_sha256

    try:
        pol = load_policy(path)
    except PolicyLoadError as exc:
        raise typer.BadParameter(str(exc), param_hint="'--controller' / '--policy'") from None
    return pol, controller_identity(pol, path, file_sha256(path)), f"controller: policy {path} ({reason})"


_FOLDER_KINDS = {"prefnav-oracle-run": "an oracle experiment (prefnav oracle)",
                 "prefnav-oracle-landscape": "a landscape (prefnav landscape)"}


def _check_folder_kind(out: Path, wanted: str) -> None:
    """Refuse an ``--out`` whose run.json is of the other command (or no run.json of ours), before
    anything is read or written there: the two commands' folders hold different files."""
    run_file = out / "run.json"
    if not run_file.is_file():
        return
    try:
        kind = json.loads(run_file.read_text()).get("format")
    except (OSError, ValueError, AttributeError):
        kind = None
    if kind != wanted:
        what = _FOLDER_KINDS.get(kind, "no run.json of prefnav oracle or landscape")
        raise typer.BadParameter(f"{out} holds {what}, not {_FOLDER_KINDS[wanted]}", param_hint="'--out'")


@app.command()
def oracle(
    out: Annotated[Path, typer.Option("--out", callback=out_dir, help="Directory for cells/, results.json, table.md, figure.png.")],
    metric: Annotated[str, typer.Option("--metric", callback=_metric_cb,
                                        help="waypointDist, social, mixed (comma list) or all.")] = "all",
    env: Annotated[str, typer.Option("--env", callback=_env_cb,
                                     help="structured, unstructured, mixed (comma list) or all.")] = "all",
    trials: Annotated[int, typer.Option("--trials", min=1, help="Trials (seeds 0..N-1) per cell.")] = 3,
    iterations: Annotated[int, typer.Option("--iterations", min=1, max=999,
                                            help="Iterations of --n-query queries each.")] = 10,
    controller: Annotated[Optional[str], typer.Option(
        "--controller", callback=_controller_cb,
        help="policy or scripted; default: policy when the checkpoint exists, else scripted.")] = None,
    policy: Annotated[Optional[Path], typer.Option(
        "--policy", help="Policy checkpoint (default: policies/checkpoints/adaptable.pt).")] = None,
    methods: Annotated[Optional[str], typer.Option(
        "--methods", callback=_methods_cb,
        help="alg2, random, pairwisegp (comma list) or all; default alg2,random plus pairwisegp "
             "when BoTorch (the bench extra) is installed.")] = None,
    n_query: Annotated[int, typer.Option("--n-query", min=2, help="Queries per iteration (N_query = N_top).")] = 10,
    n_update: Annotated[int, typer.Option("--n-update", min=1, help="Algorithm 2's N_update.")] = 10_000,
    n_sample: Annotated[int, typer.Option("--n-sample", min=2, help="Algorithm 2's N_sample.")] = 3_500,
    n_forward: Annotated[int, typer.Option("--n-forward", min=1, help="Algorithm 2's N_forward.")] = 50,
    agents: Annotated[int, typer.Option("--agents", min=1, max=20, help="Agents per environment (SPEC §8: 5; every evaluation layout holds 20).")] = 5,
    steps: Annotated[int, typer.Option("--steps", min=1, help="Steps per trajectory (SPEC §8: 500).")] = 500,
    eval_seeds: Annotated[int, typer.Option("--eval-seeds", min=1,
                                            help="Fresh env seeds each evaluated w is scored on.")] = 3,
    pair_seeds: Annotated[bool, typer.Option(
        "--pair-seeds/--iteration-seed",
        help="Render every query pair from its own env seed, as the study server does (the default), "
             "or all pairs of an iteration from one (how the oracle runs before the one of record, experiments/results/oracle/, were made).")] = True,
    threads: Annotated[int, typer.Option("--threads", min=1, help="torch threads.")] = 1,
    report_only: Annotated[bool, typer.Option("--report-only",
                                              help="Only rebuild results.json/table.md/figure.png from OUT/cells.")] = False,
) -> None:
    """Run Algorithm 2 (and the comparisons) against the SPEC §8 metric oracle; resumable."""
    from experiments.experiment import (RUN_FORMAT, ExperimentConfig, ExperimentMismatch, check_run, pending,
                                       run_experiment)
    from experiments.report import write_report
    from experiments.search import botorch_available

    _check_folder_kind(out, RUN_FORMAT)
    if report_only:
        if not (out / "run.json").is_file():
            raise typer.BadParameter(f"no experiment in {out} (no run.json)", param_hint="'--out'")
        results = write_report(out)
        typer.echo(f"wrote {out}/results.json, table.md, figure.png ({len(results['cells'])} cells)")
        return

    if methods is None:
        methods = ["alg2", "random"] + (["pairwisegp"] if botorch_available() else [])
        if "pairwisegp" not in methods:
            typer.echo("BoTorch is not installed (pip install 'prefnav[bench]'): PairwiseGP skipped", err=True)
    elif "pairwisegp" in methods and not botorch_available():
        raise typer.BadParameter("pairwisegp needs BoTorch: pip install 'prefnav[bench]'",
                                 param_hint="'--methods'")
    try:
        config = ExperimentConfig(iterations=iterations, n_query=n_query, n_update=n_update,
                                  n_sample=max(n_sample, n_query), n_forward=n_forward,
                                  n_agents=agents, steps=steps, eval_seeds=eval_seeds, pair_seeds=pair_seeds)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="the budget options") from None

    import torch
    from tqdm import tqdm

    torch.set_num_threads(threads)
    ctrl, ident, message = pick_controller(controller, policy)
    typer.echo(message, err=True)
    try:
        check_run(out, config, ident)
    except ExperimentMismatch as exc:
        raise typer.BadParameter(str(exc), param_hint="'--out'") from None
    n_cells = len(metric) * len(env) * trials * len(methods)
    n_todo = len(pending(out, metric, env, trials, methods))
    typer.echo(f"{n_todo} of {n_cells} cells to run ({', '.join(methods)}), {iterations} iterations each",
               err=True)
    bar = tqdm(total=n_todo * iterations, unit="it", desc="oracle", file=sys.stderr, dynamic_ncols=True)

    def progress(n, desc):
        bar.set_postfix_str(desc, refresh=False)
        bar.update(n)

    try:
        run_experiment(out, metrics=metric, envs=env, trials=trials, methods=methods, controller=ctrl,
                       controller_id=ident, config=config, progress=progress)
    except ExperimentMismatch as exc:
        raise typer.BadParameter(str(exc), param_hint="'--out'") from None
    finally:
        bar.close()
    results = write_report(out)
    typer.echo(f"wrote {out / 'results.json'}, {out / 'table.md'}, {out / 'figure.png'}")
    ch = results.get("checks") or {}
    if ch:
        b = ch["alg2_ge_best_baseline"]
        line = f"at {ch['budget']} queries: Algorithm 2 top-1 >= best baseline in {b['count']}/{b['of']} cells"
        if "alg2_ge_random" in ch:
            line += f"; >= random search in {ch['alg2_ge_random']['count']}/{ch['alg2_ge_random']['of']}"
        if "alg2_ge_pairwisegp" in ch:
            line += f"; >= PairwiseGP in {ch['alg2_ge_pairwisegp']['count']}/{ch['alg2_ge_pairwisegp']['of']}"
        typer.echo(line)


@app.command()
def landscape(
    out: Annotated[Path, typer.Option("--out", callback=out_dir, help="Directory for <env>.npz, landscape.json/.md/.png.")],
    env: Annotated[str, typer.Option("--env", callback=_env_cb,
                                     help="structured, unstructured, mixed (comma list) or all.")] = "all",
    samples: Annotated[int, typer.Option("--samples", min=1, help="Uniform w per environment.")] = 2000,
    seed: Annotated[int, typer.Option("--seed", min=0, help="Seed of the uniform draws.")] = 0,
    trial: Annotated[int, typer.Option("--trial", min=0,
                                       help="Render on the fresh evaluation seeds of this oracle trial.")] = 0,
    eval_seeds: Annotated[int, typer.Option("--eval-seeds", min=1, help="How many of them.")] = 3,
    results: Annotated[Optional[Path], typer.Option(
        "--results", help="An oracle-experiment folder: place its methods' final top-1 w too.")] = None,
    controller: Annotated[Optional[str], typer.Option(
        "--controller", callback=_controller_cb,
        help="policy or scripted; default: policy when the checkpoint exists, else scripted.")] = None,
    policy: Annotated[Optional[Path], typer.Option(
        "--policy", help="Policy checkpoint (default: policies/checkpoints/adaptable.pt).")] = None,
    agents: Annotated[int, typer.Option("--agents", min=1, max=20, help="Agents per environment (SPEC §8: 5; every evaluation layout holds 20).")] = 5,
    steps: Annotated[int, typer.Option("--steps", min=1, help="Steps per trajectory (SPEC §8: 500).")] = 500,
    threads: Annotated[int, typer.Option("--threads", min=1, help="torch threads.")] = 1,
    report_only: Annotated[bool, typer.Option("--report-only",
                                              help="Only rebuild landscape.json/.md/.png from OUT.")] = False,
) -> None:
    """Spread of the oracle metrics over uniform w, with the baselines and each method's top-1 placed in it."""
    from experiments.experiment import ExperimentMismatch
    from experiments.landscape import (LANDSCAPE_FORMAT, LandscapeConfig, pending_trajectories, run_landscape,
                                      write_landscape_report)

    _check_folder_kind(out, LANDSCAPE_FORMAT)
    if report_only:
        if not (out / "run.json").is_file():
            raise typer.BadParameter(f"no landscape in {out} (no run.json)", param_hint="'--out'")
        summary = write_landscape_report(out)
        typer.echo(f"wrote {out}/landscape.json, landscape.md, landscape.png ({len(summary['envs'])} environments)")
        return
    if results is not None and not (results / "cells").is_dir():
        raise typer.BadParameter(f"{results} is not an oracle-experiment folder (no cells/)", param_hint="'--results'")
    config = LandscapeConfig(samples=samples, seed=seed, trial=trial, eval_seeds=eval_seeds,
                             n_agents=agents, steps=steps)

    import torch
    from tqdm import tqdm

    torch.set_num_threads(threads)
    ctrl, ident, message = pick_controller(controller, policy)
    typer.echo(message, err=True)
    total = pending_trajectories(out, env, config, results)
    bar = tqdm(total=total, unit="traj", desc="landscape", file=sys.stderr, dynamic_ncols=True)
    try:
        run_landscape(out, controller=ctrl, controller_id=ident, envs=env, config=config,
                      results_dir=results, progress=bar.update)
    except ExperimentMismatch as exc:
        raise typer.BadParameter(str(exc), param_hint="'--out'") from None
    finally:
        bar.close()
    summary = write_landscape_report(out)
    typer.echo(f"wrote {out / 'landscape.json'}, {out / 'landscape.md'}, {out / 'landscape.png'}")
    for e in summary["envs"]:
        for m, c in summary["cells"][e].items():
            bb = c["best_baseline"]
            typer.echo(f"{m:>12} · {e:<12} best baseline {bb['name']} at the {bb['percentile']:.1f}th percentile "
                       f"of uniform w ({bb['uniform_at_least']} of {c['uniform']['n']} reach it)")
