"""``experiments.replay``: a replayed cell is the cell, and the extra numbers fit together; with
``--results`` a folder that could not match (another simulator, another controller, no such
cell) is refused before a minute of rerunning."""
import json

import numpy as np
import pytest

from experiments.experiment import ExperimentConfig, controller_identity, eval_seeds, run_trial
from experiments.oracle import MetricEvaluator, PairRenderer
from experiments.replay import main, matches, replay
from sim.scripted import ScriptedController


def test_replay_reports_consistent_counts(structured_world, monkeypatch):
    import experiments.oracle as oracle

    monkeypatch.setattr(oracle.World, "named", classmethod(lambda cls, name: structured_world))
    cfg = ExperimentConfig(iterations=2, n_query=3, n_update=20, n_sample=20, n_forward=4, n_agents=2,
                           steps=15, eval_seeds=1, top_k=3)
    renderer = PairRenderer(structured_world, ScriptedController(), n_agents=2, steps=15)
    stored = run_trial("alg2", "waypointDist", renderer, MetricEvaluator(renderer, eval_seeds(0, 1)), 0, cfg,
                       env="structured")
    doc = replay("waypointDist", "structured", 0, ScriptedController(), cfg, posterior_draws=3, big_forward=20,
                 stored=stored)
    assert doc["matches_stored_cell"] is True  # the rerun is the cell
    assert doc["same_machine_as_stored"] is True
    other = dict(stored, iterations=[dict(r, top1=r["top1"] + 1) for r in stored["iterations"]])
    assert not matches(stored, other)
    n = cfg.iterations * cfg.n_query
    hist = doc["comparisons_per_candidate_histogram"]
    assert sum(hist) == n  # every candidate counted once
    # 2 iterations x 3 queries x 2 sides, all of them candidates (the initial and the first W_new).
    assert sum(k * c for k, c in enumerate(hist)) == 2 * 3 * 2
    # The top-1's rank follows from the stored candidates.
    m = np.array(stored["final_candidates"]["metric"])
    top = int(np.argmax(stored["final_candidates"]["score"]))
    assert doc["top1_rank"] == 1 + int(np.sum(m > m[top]))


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


@pytest.mark.filterwarnings("ignore:An input array is constant")  # tiny social cells: every metric is 0
def test_all_replays_every_cell_once_and_summarizes(structured_world, monkeypatch, tmp_path, capsys):
    import experiments.oracle as oracle
    from experiments.experiment import run_experiment

    monkeypatch.setattr(oracle.World, "named", classmethod(lambda cls, name: structured_world))
    cfg = ExperimentConfig(iterations=2, n_query=3, n_update=20, n_sample=20, n_forward=4, n_agents=2,
                           steps=15, eval_seeds=1, top_k=3)
    ctrl = ScriptedController()
    out = tmp_path / "run"
    run_experiment(out, metrics=["waypointDist", "social"], envs=["structured"], trials=1, methods=["alg2"],
                   controller=ctrl, controller_id=controller_identity(ctrl), config=cfg,
                   worlds={"structured": structured_world})
    lines = tmp_path / "replay.jsonl"
    args = ["--all", "--controller", "scripted", "--results", str(out), "--out", str(lines), "--big-forward", "50"]
    main(args)
    rows = [json.loads(x) for x in lines.read_text().splitlines()]
    assert sorted(r["metric"] for r in rows) == ["social", "waypointDist"]
    assert all(r["matches_stored_cell"] and r["big_forward"] == 50 for r in rows)
    for r in rows:  # the precise return is one of the candidates the stored cell scored
        stored = json.loads((out / "cells" / f"{r['metric']}__structured__t0__alg2.json").read_text())
        assert r["top1_metric_big_forward"] in stored["final_candidates"]["metric"]
        assert r["top1_metric"] == stored["iterations"][-1]["top1"]
    table = capsys.readouterr().out
    assert "| waypointDist | structured |" in table and "Top-1 at least the best baseline:" in table
    main(args)  # nothing left to replay: no line is added
    assert len(lines.read_text().splitlines()) == 2
    with pytest.raises(SystemExit):
        main(["--all", "--controller", "scripted", "--results", str(out)])  # no --out
