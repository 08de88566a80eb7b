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


class _FixedScripted(ScriptedController):
    """The scripted controller labelled as a fixed-w policy: its score at its w is known exactly."""

    def __init__(self, name):
        super().__init__()
        self.meta = {"name": f"fixed-{name}", "fixed_params": name}


@pytest.fixture(scope="module")
def with_fixed():
    return evaluate(ScriptedController(), fixed=[_FixedScripted("max_max"), _FixedScripted("min_mid")],
                    envs=("structured",), steps=40)


def test_a_fixed_w_policy_runs_at_its_own_w_in_the_same_episode(with_fixed):
    t, fw = with_fixed.table3["structured"], with_fixed.fixed_w["structured"]
    assert set(fw) == {"max_max", "min_mid"}
    assert t["scripted"]["max_max"] != t["scripted"]["min_mid"]  # so the equalities below pick out the w
    for name, r in fw.items():
        assert r["fixed"] == t["scripted"][name] == r["scripted"]
        assert r["adaptable"] == t["policy"][name]


def test_report_has_the_fixed_w_comparison_only_when_asked(with_fixed, short_evaluation, tmp_path):
    write_report(with_fixed, tmp_path / "with", title="scripted")
    md = (tmp_path / "with" / "evaluation.md").read_text()
    assert "## Adaptable against fixed-w policies" in md and "in 2 of 2 cells" in md  # ties count for the adaptable
    rows = (tmp_path / "with" / "fixed_w.csv").read_text().splitlines()
    assert rows[0].startswith("environment,w,adaptable,fixed") and len(rows) == 3
    assert set(json.loads((tmp_path / "with" / "evaluation.json").read_text())["fixed_w"]["structured"]) == {"max_max", "min_mid"}
    write_report(short_evaluation, tmp_path / "without", title="scripted")
    assert not (tmp_path / "without" / "fixed_w.csv").exists()
    assert "fixed_w" not in json.loads((tmp_path / "without" / "evaluation.json").read_text())


@pytest.mark.parametrize("fixed", [[ScriptedController()], [_FixedScripted("mid_mid"), _FixedScripted("mid_mid")],
                                   [_FixedScripted("not_a_baseline")]])
def test_evaluate_refuses_what_is_not_one_fixed_w_policy_per_baseline(fixed):
    with pytest.raises(ValueError, match="fixed-w policies for distinct Table II w"):
        evaluate(ScriptedController(), fixed=fixed, envs=("structured",), steps=5)


def test_cli_refuses_a_fixed_option_that_is_no_fixed_w_policy_before_running(tmp_path):
    import torch
    from typer.testing import CliRunner

    from policies.config import NetConfig
    from policies.networks import Actor
    from policies.policy import Policy
    from prefnav_cli.main import app

    net = NetConfig(obs_hidden=8, w_hidden=8, action_hidden=8, merge_hidden=8, gru_hidden=8, head_hidden=8)
    torch.manual_seed(0)
    adaptable, fixed = tmp_path / "adaptable.pt", tmp_path / "fixed.pt"
    Policy(Actor(net), net, {"name": "adaptable"}).save(adaptable)
    Policy(Actor(net), net, {"name": "fixed-mid_mid", "fixed_params": "mid_mid"}).save(fixed)
    out = tmp_path / "out"
    for args, message in ((["--fixed", str(adaptable)], "not a fixed-w policy"),
                          (["--fixed", str(tmp_path / "nope.pt")], "no policy checkpoint"),
                          (["--fixed", str(fixed), "--fixed", str(fixed)], "both fixed at mid_mid")):
        res = CliRunner().invoke(app, ["evaluate", "--policy", str(adaptable), "--out", str(out), *args])
        assert res.exit_code == 2 and message in res.output and "--fixed" in res.output, res.output
    assert not out.exists()
