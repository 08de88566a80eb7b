"""``policies.evaluate`` on a short budget, with the scripted controller standing in for the policy."""
import json

import numpy as np
import pytest

from policies.evaluate import SWEEP_MAX_V, SWEEP_REWARD_PARTS, evaluate, sweep_params, wins, write_report
from sim import params as P
from sim.scripted import ScriptedController


def test_sweep_holds_the_penalties_and_other_motion_numbers_fixed():
    parts, W = sweep_params()
    assert len(W) == len(SWEEP_REWARD_PARTS) * len(SWEEP_MAX_V)
    for part, w in zip(parts, W):
        ref = P.BASELINES[f"{part}_mid"]
        assert np.allclose(np.delete(w, P.MAX_V), np.delete(ref, P.MAX_V))
    assert sorted({round(float(v), 6) for v in W[:, P.MAX_V]}) == [round(float(v), 6) for v in SWEEP_MAX_V]


@pytest.fixture(scope="module")
def short_evaluation():
    return evaluate(ScriptedController(), envs=("structured",), steps=40)


def test_same_controller_on_both_sides_wins_no_cell_and_respects_w_maxV(short_evaluation):
    ev = short_evaluation
    t = ev.table3["structured"]
    assert t["policy"] == t["scripted"]  # deterministic: one controller, one seed, same numbers
    assert wins(ev) == {"structured": 0}
    pol = [r for r in ev.sweep if r["controller"] == "policy"]
    scr = [r for r in ev.sweep if r["controller"] == "scripted"]
    assert [r["mean_speed"] for r in pol] == [r["mean_speed"] for r in scr]
    for r in ev.sweep:
        assert 0.0 <= r["mean_speed"] <= r["w_maxV"] + 1e-9  # the executed speed never exceeds the limit
    assert set(ev.correlations["maxV_vs_speed_fixed_reward"]) == set(SWEEP_REWARD_PARTS)


def test_report_writes_the_sweep(short_evaluation, tmp_path):
    write_report(short_evaluation, tmp_path, title="scripted")
    for name in ("evaluation.md", "evaluation.json", "table3.csv", "adaptation.csv", "speed_sweep.csv",
                 "evaluation.png", "speed_sweep.png"):
        assert (tmp_path / name).is_file(), name
    doc = json.loads((tmp_path / "evaluation.json").read_text())
    assert len(doc["speed_sweep"]) == 2 * len(SWEEP_REWARD_PARTS) * len(SWEEP_MAX_V)
    md = (tmp_path / "evaluation.md").read_text()
    assert "## Speed sweep" in md and md.count("\n| 0.") + md.count("\n| 1.") >= len(SWEEP_MAX_V)
