"""``preference.replay``: a replayed cell is the cell, and the extra numbers fit together."""
import numpy as np

from preference.experiment import ExperimentConfig, eval_seeds, run_trial
from preference.oracle import MetricEvaluator, PairRenderer
from preference.replay import matches, replay
from sim.scripted import ScriptedController


def test_replay_reports_consistent_counts(structured_world, monkeypatch):
    import preference.oracle as oracle

    monkeypatch.setattr(oracle.World, "named", classmethod(lambda cls, name: structured_world))
    cfg = ExperimentConfig(iterations=2, n_query=3, n_update=20, n_sample=20, n_forward=4, n_agents=2,
                           steps=15, eval_seeds=1, top_k=3)
    renderer = PairRenderer(structured_world, ScriptedController(), n_agents=2, steps=15)
    stored = run_trial("alg2", "waypointDist", renderer, MetricEvaluator(renderer, eval_seeds(0, 1)), 0, cfg,
                       env="structured")
    doc = replay("waypointDist", "structured", 0, ScriptedController(), cfg, posterior_draws=3, big_forward=20,
                 stored=stored)
    assert doc["matches_stored_cell"] is True  # the rerun is the cell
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
