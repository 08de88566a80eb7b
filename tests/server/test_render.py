"""Rendering an iteration's pairs in batches, with the shipped policy."""
from __future__ import annotations

import numpy as np
import pytest

from server import render
from server.render import Renderer
from sim import params as P

STEPS, AGENTS = 60, 4


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    r = Renderer("policy")
    assert r.controller is not None and r.kind == "policy"  # the checkpoint, not the fallback
    return r


def _pairs(n: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    W = P.sample(np.random.default_rng(seed), 2 * n)
    return [(W[2 * i], W[2 * i + 1]) for i in range(n)]


def test_pairs_rendered_together_are_the_pairs_rendered_alone(renderer, monkeypatch):
    monkeypatch.setattr(render, "PAIRS_PER_BATCH", 2)  # 5 pairs: batches of 2, 2 and 1
    pairs, seeds = _pairs(5), [11, 12, 13, 14, 10_000_019]
    together = list(renderer.render_pairs("cafe", pairs, AGENTS, STEPS, seeds))
    assert len(together) == 5
    for (w1, w2), seed, (t1, t2) in zip(pairs, seeds, together):
        # Both sides of a pair: one env seed, the same starts and waypoints, their own w.
        assert t1.env_seed == t2.env_seed == seed
        np.testing.assert_array_equal(t1.poses[0], t2.poses[0])
        np.testing.assert_array_equal(t1.waypoints[0], t2.waypoints[0])
        np.testing.assert_array_equal(t1.w[0], w1)
        np.testing.assert_array_equal(t2.w[0], w2)
        (alone,) = renderer.render_pairs("cafe", [(w1, w2)], AGENTS, STEPS, [seed])
        for a, b in zip(alone, (t1, t2)):
            # Bit for bit: the policy pads small batches so that its rounding never depends
            # on what else is in the rollout (policies.policy.MIN_ACT_ROWS).
            for name in ("poses", "v", "omega", "parts", "stop", "collision", "t_social", "waypoints"):
                np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    starts = [t1.poses[0] for t1, _ in together]
    assert all(not np.allclose(starts[i], starts[j]) for i in range(5) for j in range(i))


def test_progress_rises_to_one_in_few_reports(renderer, monkeypatch):
    monkeypatch.setattr(render, "PAIRS_PER_BATCH", 2)
    seen: list[float] = []
    out = renderer.render_pairs("cafe", _pairs(3, seed=1), AGENTS, STEPS, [1, 2, 3], progress=seen.append)
    assert seen == []  # nothing is rendered before the pairs are asked for
    assert len(list(out)) == 3
    assert seen[-1] == pytest.approx(1.0)
    assert all(b > a for a, b in zip(seen, seen[1:]))
    assert 10 <= len(seen) <= 21  # about every 5% of the work, not every step (each is a write)


def test_seeds_must_match_pairs(renderer):
    # Refused when called, not later when the pairs are read.
    with pytest.raises(ValueError, match="2 pairs but 1 env seeds"):
        renderer.render_pairs("cafe", _pairs(2), AGENTS, STEPS, [1])
    with pytest.raises(ValueError, match="integer"):
        renderer.render_pairs("cafe", _pairs(2), AGENTS, STEPS, [1.5, 2.5])
    assert list(renderer.render_pairs("cafe", [], AGENTS, STEPS, [])) == []
