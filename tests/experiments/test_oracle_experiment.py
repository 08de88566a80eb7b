"""The oracle experiment at a tiny budget: its JSON, resuming, the report's numbers."""
import json

import numpy as np
import pytest

from experiments.experiment import (
    ExperimentConfig,
    ExperimentMismatch,
    check_run,
    eval_seeds,
    pair_query_seeds,
    pending,
    query_seed,
    run_experiment,
)
from experiments.report import checks, load_cells, summarize, table_markdown, write_report
from sim import params as navparams
from sim.scripted import ScriptedController

TINY = ExperimentConfig(iterations=2, n_query=3, n_update=30, n_sample=30, n_forward=4, n_agents=3,
                        steps=30, eval_seeds=2, top_k=4)
SCRIPTED = {"kind": "scripted"}


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory, structured_world):
    out = tmp_path_factory.mktemp("oracle")
    written = run_experiment(out, metrics=["mixed", "social"], envs=["structured"], trials=1,
                             methods=["alg2", "random"], controller=ScriptedController(),
                             controller_id=SCRIPTED, config=TINY, worlds={"structured": structured_world})
    return out, written


def test_tiny_run_writes_every_cell_with_its_curves(tiny_run):
    out, written = tiny_run
    assert sorted(written) == sorted([
        "baselines__structured__t0.json",
        "mixed__structured__t0__alg2.json", "mixed__structured__t0__random.json",
        "social__structured__t0__alg2.json", "social__structured__t0__random.json"])
    cell = json.loads((out / "cells" / "mixed__structured__t0__alg2.json").read_text())
    assert (cell["metric"], cell["env"], cell["trial"], cell["method"]) == ("mixed", "structured", 0, "alg2")
    assert [r["queries"] for r in cell["iterations"]] == [3, 6]
    for row in cell["iterations"]:
        # Only judged w are returned: after iteration 1 there are n_query = 3 of them.
        assert row["top_k"] == min(TINY.top_k, TINY.n_query * row["iteration"])
        assert np.isfinite([row["top1"], row["top10_mean"], row["compute_s"], row["query_s"],
                            row["eval_s"]]).all()
        navparams.validate(np.array(row["top1_w"]))
    # By default one env seed per pair; fresh evaluation seeds: none of them is a query seed.
    assert cell["query_seeds"] == [pair_query_seeds(0, 0, 3), pair_query_seeds(0, 1, 3)]
    assert cell["eval_seeds"] == eval_seeds(0, 2)
    assert not {s for it in cell["query_seeds"] for s in it} & set(cell["eval_seeds"])
    base = json.loads((out / "cells" / "baselines__structured__t0.json").read_text())
    assert set(base["baselines"]) == set(navparams.BASELINES)
    assert set(base["baselines"]["mid_mid"]) == {"waypointDist", "social", "mixed"}
    # Each file names the machine it was made on: reruns are exact on that machine only.
    import torch

    for doc in (cell, base):
        assert doc["machine"]["torch"] == torch.__version__ and doc["machine"]["cpu"]
        assert isinstance(doc["machine"]["avx512"], bool)


def test_alg2_cells_keep_what_it_could_have_returned(tiny_run):
    out, _ = tiny_run
    cell = json.loads((out / "cells" / "mixed__structured__t0__alg2.json").read_text())
    c = cell["final_candidates"]
    n = TINY.iterations * TINY.n_query  # the judged members of D_params
    assert len(c["w"]) == len(c["score"]) == len(c["metric"]) == n
    last = cell["iterations"][-1]
    # The returned top-1 is the candidate with the highest score, scored on the same seeds.
    i = int(np.argmax(c["score"]))
    assert c["w"][i] == last["top1_w"] and c["metric"][i] == pytest.approx(last["top1"])
    assert "final_candidates" not in json.loads((out / "cells" / "mixed__structured__t0__random.json").read_text())
    results = summarize(*load_cells(out))
    cand = results["summary"]["mixed"]["structured"]["methods"]["alg2"]["candidates"]
    assert cand["best_mean"] == pytest.approx(max(c["metric"]))
    assert cand["top1_rank"] == [1 + sum(m > c["metric"][i] for m in c["metric"])]
    assert "best candidate" in table_markdown(results)


def test_an_alg2_cell_from_before_the_last_w_new_rule_is_run_again(tiny_run, tmp_path):
    import shutil

    out, _ = tiny_run
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    name = "mixed__structured__t0__alg2.json"
    cell = json.loads((copy / "cells" / name).read_text())
    del cell["final_candidates"]  # what an Algorithm 2 cell of older code looks like
    (copy / "cells" / name).write_text(json.dumps(cell))
    assert pending(copy, ["mixed", "social"], ["structured"], 1, ["alg2", "random"]) == [
        ("structured", 0, "mixed", "alg2")]
    assert "1 Algorithm 2 cells predate" in table_markdown(summarize(*load_cells(copy)))


def test_run_trial_gives_algorithm_2_the_net_settings_asked_for(structured_world, monkeypatch, tmp_path):
    import dataclasses

    import experiments.experiment as experiment
    from experiments.oracle import MetricEvaluator, PairRenderer

    seen = []
    original = experiment.make_method
    monkeypatch.setattr(experiment, "make_method",
                        lambda name, config, **kw: seen.append(config) or original(name, config, **kw))
    small = dataclasses.replace(TINY, iterations=1)
    pref = dataclasses.replace(small.preference_config(), hidden=(5,), prior_sigma=0.5)
    renderer = PairRenderer(structured_world, ScriptedController(), n_agents=2, steps=10)
    cell = experiment.run_trial("alg2", "social", renderer, MetricEvaluator(renderer, [7]), 0, small,
                                preference_config=pref)
    assert seen == [pref]
    assert cell["model"]["hidden"] == [5] and cell["model"]["prior_sigma"] == 0.5
    # A cell of other net settings is not current for a run with the default ones.
    from experiments.experiment import cell_is_current

    path = tmp_path / "social__structured__t0__alg2.json"
    path.write_text(json.dumps(cell))
    assert cell_is_current(path, pref.to_dict())
    assert not cell_is_current(path, small.preference_config().to_dict())


def test_top1_is_scored_like_a_baseline_on_the_same_seeds(tiny_run, structured_world):
    """Re-scoring the reported top-1 w independently gives the reported number."""
    from experiments.oracle import MetricEvaluator, PairRenderer

    out, _ = tiny_run
    cell = json.loads((out / "cells" / "social__structured__t0__random.json").read_text())
    last = cell["iterations"][-1]
    renderer = PairRenderer(structured_world, ScriptedController(), n_agents=TINY.n_agents, steps=TINY.steps)
    ev = MetricEvaluator(renderer, cell["eval_seeds"])
    assert ev.metric(np.array([last["top1_w"]]), "social")[0] == pytest.approx(last["top1"])


def test_results_json_table_and_figure(tiny_run):
    out, _ = tiny_run
    results = write_report(out)
    on_disk = json.loads((out / "results.json").read_text())
    assert on_disk["format"] == "prefnav-oracle-results"
    assert on_disk["metrics"] == ["social", "mixed"] and on_disk["envs"] == ["structured"]
    assert on_disk["methods"] == ["alg2", "random"]
    entry = on_disk["summary"]["mixed"]["structured"]
    assert entry["best_baseline"]["name"] in navparams.BASELINES
    assert entry["best_baseline"]["mean"] == max(b["mean"] for b in entry["baselines"].values())
    for method in ("alg2", "random"):
        me = entry["methods"][method]
        assert me["queries"] == [3, 6] and len(me["top1_mean"]) == len(me["top10_mean"]) == 2
        assert me["compute_s_per_iteration"] >= 0
    assert on_disk["controller"] == SCRIPTED and on_disk["config"] == TINY.to_dict()
    assert results["checks"]["budget"] == 6
    table = (out / "table.md").read_text()
    assert "| mixed | structured | Algorithm 2 (n=1) |" in table and "6 queries" in table
    assert (out / "figure.png").stat().st_size > 10_000


def test_rerun_skips_finished_cells_and_refuses_another_config(tiny_run, structured_world):
    out, _ = tiny_run
    assert pending(out, ["mixed", "social"], ["structured"], 1, ["alg2", "random"]) == []
    again = run_experiment(out, metrics=["mixed", "social"], envs=["structured"], trials=1,
                           methods=["alg2", "random"], controller=ScriptedController(),
                           controller_id=SCRIPTED, config=TINY, worlds={"structured": structured_world})
    assert again == []
    with pytest.raises(ExperimentMismatch, match="another run"):
        run_experiment(out, metrics=["mixed"], envs=["structured"], trials=1, methods=["alg2"],
                       controller=ScriptedController(), controller_id=SCRIPTED,
                       config=ExperimentConfig(iterations=3, n_query=3, n_update=30, n_sample=30,
                                               n_forward=4, n_agents=3, steps=30, eval_seeds=2, top_k=4),
                       worlds={"structured": structured_world})
    with pytest.raises(ExperimentMismatch):
        run_experiment(out, metrics=["mixed"], envs=["structured"], trials=1, methods=["alg2"],
                       controller=ScriptedController(), controller_id={"kind": "policy", "sha256": "x"},
                       config=TINY, worlds={"structured": structured_world})


def test_a_cell_finished_by_another_process_meanwhile_is_not_run_again(tmp_path, structured_world, monkeypatch):
    """Two processes may share a folder: a cell that appears while this one works is skipped."""
    import experiments.experiment as experiment

    real, ran = experiment.run_trial, []

    def run_and_let_the_other_process_finish_random(method, metric, *args, **kwargs):
        ran.append(method)
        cell = real(method, metric, *args, **kwargs)
        experiment.write_json(tmp_path / "cells" / experiment.cell_name(metric, "structured", 0, "random"), cell)
        return cell

    monkeypatch.setattr(experiment, "run_trial", run_and_let_the_other_process_finish_random)
    written = run_experiment(tmp_path, metrics=["social"], envs=["structured"], trials=1,
                             methods=["alg2", "random"], controller=ScriptedController(),
                             controller_id=SCRIPTED, config=TINY, worlds={"structured": structured_world})
    assert ran == ["alg2"]
    assert "social__structured__t0__random.json" not in written
    assert pending(tmp_path, ["social"], ["structured"], 1, ["alg2", "random"]) == []


def test_pair_seeds_are_disjoint_and_recorded_per_pair(tmp_path, structured_world, monkeypatch):
    per_pair = [s for t in range(3) for it in range(10) for s in pair_query_seeds(t, it, 10)]
    shared = {query_seed(t, it) for t in range(3) for it in range(10)}
    fresh = {s for t in range(3) for s in eval_seeds(t, 3)}
    assert len(set(per_pair)) == len(per_pair) == 300
    assert not set(per_pair) & shared and not set(per_pair) & fresh
    from experiments.oracle import PairRenderer

    rendered_with = []
    real_judge = PairRenderer.judge

    def judge_and_record(self, judge, pairs, seed, *args, **kwargs):
        rendered_with.append(seed)
        return real_judge(self, judge, pairs, seed, *args, **kwargs)

    monkeypatch.setattr(PairRenderer, "judge", judge_and_record)
    shared_config = ExperimentConfig(**{**TINY.to_dict(), "pair_seeds": False})
    for config, out in ((TINY, tmp_path / "per_pair"), (shared_config, tmp_path / "shared")):
        rendered_with.clear()
        run_experiment(out, metrics=["social"], envs=["structured"], trials=1, methods=["random"],
                       controller=ScriptedController(), controller_id=SCRIPTED, config=config,
                       worlds={"structured": structured_world})
        if config.pair_seeds:
            expected = [pair_query_seeds(0, it, TINY.n_query) for it in range(TINY.iterations)]
        else:
            expected = [query_seed(0, it) for it in range(TINY.iterations)]
        assert rendered_with == expected  # what the queries were rendered with, not only what is recorded
        cell = json.loads((out / "cells" / "social__structured__t0__random.json").read_text())
        assert cell["query_seeds"] == expected
    # A folder is tied to its setting: a rerun with the other one into it is refused.
    with pytest.raises(ExperimentMismatch):
        check_run(tmp_path / "per_pair", shared_config, SCRIPTED)
    with pytest.raises(ExperimentMismatch):
        check_run(tmp_path / "shared", TINY, SCRIPTED)


def test_a_run_json_from_before_pair_seeds_is_read_as_it_was_made(tmp_path):
    # pair_seeds came in off and is on by default now: a run.json without it ran with shared seeds.
    old = {k: v for k, v in TINY.to_dict().items() if k != "pair_seeds"}
    (tmp_path / "run.json").write_text(json.dumps({"format": "prefnav-oracle-run", "version": 1, "config": old,
                                                   "controller": SCRIPTED}))
    assert ExperimentConfig.from_dict(old).pair_seeds is False
    check_run(tmp_path, ExperimentConfig(**{**TINY.to_dict(), "pair_seeds": False}), SCRIPTED)
    # Today's default is refused, and the refusal names the flag that matches the folder.
    with pytest.raises(ExperimentMismatch, match=r"it ran with pair_seeds=False \(--iteration-seed\), this with True"):
        check_run(tmp_path, TINY, SCRIPTED)
    # A run.json without a config is not read as one of all defaults.
    (tmp_path / "run.json").write_text(json.dumps({"format": "prefnav-oracle-run", "version": 1,
                                                   "controller": SCRIPTED}))
    with pytest.raises(ExperimentMismatch):
        check_run(tmp_path, ExperimentConfig(), SCRIPTED)


def test_bad_experiment_arguments(tmp_path):
    with pytest.raises(ValueError, match="unknown metric"):
        run_experiment(tmp_path, metrics=["speed"], controller=None, controller_id=SCRIPTED, config=TINY)
    with pytest.raises(ValueError, match="unknown environment"):
        run_experiment(tmp_path, envs=["cafe"], controller=None, controller_id=SCRIPTED, config=TINY)
    with pytest.raises(ValueError, match="n_query"):
        ExperimentConfig(n_query=1)


def _fake_cell(metric, env, trial, method, top1):
    return {"format": "prefnav-oracle-cell", "metric": metric, "env": env, "trial": trial, "method": method,
            "iterations": [{"iteration": i + 1, "queries": 10 * (i + 1), "top1": v, "top10_mean": v - 1,
                            "top_k": 10, "top1_w": list(navparams.BASELINES["mid_mid"]),
                            "compute_s": 0.5, "query_s": 1.0, "eval_s": 1.0} for i, v in enumerate(top1)]}


def test_summary_statistics_and_acceptance_counts():
    cfg = ExperimentConfig().to_dict()
    run = {"config": cfg, "controller": SCRIPTED}
    cells, bases = [], []
    for t in range(3):
        # structured: alg2 climbs to 10 + t; random stays at 8; unstructured: alg2 below baseline.
        cells.append(_fake_cell("mixed", "structured", t, "alg2", [5.0 + t, 7.0, 8.0, 9.0, 10.0 + t,
                                                                   10.0, 10.0, 10.0, 10.0, 10.0 + t]))
        cells.append(_fake_cell("mixed", "structured", t, "random", [8.0] * 10))
        cells.append(_fake_cell("mixed", "unstructured", t, "alg2", [1.0] * 10))
        cells.append(_fake_cell("mixed", "unstructured", t, "random", [2.0] * 10))
        for env in ("structured", "unstructured"):
            bases.append({"format": "prefnav-oracle-cell", "env": env, "trial": t, "baselines": {
                n: {"waypointDist": 0.0, "social": 0.0, "mixed": (9.0 if n == "max_mid" else 3.0) + t}
                for n in navparams.BASELINES}})
    res = summarize(run, cells, bases)
    s = res["summary"]["mixed"]["structured"]
    assert s["best_baseline"] == {"name": "max_mid", "mean": 10.0, "sd": pytest.approx(1.0)}
    alg = s["methods"]["alg2"]
    assert alg["top1_mean"][1] == 7.0 and alg["top1_sd"][1] == 0.0
    assert alg["top1_mean"][-1] == pytest.approx(11.0) and alg["top1_sd"][-1] == pytest.approx(1.0)
    ch = checks(res["summary"])
    assert ch["budget"] == 100
    assert ch["alg2_ge_best_baseline"] == {"count": 1, "of": 2, "cells": ["mixed/structured"]}
    assert ch["alg2_ge_random"] == {"count": 1, "of": 2, "cells": ["mixed/structured"]}
    table = table_markdown(res)
    assert "20 queries | 50 queries | 100 queries" in table
    assert "| mixed | structured | Algorithm 2 (n=3) | 7.0 ± 0.0 | 11.0 ± 1.0 | 11.0 ± 1.0 | 0.50 |" in table
    assert "best baseline `max_mid`" in table
