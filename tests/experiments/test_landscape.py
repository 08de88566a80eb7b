"""``experiments.landscape`` / ``prefnav landscape``: the oracle metrics over uniform w."""
import json
import re

import numpy as np
import pytest
from typer.testing import CliRunner

from experiments.experiment import ExperimentMismatch, eval_seeds, run_baselines
from experiments.landscape import (LandscapeConfig, load_env, pending_trajectories, percentile_of, run_landscape,
                                  single_seed_agreement, write_landscape_report)
from experiments.oracle import MetricEvaluator, PairRenderer
from prefnav_cli.main import app
from sim import params as navparams
from sim.scripted import ScriptedController


def test_percentile_counts_ties_as_half():
    values = np.array([1.0, 2.0, 3.0, 4.0])
    assert percentile_of(values, 3.0) == pytest.approx(62.5)  # 2 below, 1 equal
    assert percentile_of(values, 0.0) == 0.0
    assert percentile_of(values, 9.0) == 100.0


def test_one_episode_agreement_is_one_without_noise_and_one_half_for_pure_noise():
    rng = np.random.default_rng(3)
    quality = rng.normal(size=400)
    assert single_seed_agreement(np.stack([quality, quality, quality], axis=1), rng) == 1.0
    # No signal: one episode and the mean of the others are independent, a coin flip.
    noise = rng.normal(size=(4000, 3))
    assert single_seed_agreement(noise, rng, n_pairs=40_000) == pytest.approx(0.5, abs=0.01)
    # Signal plus noise of equal sd, 3 seeds: the difference of one episode has variance 2 + 2,
    # that of the mean of the other two 2 + 1, their covariance 2 (the signal), so
    # rho = 2 / sqrt(4 * 3) = 1/sqrt(3); signs agree with probability 1/2 + asin(rho)/pi.
    both = rng.normal(size=(4000, 1)) + rng.normal(size=(4000, 3))
    rho = 1 / np.sqrt(3)
    assert single_seed_agreement(both, rng, n_pairs=40_000) == pytest.approx(0.5 + np.arcsin(rho) / np.pi, abs=0.01)
    assert single_seed_agreement(np.ones((5, 3)), rng) is None


def _fake_oracle_run(folder, w):
    (folder / "cells").mkdir(parents=True)
    cell = {"format": "prefnav-oracle-cell", "version": 1, "metric": "waypointDist", "env": "structured",
            "trial": 0, "method": "alg2",
            "iterations": [{"iteration": 1, "queries": 10, "top1": 0.0, "top1_w": list(map(float, w))}]}
    (folder / "cells" / "waypointDist__structured__t0__alg2.json").write_text(json.dumps(cell))


def test_landscape_places_baselines_and_a_methods_top1_consistently_with_the_experiment(tmp_path, structured_world):
    results = tmp_path / "oracle"
    _fake_oracle_run(results, navparams.BASELINES["mid_mid"])
    config = LandscapeConfig(samples=6, eval_seeds=2, n_agents=2, steps=15, chunk=4)
    ctrl = ScriptedController()
    out = tmp_path / "land"
    done = run_landscape(out, controller=ctrl, controller_id={"kind": "scripted"}, envs=["structured"],
                         config=config, results_dir=results, worlds={"structured": structured_world})
    assert done == ["structured"]
    data = load_env(out, "structured")
    assert data["W"].shape == (6, 7) and data["uniform_mixed"].shape == (6, 2)
    assert np.all((data["W"] >= navparams.LOW) & (data["W"] <= navparams.HIGH))
    # The baselines get exactly what the oracle experiment's evaluator gives on the same seeds.
    evaluator = MetricEvaluator(PairRenderer(structured_world, ctrl, n_agents=2, steps=15), eval_seeds(0, 2))
    expected = run_baselines(evaluator)
    names = list(navparams.BASELINES)
    got = data["baseline_waypointDist"].mean(axis=1)
    assert got == pytest.approx([expected[n]["waypointDist"] for n in names])
    # The method's top-1 (here the mid_mid baseline itself) lands on that baseline's value.
    assert data["top1_waypointDist"].mean(axis=1) == pytest.approx([expected["mid_mid"]["waypointDist"]])

    summary = write_landscape_report(out)
    cell = summary["cells"]["structured"]["waypointDist"]
    best = max(names, key=lambda n: expected[n]["waypointDist"])
    assert cell["best_baseline"]["name"] == best
    u = data["uniform_waypointDist"].mean(axis=1)
    assert cell["best_baseline"]["uniform_at_least"] == int(np.sum(u >= expected[best]["waypointDist"]))
    assert cell["methods"]["alg2"]["percentiles"] == [pytest.approx(percentile_of(u, expected["mid_mid"]["waypointDist"]))]
    for name in ("landscape.json", "landscape.md", "landscape.png"):
        assert (out / name).is_file()
    assert "Algorithm 2" in (out / "landscape.md").read_text()
    assert "Controller: scripted. " in (out / "landscape.md").read_text()  # was "scripted ( sha256 )"

    # Finished environments are not rendered again; another configuration is refused.
    before = (out / "structured.npz").stat().st_mtime_ns
    assert pending_trajectories(out, ["structured"], config, results) == 0
    assert run_landscape(out, controller=ctrl, controller_id={"kind": "scripted"}, envs=["structured"],
                         config=config, results_dir=results) == []
    assert (out / "structured.npz").stat().st_mtime_ns == before
    # When the oracle run's top-1 change (its cells rerun), only they are rendered again.
    import shutil

    shutil.rmtree(results)
    _fake_oracle_run(results, navparams.BASELINES["max_min"])
    assert pending_trajectories(out, ["structured"], config, results) == 1 * config.eval_seeds
    assert run_landscape(out, controller=ctrl, controller_id={"kind": "scripted"}, envs=["structured"],
                         config=config, results_dir=results, worlds={"structured": structured_world}) == ["structured"]
    assert (out / "structured.npz").stat().st_mtime_ns == before
    again = load_env(out, "structured")
    assert again["top1_waypointDist"].mean(axis=1) == pytest.approx([expected["max_min"]["waypointDist"]])
    with pytest.raises(ExperimentMismatch, match="another configuration"):
        run_landscape(out, controller=ctrl, controller_id={"kind": "scripted"}, envs=["structured"],
                      config=LandscapeConfig(samples=7, eval_seeds=2, n_agents=2, steps=15),
                      results_dir=results)
    for stored in ({"kind": "scripted"}, {"kind": "scripted", "simulator": "1" * 16}):  # none recorded, or another
        run_file = out / "run.json"
        run = json.loads(run_file.read_text())
        run_file.write_text(json.dumps({**run, "controller": stored}))
        with pytest.raises(ExperimentMismatch, match="made on another simulator"):  # the same config
            run_landscape(out, controller=ctrl, controller_id={"kind": "scripted", "simulator": "0" * 16},
                          envs=["structured"], config=config, results_dir=results)


def _flat(text: str) -> str:
    return re.sub(r"\s+", " ", re.sub(r"[│╭╮╰╯─]", " ", text))


@pytest.mark.parametrize("args, option, words", [
    (["--env", "cafe"], "--env", "unknown environment 'cafe'"),
    (["--samples", "0"], "--samples", ""),
    (["--results", "nowhere"], "--results", "not an oracle-experiment folder"),
    (["--report-only"], "--out", "no run.json"),
])
def test_cli_bad_options_exit_2_naming_the_option(tmp_path, monkeypatch, args, option, words):
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(app, ["landscape", "--out", str(tmp_path / "o"), "--controller", "scripted", *args])
    assert result.exit_code == 2, result.output
    text = _flat(result.output)
    assert f"'{option}'" in text and words in text
    assert not (tmp_path / "o").exists()
