"""``prefnav oracle``: bad options exit 2 naming the option; a tiny run writes its report."""
import json
import re

import pytest
from typer.testing import CliRunner

from prefnav_cli.main import app

runner = CliRunner()


def _flat(text: str) -> str:
    """The output without rich's box drawing and line breaks, for matching messages."""
    return re.sub(r"\s+", " ", re.sub(r"[│╭╮╰╯─]", " ", text))


@pytest.mark.parametrize("args, option, words", [
    (["--metric", "speed"], "--metric", "unknown metric 'speed'"),
    (["--env", "mixed,cafe"], "--env", "unknown environment 'cafe'"),
    (["--methods", "alg2,bayesopt"], "--methods", "unknown method 'bayesopt'"),
    (["--controller", "rl"], "--controller", "not a controller"),
    (["--trials", "0"], "--trials", ""),
    (["--n-query", "1"], "--n-query", ""),
    (["--iterations", "abc"], "--iterations", ""),
])
def test_bad_options_exit_2_naming_the_option(tmp_path, args, option, words):
    result = runner.invoke(app, ["oracle", "--out", str(tmp_path / "o"), *args])
    assert result.exit_code == 2, result.output
    text = _flat(result.output)
    assert f"'{option}'" in text
    assert words in text
    assert not (tmp_path / "o").exists()  # nothing was started


def test_missing_policy_checkpoint_is_a_bad_option(tmp_path):
    result = runner.invoke(app, ["oracle", "--out", str(tmp_path / "o"), "--controller", "policy",
                                 "--policy", str(tmp_path / "none.pt"), "--steps", "5"])
    assert result.exit_code == 2
    assert "'--controller' / '--policy'" in _flat(result.output)
    assert "no policy checkpoint" in _flat(result.output)


def test_report_only_needs_a_run(tmp_path):
    result = runner.invoke(app, ["oracle", "--out", str(tmp_path), "--report-only"])
    assert result.exit_code == 2
    assert "'--out'" in _flat(result.output) and "no run.json" in _flat(result.output)


def _tiny_run(methods: str, out) -> list[str]:
    """``prefnav oracle`` arguments of a one-cell, one-iteration run of ``methods`` (seconds)."""
    return ["oracle", "--metric", "waypointDist", "--env", "structured", "--trials", "1",
            "--iterations", "1", "--n-query", "2", "--n-update", "10", "--n-sample", "10",
            "--n-forward", "2", "--agents", "2", "--steps", "15", "--eval-seeds", "1",
            "--methods", methods, "--controller", "scripted", "--out", str(out)]


def test_tiny_cli_run_writes_results_table_and_figure_and_resumes(tmp_path):
    out = tmp_path / "run"
    args = _tiny_run("alg2,random", out)
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "controller: scripted" in result.output
    for name in ("results.json", "table.md", "figure.png", "run.json"):
        assert (out / name).is_file(), name
    results = json.loads((out / "results.json").read_text())
    assert results["methods"] == ["alg2", "random"]
    assert results["summary"]["waypointDist"]["structured"]["methods"]["alg2"]["queries"] == [2]
    again = runner.invoke(app, args)
    assert again.exit_code == 0 and "0 of 2 cells to run" in again.output
    other = runner.invoke(app, args[:-2] + ["--steps", "16", "--out", str(out)])
    assert other.exit_code == 2 and "'--out'" in _flat(other.output)
    # One env seed per pair is the default; the old protocol is a flag, refused in this folder.
    assert json.loads((out / "run.json").read_text())["config"]["pair_seeds"] is True
    shared = runner.invoke(app, args + ["--iteration-seed"])
    assert shared.exit_code == 2 and "it ran with pair_seeds=True (--pair-seeds), this with False" in _flat(shared.output)
    fresh = runner.invoke(app, _tiny_run("random", tmp_path / "shared") + ["--iteration-seed"])
    assert fresh.exit_code == 0, fresh.output
    assert json.loads((tmp_path / "shared" / "run.json").read_text())["config"]["pair_seeds"] is False


def test_a_folder_from_another_simulator_is_not_resumed(tmp_path):
    out = tmp_path / "run"
    args = _tiny_run("random", out)
    assert runner.invoke(app, args).exit_code == 0
    run = json.loads((out / "run.json").read_text())
    assert run["controller"]["simulator"]  # the folder names its simulator
    run["controller"]["simulator"] = "0" * 16
    (out / "run.json").write_text(json.dumps(run))
    (out / "cells" / next(iter(sorted((out / "cells").iterdir()))).name).unlink()  # one cell left to run
    cells = {p.name: p.stat().st_mtime_ns for p in (out / "cells").iterdir()}
    again = runner.invoke(app, args)
    assert again.exit_code == 2 and "'--out'" in _flat(again.output)
    assert "made on another simulator (sim/ digest 0000000000000000" in _flat(again.output)
    assert {p.name: p.stat().st_mtime_ns for p in (out / "cells").iterdir()} == cells  # nothing was run into it
