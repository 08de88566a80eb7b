"""experiments.policy_probes: the probe score by hand, the report of checked probes, bad options."""
from __future__ import annotations

import json

import pytest

from experiments import policy_probes as PP


def check(wins_m, wins_c, rho_m, rho_c, rho_w, coll):
    env = lambda w, r: {"wins": w, "max_collisions_per_agent": coll, "spearman_maxV_speed": r,  # noqa: E731
                        "spearman_maxW_abs_angular": rho_w, "speed_range": [0.1, 0.4], "stops_per_agent": 3.0}
    return {"mixed": env(wins_m, rho_m), "cafe": env(wins_c, rho_c)}


def test_probe_score_by_hand():
    # 7 + 8 wins, 5 * (0.5 + 0.2) for maxV, 5 * 0.9 for maxW, no collision penalty
    assert PP.probe_score(check(7, 8, 0.5, 0.2, 0.9, 0.0)) == pytest.approx(15 + 3.5 + 4.5)
    # 0.3 collisions per agent in each environment: 20 * 0.2 off per environment
    assert PP.probe_score(check(7, 8, 0.5, 0.2, 0.9, 0.3)) == pytest.approx(23.0 - 8.0)


def test_report_lists_checked_probes_in_plan_order(tmp_path):
    for name, score in (("issue3", 10.0), ("all", 20.0)):
        (tmp_path / name).mkdir()
        row = {"probe": name, "updates": 15000, "train_wall_s": 600.0, **check(7, 8, 0.5, 0.2, 0.9, 0.0),
               "probe_score": score}
        (tmp_path / name / "check.json").write_text(json.dumps(row))
    table = PP.report(tmp_path)
    lines = table.splitlines()
    assert lines[2].startswith("| all | 15000 | 10.0 | 20.0 | 7 | 8 |") and lines[3].startswith("| issue3 |")
    assert (tmp_path / "ablation.md").read_text().endswith(table + "\n")


def test_every_probe_turns_off_settings_that_exist():
    from policies.config import TrainConfig

    for name, off in PP.PROBES.items():
        TrainConfig().with_overrides([f"{k}={v}" for k, v in off.items()])  # raises on an unknown key or range


def test_bad_options_are_refused_by_name(capsys):
    with pytest.raises(SystemExit) as exc:
        PP.main(["run", "--out", "x", "--updates", "0"])
    assert exc.value.code == 2 and "--updates must be at least 1" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        PP.main(["run", "--out", "x", "--only", "nosuch"])
    assert "invalid choice: 'nosuch'" in capsys.readouterr().err
