"""``prefnav sim ...``: look at layouts, record rollouts, plot trajectories.

Errors in the user's input (an unknown layout, a bad ``--params``, a missing file) are
reported as :class:`typer.BadParameter` naming the option, so the exit code is 2.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Optional

import numpy as np
import typer

from prefnav_cli.out_paths import IMAGE_SUFFIXES, out_file
from sim import params as P
from sim.errors import LayoutError, ParamsError, TrajectoryFormatError
from sim.layout import LAYOUT_NAMES, make_layout

app = typer.Typer(help="The simulator: layouts, rollouts, trajectory pictures.", no_args_is_help=True,
                  add_completion=False)


# ---------------------------------------------------------------- option parsing

def _layout(name: str, seed: int, hint: str):
    try:
        return make_layout(name, seed)
    except LayoutError as exc:
        raise typer.BadParameter(str(exc), param_hint=hint) from None


def _params_callback(text: str) -> np.ndarray:
    try:
        return P.parse(text)
    except ParamsError as exc:
        raise typer.BadParameter(str(exc)) from None


def _layout_callback(name: str) -> str:
    if name not in LAYOUT_NAMES:
        raise typer.BadParameter(f"unknown layout {name!r}; choose one of {', '.join(LAYOUT_NAMES)}")
    return name


def example_path(compiled, rng: np.random.Generator) -> np.ndarray:
    """Waypoints ``(K, 2)`` from a free start to a goal, following the layout's ``ahead`` table.

    The start is the farthest (by path cost) of a few random free cells from a random goal, so
    the example crosses the layout.
    """
    g = int(rng.integers(len(compiled.goal_nodes)))
    goal = int(compiled.goal_nodes[g])
    cands = rng.choice(compiled.free_nodes, size=min(64, len(compiled.free_nodes)), replace=False)
    cost = compiled.dist[g, cands]
    node = int(cands[np.argmax(np.where(np.isfinite(cost), cost, -1.0))])
    nodes = [node]
    for _ in range(compiled.ahead.shape[1]):  # a path visits each node at most once
        if node == goal:
            break
        node = int(compiled.ahead[g, node])
        if node < 0:
            break
        nodes.append(node)
    return compiled.cell_center(np.array(nodes))


# ---------------------------------------------------------------- commands

@app.command()
def show(
    layout: Annotated[str, typer.Argument(help=f"Layout name: {', '.join(LAYOUT_NAMES)}.")],
    out: Annotated[Path, typer.Option("--out", callback=out_file(IMAGE_SUFFIXES), help="Image file to write (.png, .pdf, .svg, .jpg).")],
    seed: Annotated[int, typer.Option("--seed", min=0, help="Layout seed (maze and room vary with it; "
                                      "it also picks the example path).")] = 0,
) -> None:
    """Draw a layout top-down with its spawn/path area, goals and an example path."""
    from prefnav_cli.plots import show_layout
    from sim.world import compile_layout

    lay = _layout(layout, seed, "LAYOUT")
    compiled = compile_layout(lay)
    path = example_path(compiled, np.random.default_rng(seed))
    out.parent.mkdir(parents=True, exist_ok=True)
    show_layout(compiled, path, out)
    typer.echo(f"wrote {out}: layout {lay.name} (seed {lay.seed}), {len(lay.obstacles)} obstacles, "
               f"{len(compiled.goal_nodes)} goals, example path of {len(path)} waypoints")


@app.command()
def rollout(
    out: Annotated[Path, typer.Option("--out", callback=out_file((".npz",)), help="Trajectory file to write (.npz).")],
    layout: Annotated[str, typer.Option("--layout", callback=_layout_callback,
                                        help=f"Layout: {', '.join(LAYOUT_NAMES)}.")] = "cafe",
    layout_seed: Annotated[int, typer.Option("--layout-seed", min=0, help="Layout seed (maze, room).")] = 0,
    agents: Annotated[int, typer.Option("--agents", min=1, help="Agents in the environment.")] = 10,
    steps: Annotated[int, typer.Option("--steps", min=1, help="Steps of 0.15 s to record.")] = 500,
    seed: Annotated[int, typer.Option("--seed", min=0, help="Environment seed: starts, goals, noise.")] = 0,
    params: Annotated[str, typer.Option(
        "--params", callback=_params_callback,
        help="Navigation parameter w: a Table II baseline (min_min ... max_max) or 7 "
             "comma-separated numbers w_stop,w_socialLimit,w_social,w_maxV,w_accV,w_maxW,w_accW.")] = "mid_mid",
    policy: Annotated[Optional[Path], typer.Option(
        "--policy", help="Policy checkpoint; without it the scripted controller drives.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the summary as one JSON object.")] = False,
) -> None:
    """Record a trajectory of all agents running one w (scripted controller unless --policy)."""
    from tqdm import tqdm

    from sim.bank import World
    from sim.rollout import rollout as run_rollout
    from sim.trajectory import summary

    w = params  # parsed by the callback
    controller = _controller(policy)
    world = World.build(_layout(layout, layout_seed, "--layout"))
    bar = tqdm(total=steps, desc=f"{layout} rollout", unit="step", file=sys.stderr,
               disable=not sys.stderr.isatty(), leave=False)
    try:
        traj = run_rollout(world, controller, w, n_agents=agents, steps=steps, seed=seed,
                           progress=lambda t: bar.update(t - bar.n))[0]
    except (LayoutError, ValueError) as exc:
        if "no room" in str(exc):
            raise typer.BadParameter(str(exc), param_hint="--agents") from None
        raise
    finally:
        bar.close()
    out.parent.mkdir(parents=True, exist_ok=True)
    traj.save(out)
    s = summary(traj)
    if as_json:
        typer.echo(json.dumps(s))
    else:
        typer.echo(f"wrote {out}: {agents} agents x {steps} steps on {layout} (env seed {seed}), "
                   f"{traj.controller}; {P.describe(w)}")
        typer.echo("  " + ", ".join(f"{k} {v:.3g}" for k, v in s.items()))


def _controller(policy: Path | None):
    if policy is None:
        from sim.scripted import ScriptedController

        return ScriptedController()
    try:
        from policies import load_policy
    except ImportError as exc:
        raise typer.BadParameter(f"the policies package cannot be imported ({exc}); "
                                 "run without --policy for the scripted controller",
                                 param_hint="--policy") from None
    try:
        return load_policy(policy)
    except (OSError, ValueError, RuntimeError, KeyError) as exc:
        raise typer.BadParameter(f"cannot load {policy}: {exc}", param_hint="--policy") from None


@app.command()
def plot(
    file: Annotated[Path, typer.Argument(help="Trajectory file from `prefnav sim rollout`.",
                                         exists=True, dir_okay=False)],
    out: Annotated[Path, typer.Option("--out", callback=out_file(IMAGE_SUFFIXES), help="Image file to write (.png, .pdf, .svg, .jpg).")],
) -> None:
    """Draw a trajectory over its layout: paths coloured by time, stops and collisions marked."""
    from prefnav_cli.plots import plot_trajectory
    from sim.trajectory import Trajectory

    try:
        traj = Trajectory.load(file)
    except TrajectoryFormatError as exc:
        raise typer.BadParameter(str(exc), param_hint="FILE") from None
    lay = _layout(traj.layout, traj.layout_seed, "FILE")
    out.parent.mkdir(parents=True, exist_ok=True)
    plot_trajectory(traj, lay, out)
    typer.echo(f"wrote {out}")
