"""``prefnav train`` and ``prefnav evaluate``."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from prefnav_cli.out_paths import out_dir, out_file

app = typer.Typer()


@app.command()
def train(
    out: Path = typer.Option(..., "--out", callback=out_dir, help="Run directory: checkpoints, metrics.csv, learning_curve.png."),
    minutes: float = typer.Option(60.0, "--minutes", min=0.05, help="Wall-clock minutes to train in this run."),
    fixed: Optional[str] = typer.Option(None, "--fixed", help="Train a fixed-w policy at this Table II baseline (e.g. mid_mid)."),
    resume: bool = typer.Option(False, "--resume", help="Continue from OUT/train_state.pt."),
    seed: Optional[int] = typer.Option(None, "--seed", min=0, help="Seed of a new run (default 0); a resumed run keeps its own."),
    n_envs: Optional[int] = typer.Option(None, "--envs", min=1, help="Environments stepped together (default from the config)."),
    layout_growth: Optional[float] = typer.Option(None, "--layout-growth",
                                                  help="Raise the upper ends of the training maze and room sizes by this factor, 1 to 2 "
                                                       "(default from the config; a resumed run keeps its own)."),
    overrides: Optional[list[str]] = typer.Option(None, "--set", metavar="KEY=VALUE",
                                                  help="Override a numeric or boolean field of policies.config.TrainConfig "
                                                       "(net.KEY for a layer size), e.g. --set target_entropy=0; repeatable. "
                                                       "A resumed run keeps its own config."),
    device: str = typer.Option("cpu", "--device", help="Where the gradient updates run: cpu, or cuda on a GPU machine "
                                                       "(the environments always step on the CPU)."),
):
    """Train the adaptable SAC+GRU policy (Algorithm 1), or a fixed-w one with --fixed."""
    from policies.config import TrainConfig
    from policies.train import train as run
    from sim import params as P
    from sim.errors import LayoutError, ParamsError
    from sim.layout import MAX_GROWTH, check_growth

    if device not in ("cpu", "cuda") and not device.startswith("cuda:"):
        raise typer.BadParameter(f"{device!r} is not cpu, cuda or cuda:N", param_hint="--device")
    if device != "cpu":
        import torch

        if not torch.cuda.is_available():
            raise typer.BadParameter(f"{device} was asked for, but torch sees no CUDA device here "
                                     f"(torch {torch.__version__}); use --device cpu", param_hint="--device")
    if fixed is not None:
        if fixed not in P.BASELINES:
            raise typer.BadParameter(f"{fixed!r} is not a Table II baseline ({', '.join(P.BASELINES)})", param_hint="--fixed")
    if resume and not (out / "train_state.pt").is_file():
        raise typer.BadParameter(f"nothing to resume: {out / 'train_state.pt'} does not exist", param_hint="--resume")
    saved = json.loads((out / "config.json").read_text()) if resume and (out / "config.json").is_file() else None
    if saved is not None:
        # before, these were ignored without a word: --resume --fixed mid_mid went on training
        # the adaptable policy
        for value, key, flag in ((fixed, "fixed_params", "--fixed"), (seed, "seed", "--seed"), (n_envs, "n_envs", "--envs")):
            if value is not None and saved.get(key) != value:
                raise typer.BadParameter(f"a resumed run keeps its own {key} ({saved.get(key)!r}); "
                                         f"leave {flag} out or give {saved.get(key)!r}", param_hint=flag)
    cfg = TrainConfig(seed=0 if seed is None else seed, fixed_params=fixed)
    if overrides:
        if resume:
            raise typer.BadParameter("a resumed run keeps the config it started with", param_hint="--set")
        try:
            cfg = cfg.with_overrides(overrides)
        except ValueError as exc:
            raise typer.BadParameter(str(exc), param_hint="--set") from None
    if n_envs is not None:
        cfg.n_envs = n_envs
    if layout_growth is not None:
        try:
            check_growth(layout_growth)
        except LayoutError:
            raise typer.BadParameter(f"must be a number from 1 to {MAX_GROWTH:g}, got {layout_growth}",
                                     param_hint="--layout-growth") from None
        if resume:
            growth = saved.get("layout_growth", 1.0) if saved is not None else None
            if growth != layout_growth:
                raise typer.BadParameter(f"a resumed run keeps the layouts it started with (growth {growth})",
                                         param_hint="--layout-growth")
        cfg.layout_growth = layout_growth
    try:
        path = run(cfg, out, minutes=minutes, resume=resume, device=device)
    except ParamsError as exc:
        raise typer.BadParameter(str(exc), param_hint="--fixed") from None
    typer.echo(f"policy checkpoint: {path}")


@app.command()
def evaluate(
    out: Path = typer.Option(..., "--out", callback=out_dir, help="Directory for evaluation.md/json, table3.csv, adaptation.csv, speed_sweep.csv, alone.csv, evaluation.png, speed_sweep.png (and fixed_w.csv with --fixed)."),
    policy: Optional[Path] = typer.Option(None, "--policy", help="Policy checkpoint (default: the shipped policies/checkpoints/adaptable.pt)."),
    fixed: Optional[list[Path]] = typer.Option(None, "--fixed", help="A fixed-w policy checkpoint (prefnav train --fixed), "
                                               "compared with the adaptable one at its w; repeatable."),
    report_only: bool = typer.Option(False, "--report-only", help="Only rebuild the report in OUT from OUT/evaluation.json "
                                     "(no rollouts)."),
):
    """Table III scores against the scripted controller and the adaptation table (SPEC §6)."""
    from tqdm import tqdm

    from policies.evaluate import Evaluation, criteria, evaluate as run, write_report
    from policies.policy import PolicyLoadError, fixed_w_name, load_policy
    from sim import params as P

    if report_only:
        if policy is not None or fixed:
            raise typer.BadParameter("--report-only rebuilds OUT from its evaluation.json; it takes no --policy "
                                     "or --fixed", param_hint="--report-only")
        stored = out / "evaluation.json"
        try:
            doc = json.loads(stored.read_text())
            ev = Evaluation.from_doc(doc, source=str(stored))
        except (OSError, ValueError) as exc:  # a missing file, bad JSON, or an older report's file
            raise typer.BadParameter(f"cannot rebuild the report from {stored}: {exc}", param_hint="--out") from None
        write_report(ev, out, title=doc.get("title", "adaptable policy"))
        _echo_criteria(criteria(ev), out)
        return

    try:
        pol = load_policy(policy)
    except PolicyLoadError as exc:
        raise typer.BadParameter(str(exc), param_hint="--policy") from None
    fixed_pols, seen = [], {}
    for path in fixed or []:
        try:
            f = load_policy(path)
        except PolicyLoadError as exc:
            raise typer.BadParameter(str(exc), param_hint="--fixed") from None
        name = fixed_w_name(f)
        if name is None:
            raise typer.BadParameter(f"{path} is not a fixed-w policy (it was trained on randomised w)", param_hint="--fixed")
        if name not in P.BASELINES:
            raise typer.BadParameter(f"{path} is fixed at {name!r}, not at a Table II baseline, so Table III has no cell "
                                     "for it", param_hint="--fixed")
        if name in seen:
            raise typer.BadParameter(f"{seen[name]} and {path} are both fixed at {name}", param_hint="--fixed")
        seen[name] = path
        fixed_pols.append(f)
    if fixed_pols and fixed_w_name(pol) is not None:
        raise typer.BadParameter(f"{policy} is itself a fixed-w policy ({fixed_w_name(pol)}); --fixed compares "
                                 "against the adaptable one", param_hint="--policy")
    bar = tqdm(total=4, desc="evaluate", unit="env")
    ev = run(pol, fixed=fixed_pols, progress=lambda env: (bar.set_postfix_str(env), bar.update(1)))
    bar.close()
    write_report(ev, out, title=f"{pol.name} policy ({Path(policy).name if policy else 'policies/checkpoints/adaptable.pt'})")
    typer.echo((out / "evaluation.md").read_text())
    _echo_criteria(criteria(ev), out)


def _echo_criteria(rows: list[dict], out: Path) -> None:
    from policies.evaluate import criterion_label

    missed = [criterion_label(r) for r in rows if not r["met"]]
    typer.echo(f"acceptance targets met: {len(rows) - len(missed)} of {len(rows)}"
               + (f"; missed: {'; '.join(missed)}" if missed else "") + f" (details in {out / 'evaluation.md'})")


def _score_cache(path: Optional[Path]) -> Optional[Path]:
    """An existing ``--scores`` file must be a score cache: new rows are appended to it, and
    appending to some other file (a checkpoint, say) would spoil it."""
    from policies.select import json_objects

    if path is None or not path.is_file() or path.stat().st_size == 0:
        return path
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        text = ""
    if any("sha256" in row for row in json_objects(text)):
        return path
    raise typer.BadParameter(f"{path} is not a score cache (no JSON line with a sha256); "
                             "give a new file or one an earlier `prefnav select --scores` wrote")


@app.command("select")
def select_checkpoint(
    checkpoints: list[Path] = typer.Argument(..., help="Policy checkpoints (snapshots of one run)."),
    out: Path = typer.Option(..., "--out", callback=out_file((".pt",)), help="Where to copy the best one (e.g. policies/checkpoints/adaptable.pt)."),
    jobs: int = typer.Option(1, "--jobs", min=1, help="Processes scoring checkpoints in parallel."),
    scores: Path = typer.Option(None, "--scores", callback=_score_cache, dir_okay=False, help="JSON-lines cache of scores by checkpoint SHA-256: "
                                "only checkpoints not in it are scored, and new scores are appended."),
    max_collisions: float = typer.Option(None, "--max-collisions", min=0.0,
                                         help="Checkpoints colliding more often (per agent per 500 steps, "
                                         "validation mean) are not chosen; default 0.1."),
):
    """Pick the best checkpoint by its score on held-out validation layouts (never the evaluation ones)."""
    import json
    import shutil

    from policies.policy import PolicyLoadError
    from policies.select import AT_BASELINES, MAX_VALIDATION_COLLISIONS, SelectionError, select

    missing = [str(p) for p in checkpoints if not p.is_file()]
    if missing:
        raise typer.BadParameter(f"no such file: {', '.join(missing)}", param_hint="CHECKPOINTS")
    if scores is not None and scores.is_dir():
        raise typer.BadParameter(f"{scores} is a directory; give a file", param_hint="--scores")
    limit = MAX_VALIDATION_COLLISIONS if max_collisions is None else max_collisions
    try:
        best, rows = select(checkpoints, progress=lambda r: typer.echo(json.dumps(r)), jobs=jobs, cache=scores,
                            max_collisions=limit)
    except (PolicyLoadError, SelectionError) as exc:
        raise typer.BadParameter(str(exc), param_hint="CHECKPOINTS") from None
    rule = f"the highest among those with at most {limit} collisions per agent is chosen"
    if not any(r["eligible"] for r in rows):
        rule = f"none has at most {limit} collisions per agent, so the highest score is chosen"
        typer.echo(f"warning: every checkpoint collides more than {limit} per agent; choosing on score alone", err=True)
    at = "over the 9 Table II w" if rows[0]["scored_at"] == AT_BASELINES else f"at its fixed w {rows[0]['scored_at']}"
    out.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(best, out)
    (out.parent / (out.stem + "_selection.json")).write_text(json.dumps(
        {"chosen": str(best), "how": "every candidate scored by policies.select (validation_score): the mean score "
         f"{at} on the validation layouts; {rule}", "candidates": rows}, indent=1))
    typer.echo(f"best: {best} -> {out}")
