"""Checkpoint selection: every candidate scored on the validation layouts, the best one copied."""
from __future__ import annotations

import json

import torch
from typer.testing import CliRunner

from policies.config import NetConfig
from policies.networks import Actor
from policies.policy import Policy
from policies.select import VALIDATION_LAYOUTS, select
from prefnav_cli.main import app

NET = NetConfig(obs_hidden=8, w_hidden=8, action_hidden=8, merge_hidden=8, gru_hidden=8, head_hidden=8)


def _checkpoint(path, seed):
    torch.manual_seed(seed)
    Policy(Actor(NET), NET, {"name": "adaptable", "updates": seed}).save(path)
    return path


def test_select_scores_every_candidate_and_copies_the_best(tmp_path):
    paths = [_checkpoint(tmp_path / f"p{i}.pt", i) for i in (1, 2)]
    res = CliRunner().invoke(app, ["select", *map(str, paths), "--out", str(tmp_path / "best.pt")])
    assert res.exit_code == 0, res.output
    table = json.loads((tmp_path / "best_selection.json").read_text())
    rows = table["candidates"]
    assert [r["checkpoint"] for r in rows] == [str(p) for p in paths]
    best = max(rows, key=lambda r: r["score"])
    assert table["chosen"] == best["checkpoint"]
    assert (tmp_path / "best.pt").read_bytes() == open(best["checkpoint"], "rb").read()
    assert not any(name in ("cafe", "structured", "unstructured", "mixed") for name, _ in VALIDATION_LAYOUTS)
    # the same answer from the library, in two processes
    chosen, rows2 = select(paths, jobs=2)
    assert str(chosen) == best["checkpoint"] and [r["score"] for r in rows2] == [r["score"] for r in rows]


def test_select_refuses_a_missing_checkpoint(tmp_path):
    res = CliRunner().invoke(app, ["select", str(tmp_path / "nope.pt"), "--out", str(tmp_path / "best.pt")])
    assert res.exit_code == 2 and "no such file" in res.output
    assert not (tmp_path / "best.pt").exists()
