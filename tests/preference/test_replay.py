"""``python -m preference.replay --results``: refused, before a minute of rerunning, when the
folder could not match (another simulator, another controller, no such cell)."""
from __future__ import annotations

import json

import pytest

from preference.experiment import ExperimentConfig, controller_identity
from preference.replay import main
from sim.scripted import ScriptedController


def _folder(tmp_path, controller: dict):
    tmp_path.mkdir(exist_ok=True)
    (tmp_path / "cells").mkdir()
    (tmp_path / "run.json").write_text(json.dumps({"config": ExperimentConfig().to_dict(), "controller": controller}))
    return tmp_path


def _refusal(capsys, *args) -> str:
    with pytest.raises(SystemExit) as exc:
        main(["social", "mixed", "0", "--controller", "scripted", *args])
    assert exc.value.code == 2
    return capsys.readouterr().err


def test_a_folder_of_another_simulator_is_refused(tmp_path, capsys):
    mine = controller_identity(ScriptedController())
    folder = _folder(tmp_path, {**mine, "simulator": "0123456789abcdef"})
    err = _refusal(capsys, "--results", str(folder))
    assert "made on another simulator (sim/ digest 0123456789abcdef, this one " + mine["simulator"] in err


def test_a_folder_of_another_controller_or_without_run_json_is_refused(tmp_path, capsys):
    policy_made = {"kind": "policy", "checkpoint": "adaptable.pt", "sha256": "ab" * 32, "name": "adaptable",
                   "simulator": controller_identity(ScriptedController())["simulator"]}
    err = _refusal(capsys, "--results", str(_folder(tmp_path / "a", policy_made)))
    assert "made with another controller" in err and "'kind': 'policy'" in err
    (tmp_path / "b").mkdir()
    assert "not an oracle-experiment folder (no run.json)" in _refusal(capsys, "--results", str(tmp_path / "b"))


def test_a_matching_folder_without_the_cell_is_refused(tmp_path, capsys):
    folder = _folder(tmp_path, controller_identity(ScriptedController()))
    assert "no Algorithm 2 cell" in _refusal(capsys, "--results", str(folder))
