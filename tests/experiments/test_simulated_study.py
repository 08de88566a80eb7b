"""experiments.simulated_study: the utility check against Table II by construction, bad options."""
from __future__ import annotations

import pytest

from experiments.simulated_study import run as SS
from sim import params as P


def test_a_w_best_equal_to_a_baseline_scores_as_that_baseline():
    check = SS.utility_check(P.BASELINES["mid_max"], steps=4)
    rows = {r["w"]: r for r in check["rows"]}
    assert len(rows) == 1 + len(P.BASELINES)
    assert rows["w_best"]["utility"] == pytest.approx(rows["mid_max"]["utility"])
    assert rows["w_best"]["mean_speed"] == pytest.approx(rows["mid_max"]["mean_speed"])
    better = sum(r["utility"] > rows["w_best"]["utility"] for r in check["rows"])
    assert check["w_best_rank"] in (better + 1, better + 2)  # ties with mid_max either way
    assert check["best_baseline"]["w"] != "w_best"


@pytest.mark.parametrize("option", ["--steps", "--iterations"])
def test_bad_options_are_named(option, capsys, tmp_path):
    with pytest.raises(SystemExit) as e:
        SS.main([option, "0", "--out", str(tmp_path / "r.json")])
    assert e.value.code == 2 and option in capsys.readouterr().err
