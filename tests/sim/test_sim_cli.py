"""``prefnav sim show | rollout | plot`` through typer's runner, plus the real exit code."""
from __future__ import annotations

import json
import re
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from prefnav_cli.main import app

runner = CliRunner()
KEYS = {"mean_speed", "mean_abs_angular", "waypoints_per_agent", "stops_per_agent",
        "collisions_per_agent", "mean_t_social", "min_t_social", "score"}


def text(result) -> str:
    """Output without rich's box drawing and line wrapping."""
    return re.sub(r"[\s│╭╮╰╯─]+", " ", result.output)


def invoke(*args):
    return runner.invoke(app, ["sim", *map(str, args)])


@pytest.fixture(scope="module")
def trajectory_file(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "room.npz"
    r = invoke("rollout", "--layout", "room", "--agents", 3, "--steps", 25, "--seed", 1,
               "--params", "max_mid", "--out", out, "--json")
    assert r.exit_code == 0, r.output
    return out, r


def test_rollout_json_prints_one_summary_object(trajectory_file):
    out, r = trajectory_file
    summary = json.loads(r.stdout)
    assert set(summary) == KEYS
    assert summary["min_t_social"] <= summary["mean_t_social"] <= 4.0
    assert out.exists() and out.stat().st_size > 1000


def test_rollout_without_json_reports_the_file(tmp_path):
    out = tmp_path / "deep" / "dir" / "t.npz"
    r = invoke("rollout", "--layout", "room", "--agents", 2, "--steps", 5, "--out", out,
               "--params", "-0.5,1,-0.5,1,1,1,2")
    assert r.exit_code == 0, r.output
    assert out.exists() and f"wrote {out}" in text(r)


@pytest.mark.parametrize("params, words", [
    ("fastest", ["'--params'", "baseline name", "mid_mid"]),
    ("-0.5,1,-0.5,1.5,1,1,2", ["'--params'", "w_maxV = 1.5", "[0.33, 1.2] m/s"]),
    ("1,2,3", ["'--params'", "7 comma-separated numbers"]),
])
def test_bad_params_is_a_usage_error_naming_the_option(tmp_path, params, words):
    r = invoke("rollout", "--params", params, "--out", tmp_path / "x.npz")
    assert r.exit_code == 2
    for word in words:
        assert word in text(r)
    assert not (tmp_path / "x.npz").exists()


@pytest.mark.parametrize("args, option", [
    (["--layout", "kitchen"], "'--layout'"),
    (["--agents", "0"], "'--agents'"),
    (["--steps", "0"], "'--steps'"),
    (["--layout", "room", "--agents", "500", "--steps", "1"], "--agents"),
    (["--policy", "/nonexistent/policy.pt", "--layout", "room"], "--policy"),
])
def test_other_bad_options_are_usage_errors(tmp_path, args, option):
    r = invoke("rollout", *args, "--out", tmp_path / "x.npz")
    assert r.exit_code == 2, r.output
    assert option in text(r)


def test_plot_draws_the_trajectory(trajectory_file, tmp_path):
    out, _ = trajectory_file
    png = tmp_path / "t.png"
    r = invoke("plot", out, "--out", png)
    assert r.exit_code == 0, r.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_refuses_a_file_that_is_not_a_trajectory(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a trajectory")
    r = invoke("plot", bad, "--out", tmp_path / "x.png")
    assert r.exit_code == 2 and "not a trajectory file" in text(r)
    r = invoke("plot", tmp_path / "missing.npz", "--out", tmp_path / "x.png")
    assert r.exit_code == 2


def test_show_draws_a_layout_with_an_example_path(tmp_path):
    png = tmp_path / "room.png"
    r = invoke("show", "room", "--seed", 2, "--out", png)
    assert r.exit_code == 0, r.output
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert re.search(r"example path of \d+ waypoints", text(r))
    r = invoke("show", "kitchen", "--out", png)
    assert r.exit_code == 2 and "unknown layout 'kitchen'" in text(r)


def test_example_path_follows_the_ahead_table_to_a_goal():
    import numpy as np

    from prefnav_cli.sim_cmds import example_path
    from sim.layout import room
    from sim.world import compile_layout

    comp = compile_layout(room(2))
    path = example_path(comp, np.random.default_rng(0))
    goals = comp.cell_center(comp.goal_nodes)
    assert len(path) >= 2
    assert np.min(np.linalg.norm(goals - path[-1], axis=1)) < 1e-9
    assert np.all(np.linalg.norm(np.diff(path, axis=0), axis=1) <= 1.65)


def test_the_installed_command_exits_2_on_bad_params(tmp_path):
    r = subprocess.run([sys.executable, "-m", "prefnav_cli.main", "sim", "rollout", "--params", "nope",
                        "--out", str(tmp_path / "x.npz")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert "--params" in r.stderr and "nope" in r.stderr
