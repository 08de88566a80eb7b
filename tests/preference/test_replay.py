"""``preference.replay``: a replayed cell is the cell, and the extra numbers fit together."""
import numpy as np

from preference.experiment import ExperimentConfig
from preference.replay import replay
from sim.scripted import ScriptedController


def test_replay_reports_consistent_counts(structured_world, monkeypatch):
    import preference.oracle as oracle

    monkeypatch.setattr(oracle.World, "named", classmethod(lambda cls, name: structured_world))
    cfg = ExperimentConfig(iterations=2, n_query=3, n_update=20, n_sample=20, n_forward=4, n_agents=2,
                           steps=15, eval_seeds=1, top_k=3)
    doc = replay("waypointDist", "structured", 0, ScriptedController(), cfg, posterior_draws=3, big_forward=20)
    n = cfg.iterations * cfg.n_query
    hist = doc["comparisons_per_candidate_histogram"]
    assert sum(hist) == n  # every candidate counted once
    # 2 iterations x 3 queries x 2 sides, all of them candidates (the initial and the first W_new).
    assert sum(k * c for k, c in enumerate(hist)) == 2 * 3 * 2
    assert 1 <= doc["top1_rank"] <= n and doc["best_candidate_metric"] >= doc["top1_metric"]
    assert len(doc["top1_under_other_posterior_samples"]) == 3
    assert 0 <= doc["same_top1_under_other_posterior_samples"] <= 3
    assert np.isfinite(doc["mc_sd_of_mu_median"])
