"""``policies.evaluate`` on a short budget, with the scripted controller standing in for the policy."""
import json

import numpy as np
import pytest

from policies.evaluate import (SWEEP_MAX_V, SWEEP_REWARD_PARTS, alone_params, evaluate, sweep_params, wins,
                               write_report)
from sim import params as P
from sim.scripted import ScriptedController
from sim.version import source_digest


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
                 "evaluation.png", "speed_sweep.png", "alone.csv"):
        assert (tmp_path / name).is_file(), name
    doc = json.loads((tmp_path / "evaluation.json").read_text())
    assert len(doc["speed_sweep"]) == 2 * len(SWEEP_REWARD_PARTS) * len(SWEEP_MAX_V)
    md = (tmp_path / "evaluation.md").read_text()
    assert "## Speed sweep" in md and md.count("\n| 0.") + md.count("\n| 1.") >= len(SWEEP_MAX_V)
    assert "## Alone" in md and md.count("\n| -0.10 |") == 2 and md.count("\n| -1.00 |") == 2
    assert len(doc["alone"]) == 8


class _FixedScripted(ScriptedController):
    """The scripted controller labelled as a fixed-w policy: its score at its w is known exactly."""

    def __init__(self, name):
        super().__init__()
        self.meta = {"name": f"fixed-{name}", "fixed_params": name}


TINY_NET = dict(obs_hidden=8, w_hidden=8, action_hidden=8, merge_hidden=8, gru_hidden=8, head_hidden=8)


def _tiny_policy(meta, seed=0):
    import torch

    from policies.config import NetConfig
    from policies.networks import Actor
    from policies.policy import Policy

    torch.manual_seed(seed)
    net = NetConfig(**TINY_NET)
    return Policy(Actor(net), net, meta)


@pytest.fixture(scope="module")
def with_fixed():
    # An untrained net as the adaptable side, so its column differs from the other two.
    return evaluate(_tiny_policy({"name": "adaptable"}), fixed=[_FixedScripted("max_max"), _FixedScripted("min_mid")],
                    envs=("structured",), steps=40)


def test_a_fixed_w_policy_runs_at_its_own_w_in_the_same_episode(with_fixed):
    t, fw = with_fixed.table3["structured"], with_fixed.fixed_w["structured"]
    assert set(fw) == {"max_max", "min_mid"}
    assert t["scripted"]["max_max"] != t["scripted"]["min_mid"]  # so the equalities below pick out the w
    for name, r in fw.items():
        assert r["fixed"] == t["scripted"][name] == r["scripted"]  # the scripted controller, labelled fixed
        assert r["adaptable"] == t["policy"][name] != r["fixed"]
        assert r["fixed_collisions_per_agent"] >= 0


def test_report_has_the_fixed_w_comparison_only_when_asked(with_fixed, short_evaluation, tmp_path):
    out = tmp_path / "report"
    write_report(with_fixed, out, title="tiny")
    md = (out / "evaluation.md").read_text()
    fw = with_fixed.fixed_w["structured"]
    n = sum(r["adaptable"] >= r["fixed"] for r in fw.values())
    assert "## Adaptable against fixed-w policies" in md and f"in {n} of 2 cells" in md
    r = fw["max_max"]
    winner = max(r["adaptable"], r["fixed"])
    assert f"| structured | max_max | " in md and f"**{winner:.1f}**" in md
    rows = (out / "fixed_w.csv").read_text().splitlines()
    assert rows[0] == "environment,w,adaptable,fixed,scripted,fixed_collisions_per_agent" and len(rows) == 3
    assert rows[1] == (f"structured,max_max,{r['adaptable']:.2f},{r['fixed']:.2f},{r['scripted']:.2f},"
                       f"{r['fixed_collisions_per_agent']:.2f}")
    assert set(json.loads((out / "evaluation.json").read_text())["fixed_w"]["structured"]) == {"max_max", "min_mid"}
    write_report(short_evaluation, out, title="scripted")  # the same folder, now without the comparison
    assert not (out / "fixed_w.csv").exists()
    assert "fixed_w" not in json.loads((out / "evaluation.json").read_text())
    assert "fixed-w" not in (out / "evaluation.md").read_text()


@pytest.mark.parametrize("fixed", [[ScriptedController()], [_FixedScripted("mid_mid"), _FixedScripted("mid_mid")],
                                   [_FixedScripted("not_a_baseline")]])
def test_evaluate_refuses_what_is_not_one_fixed_w_policy_per_baseline(fixed):
    with pytest.raises(ValueError, match="fixed-w policies for distinct Table II w"):
        evaluate(ScriptedController(), fixed=fixed, envs=("structured",), steps=5)


def test_cli_refuses_a_fixed_option_that_is_no_fixed_w_policy_before_running(tmp_path):
    from typer.testing import CliRunner

    from prefnav_cli.main import app

    adaptable, fixed, odd = tmp_path / "adaptable.pt", tmp_path / "fixed.pt", tmp_path / "odd.pt"
    _tiny_policy({"name": "adaptable"}).save(adaptable)
    _tiny_policy({"name": "fixed-mid_mid", "fixed_params": "mid_mid"}).save(fixed)
    _tiny_policy({"name": "fixed", "fixed_params": "-0.5,2,-0.5,0.75,1.25,0.75,2"}).save(odd)
    out = tmp_path / "out"
    for args, hint, message in ((["--fixed", str(adaptable)], "--fixed", "not a fixed-w policy"),
                                (["--fixed", str(tmp_path / "nope.pt")], "--fixed", "no policy checkpoint"),
                                (["--fixed", str(fixed), "--fixed", str(fixed)], "--fixed", "both fixed at mid_mid"),
                                (["--fixed", str(odd)], "--fixed", "not at a Table II baseline"),
                                (["--policy", str(fixed), "--fixed", str(fixed)], "--policy", "itself a fixed-w policy")):
        if "--policy" not in args:
            args = ["--policy", str(adaptable), *args]
        res = CliRunner().invoke(app, ["evaluate", "--out", str(out), *args])
        assert res.exit_code == 2 and message in res.output and hint in res.output, res.output
    assert not out.exists()


def test_alone_rows_vary_only_w_stop_and_the_social_pair():
    labels, W = alone_params()
    mid = P.BASELINES["mid_mid"]
    assert [(lab["w_stop"], lab["social_terms"]) for lab in labels] == [(-0.1, "off"), (-0.1, "max"), (-1.0, "off"), (-1.0, "max")]
    for lab, w in zip(labels, W):
        assert np.array_equal(w[P.MAX_V:], mid[P.MAX_V:])
        assert (w[P.SOCIAL_LIMIT], w[P.SOCIAL]) == ((0.0, 0.0) if lab["social_terms"] == "off" else (4.0, -1.0))


def test_alone_the_social_terms_cost_nothing(short_evaluation):
    # The scripted controller ignores the social terms, and with one agent r_social is always 0:
    # its score with them at their max equals its score with them off, for either w_stop.
    scr = {(r["w_stop"], r["social_terms"]): r for r in short_evaluation.alone if r["controller"] == "scripted"}
    assert len(scr) == 4 and len(short_evaluation.alone) == 8
    for stop in (-0.1, -1.0):
        assert scr[(stop, "max")]["score"] == scr[(stop, "off")]["score"]
        assert scr[(stop, "max")]["mean_speed"] > 0


def _with(ev, **changes):
    import copy

    ev = copy.deepcopy(ev)
    for k, v in changes.items():
        setattr(ev, k, v)
    return ev


def test_criteria_count_the_issue_targets_by_hand(short_evaluation):
    from policies.evaluate import criteria

    names = list(P.BASELINES)
    scripted = {n: 0.0 for n in names}
    beats = lambda k: {n: (1.0 if i < k else -1.0) for i, n in enumerate(names)}  # noqa: E731
    table3 = {"structured": {"policy": beats(7), "scripted": scripted},
              "cafe": {"policy": beats(6), "scripted": scripted}}
    table3["cafe"]["policy"][names[6]] = 0.0  # a tie is no win: still 6
    collisions = {"structured": {n: 0.0 for n in names}, "cafe": {**{n: 0.0 for n in names}, "max_mid": 0.1}}
    corr = {**short_evaluation.correlations, "maxV_vs_speed": 0.9, "maxW_vs_abs_angular": 0.69,
            "socialLimit_vs_t_social": float("nan")}
    rows = criteria(_with(short_evaluation, table3=table3, collisions=collisions, correlations=corr))
    by = {r["name"]: r for r in rows}
    assert [r["met"] for r in rows[:8]] == [True, False, False, False, True, True, False, False]
    assert [r["name"] for r in rows[8:]] == [f"Spearman {k}, second set" for k in
                                             ("maxV_vs_speed", "maxW_vs_abs_angular", "socialLimit_vs_t_social")] + [
        "Spearman maxV_vs_speed, study setting", "mean speed range, study setting"]
    assert rows[-1]["met"] is False  # the same controller on both sides spans no wider a range than itself
    assert by["Table III wins, cafe"]["value"] == 6
    assert by["Table III wins, mixed"]["where"] == "not evaluated"  # a missing layout is not met
    assert by["max collisions per agent"]["value"] == 0.1 and by["max collisions per agent"]["where"] == "max_mid, cafe"
    collisions["structured"]["min_min"] = 0.2  # one cell over the limit fails it
    rows = criteria(_with(short_evaluation, table3=table3, collisions=collisions, correlations=corr))
    assert rows[4]["met"] is False and rows[4]["where"] == "min_min, structured"


def test_report_only_rebuilds_the_same_report_from_its_json(short_evaluation, tmp_path):
    from typer.testing import CliRunner

    from prefnav_cli.main import app

    from policies.evaluate import criteria

    write_report(short_evaluation, tmp_path, title="scripted")
    md = (tmp_path / "evaluation.md").read_text()
    crit = criteria(short_evaluation)
    met = sum(c["met"] for c in crit)
    # the same controller on both sides wins nothing; it never collides in 40 steps and follows w_maxV
    assert f"## Acceptance targets: {met} of {len(crit)} met" in md and "| max collisions per agent | 0.000 | <= 0.1 | yes |" in md
    assert "| w_maxV vs mean speed | >= 0.9 |" in md and "## The study setting: cafe, 10 agents" in md
    assert "| Table III wins, cafe (not evaluated) | — | >= 7/9 | no |" in md
    assert f"simulator `{source_digest()}`" in md
    assert "per agent per 40 steps" in md  # the budget the rollouts had, not the default
    (tmp_path / "evaluation.md").unlink()
    res = CliRunner().invoke(app, ["evaluate", "--out", str(tmp_path), "--report-only"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "evaluation.md").read_text() == md
    assert f"acceptance targets met: {met} of {len(crit)}; missed: Table III wins, structured;" in res.output
    res = CliRunner().invoke(app, ["evaluate", "--out", str(tmp_path / "none"), "--report-only"])
    assert res.exit_code == 2 and "cannot rebuild" in res.output and not (tmp_path / "none").exists()
    res = CliRunner().invoke(app, ["evaluate", "--out", str(tmp_path), "--report-only", "--policy", "x.pt"])
    assert res.exit_code == 2 and "takes no --policy" in " ".join(res.output.split())
    # a file from before the alone rollouts is refused by name, and nothing is rewritten
    doc = json.loads((tmp_path / "evaluation.json").read_text())
    del doc["alone"]
    (tmp_path / "evaluation.json").write_text(json.dumps(doc))
    before = {p.name: p.stat().st_mtime_ns for p in tmp_path.iterdir()}
    res = CliRunner().invoke(app, ["evaluate", "--out", str(tmp_path), "--report-only"])
    assert res.exit_code == 2 and "has no alone" in " ".join(res.output.split())
    assert {p.name: p.stat().st_mtime_ns for p in tmp_path.iterdir()} == before


def test_speed_confounds_by_hand():
    from policies.evaluate import speed_confounds

    # speed = maxV scaled down by the social terms: within each social group it follows maxV
    # exactly, but over all 8 w it follows w_social, which is what the maxV target cannot see
    rows = [{"w_name": "min_min", "w_social": 0.0, "w_maxV": 1.2, "mean_speed": 9.9}]  # not random: ignored
    for k, (social, max_v) in enumerate([(0.0, 0.4), (-0.1, 0.6), (-0.2, 0.8), (-0.3, 1.0),
                                         (-0.7, 0.5), (-0.8, 0.7), (-0.9, 0.9), (-1.0, 1.1)]):
        rows.append({"w_name": f"random_{k:02d}", "w_social": social, "w_maxV": max_v,
                     "mean_speed": max_v * (0.2 if social < -0.5 else 1.0)})
    c = speed_confounds(rows)
    assert c["n_weak_social"] == 4 and c["n_strong_social"] == 4
    assert c["maxV_vs_speed_weak_social"] == pytest.approx(1.0)
    assert c["maxV_vs_speed_strong_social"] == pytest.approx(1.0)
    # ranks (w_social, speed): (8,5) (7,6) (6,7) (5,8) (4,1) (3,2) (2,3) (1,4); sum d^2 = 40
    assert c["social_vs_speed"] == pytest.approx(1 - 6 * 40 / (8 * 63))
    # too few w in a group, or a constant speed, is no correlation
    c = speed_confounds(rows[:3] + [{**r, "mean_speed": 0.3} for r in rows[5:]])
    assert c["maxV_vs_speed_weak_social"] is None and c["maxV_vs_speed_strong_social"] is None
