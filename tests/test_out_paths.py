"""Every command refuses an ``--out`` it could not write before doing any work (before, most
ran to the end, e.g. a whole evaluation or the scoring of every checkpoint, then failed with a
traceback, or wrote somewhere else: ``sim show --out DIR`` wrote DIR.png)."""
from __future__ import annotations

import pytest
from typer.testing import CliRunner

from prefnav_cli.main import app


@pytest.fixture
def places(tmp_path):
    (tmp_path / "a-file").write_text("x")
    (tmp_path / "a-dir").mkdir()
    return tmp_path


def _refused(args: list[str], why: str) -> None:
    res = CliRunner().invoke(app, args, env={"COLUMNS": "400"})  # no wrapping inside a long path
    text = " ".join(res.output.replace("│", " ").split())
    assert res.exit_code == 2 and "Invalid value for '--out'" in text and why in text, text


@pytest.mark.parametrize("command", [["train", "--minutes", "0.05"], ["evaluate"], ["oracle"], ["landscape"]])
def test_a_directory_output_that_is_a_file_or_under_one(places, command):
    _refused([*command, "--out", str(places / "a-file")], f"{places / 'a-file'} is a file")
    _refused([*command, "--out", str(places / "a-file" / "run")],
             f"{places / 'a-file' / 'run'} cannot be made: {places / 'a-file'} is a file")


@pytest.mark.parametrize("command, name", [(["sim", "show", "maze"], "x.png"), (["sim", "rollout", "--steps", "2"], "r.npz"),
                                           (["select", "best.pt"], "best.pt")])
def test_a_file_output_that_is_a_directory_or_under_a_file(places, command, name):
    _refused([*command, "--out", str(places / "a-dir")], f"{places / 'a-dir'} is a directory; give a file name")
    _refused([*command, "--out", str(places / "a-file" / name)],
             f"{places / 'a-file' / name} cannot be written: {places / 'a-file'} is a file")


def test_a_file_output_needs_a_suffix_its_writer_knows(places):
    _refused(["sim", "show", "maze", "--out", str(places / "x.txt")], "must end in .png, .pdf, .svg, .jpg, .jpeg")
    _refused(["sim", "rollout", "--out", str(places / "r.npy")], "must end in .npz")
    assert sorted(p.name for p in places.iterdir()) == ["a-dir", "a-file"]  # nothing was written


def test_negative_seeds_are_refused_by_name(places):
    for args in (["sim", "rollout", "--seed", "-3"], ["sim", "rollout", "--layout-seed", "-3"]):
        res = CliRunner().invoke(app, [*args, "--out", str(places / "r.npz")])
        assert res.exit_code == 2 and args[2] in res.output, res.output
    res = CliRunner().invoke(app, ["sim", "show", "maze", "--seed", "-1", "--out", str(places / "m.png")])
    assert res.exit_code == 2 and "--seed" in res.output, res.output


@pytest.mark.parametrize("command", ["oracle", "landscape"])
def test_more_agents_than_the_layouts_hold_are_refused_before_anything_is_written(places, command):
    """Before, --agents 1000 failed in the simulator after run.json was written, and that run.json
    then refused every later run in the folder as 'another run'."""
    res = CliRunner().invoke(app, [command, "--agents", "1000", "--out", str(places / "run")], env={"COLUMNS": "300"})
    assert res.exit_code == 2 and "--agents" in res.output and "less than or equal to 20" in res.output, res.output
    assert not (places / "run").exists()


def test_an_oracle_folder_and_a_landscape_folder_are_not_mixed_up(places):
    """Before, `landscape --report-only` on an oracle folder wrote a landscape.json there and then
    failed with KeyError; `oracle --report-only` on a landscape folder failed with a traceback."""
    import json

    folders = {"prefnav-oracle-run": places / "oracle", "prefnav-oracle-landscape": places / "land"}
    for kind, folder in folders.items():
        folder.mkdir()
        (folder / "run.json").write_text(json.dumps({"format": kind, "version": 1, "config": {}}))
    cases = [(["landscape", "--report-only"], "oracle", "holds an oracle experiment (prefnav oracle), not a landscape"),
             (["landscape", "--samples", "2"], "oracle", "holds an oracle experiment (prefnav oracle), not a landscape"),
             (["oracle", "--report-only"], "land", "holds a landscape (prefnav landscape), not an oracle experiment"),
             (["oracle", "--trials", "1"], "land", "holds a landscape (prefnav landscape), not an oracle experiment")]
    for args, name, why in cases:
        res = CliRunner().invoke(app, [*args, "--out", str(places / name)], env={"COLUMNS": "300"})
        assert res.exit_code == 2 and why in res.output, (args, res.output)
    assert sorted(p.name for p in (places / "oracle").iterdir()) == ["run.json"]
    assert sorted(p.name for p in (places / "land").iterdir()) == ["run.json"]
