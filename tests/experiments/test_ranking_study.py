"""``experiments.ranking_study``: the calibrated noise and one short run."""
import numpy as np
import pytest

from experiments.ranking_study import calibrate_temperature, main, run_one
from preference.synthetic import QuadraticUtility, choose
from sim import params as navparams


def test_calibrated_temperature_gives_the_asked_agreement():
    u = QuadraticUtility()
    t = calibrate_temperature(u, 0.85, np.random.default_rng(0))
    rng = np.random.default_rng(1)
    a, b = u(navparams.sample(rng, 50_000)), u(navparams.sample(rng, 50_000))
    first = choose(a, b, rng, t)
    assert np.mean(first == (a > b)) == pytest.approx(0.85, abs=0.01)
    assert calibrate_temperature(u, 0.95, np.random.default_rng(0)) < t  # less noise, lower temperature


def test_one_iteration_runs_the_setting_asked_for():
    row = run_one("hidden=16", seed=0, temperature=0.5, iterations=1)
    assert row["n_collected"] == 10  # the first iteration's w; the second's W_new are not candidates
    assert row["model"]["hidden"] == [16] and row["model"]["n_update"] == 10_000


def test_unknown_setting_is_refused_naming_the_option(capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(["--out", str(tmp_path / "r"), "--settings", "default,wider"])
    assert exc.value.code == 2
    assert "--settings" in capsys.readouterr().err and not (tmp_path / "r").exists()
