"""The metric oracle (SPEC §8), the synthetic participant and the pair renderer."""
import numpy as np
import pytest
from scipy.special import expit

from experiments.oracle import (
    METRICS,
    PARTICIPANTS,
    MetricEvaluator,
    MetricOracle,
    PairRenderer,
    SyntheticParticipant,
    trajectory_features,
)
from sim import params as navparams
from sim.scripted import ScriptedController
from sim.trajectory import oracle_metrics


# ------------------------------------------------------------------ metric oracle

@pytest.mark.parametrize("metric", METRICS)
def test_metric_oracle_prefers_the_higher_metric_either_way_round(metric, make_traj):
    # a: more progress and never close to anyone; b: less progress and often close.
    a = make_traj(waypoint_dist=0.8, t_social=4.0)
    b = make_traj(waypoint_dist=0.3, t_social=1.0)
    oracle = MetricOracle(metric)
    ua, ub = oracle.utility_of(a), oracle.utility_of(b)
    assert ua == oracle_metrics(a)[metric] and ub == oracle_metrics(b)[metric]
    assert ua > ub
    assert oracle.prefer(a, b) is True
    assert oracle.prefer(b, a) is False


def test_metrics_disagree_where_they_should(make_traj):
    # Fast but crowding: best waypointDist, worst social; the mixed metric weighs both.
    fast = make_traj(waypoint_dist=0.9, t_social=1.0)
    slow = make_traj(waypoint_dist=0.2, t_social=4.0)
    assert MetricOracle("waypointDist").prefer(fast, slow)
    assert MetricOracle("social").prefer(slow, fast)
    assert MetricOracle("mixed").prefer(slow, fast)  # 10 x social dominates here


def test_metric_oracle_ties_go_to_a_fair_coin(make_traj):
    a, b = make_traj(), make_traj()
    rng = np.random.default_rng(0)
    wins = sum(MetricOracle("social").prefer(a, b, rng) for _ in range(400))
    assert 150 < wins < 250


def test_metric_oracle_rejects_unknown_metric():
    with pytest.raises(ValueError, match="unknown oracle metric"):
        MetricOracle("speed")


# ------------------------------------------------------------------ synthetic participant

def test_features_of_a_hand_made_trajectory(make_traj):
    f = trajectory_features(make_traj(v=0.7, omega=-0.3, t_social=2.0, stop_every=4))
    assert f["speed"] == pytest.approx(0.7) and f["cruise"] == pytest.approx(0.7)
    assert f["turning"] == pytest.approx(0.3)
    assert f["social"] == pytest.approx(-0.5)
    assert f["stops"] == pytest.approx(0.25)


def test_named_participants_like_what_their_names_say(make_traj):
    fast_close = make_traj(v=1.1, t_social=1.5, stop_every=10)
    slow_apart = make_traj(v=0.5, t_social=4.0)
    walking = make_traj(v=0.9, omega=0.1, t_social=3.5)
    speedy, cautious, cafe = (SyntheticParticipant.named(n) for n in ("speedy", "cautious", "cafe"))
    assert speedy.utility_of(fast_close) > speedy.utility_of(slow_apart)
    assert cautious.utility_of(slow_apart) > cautious.utility_of(fast_close)
    assert cafe.utility_of(walking) > max(cafe.utility_of(fast_close), cafe.utility_of(slow_apart))
    assert set(PARTICIPANTS) == {"speedy", "cautious", "cafe"}
    with pytest.raises(ValueError, match="unknown synthetic participant"):
        SyntheticParticipant.named("grumpy")


def test_participant_follows_its_utility_with_bradley_terry_noise(make_traj):
    person = SyntheticParticipant.named("speedy", temperature=1.0)
    a, b = make_traj(v=0.6), make_traj(v=0.5)
    du = person.utility_of(a) - person.utility_of(b)
    assert du > 0
    rng = np.random.default_rng(1)
    n = 4000
    wins = sum(person.prefer(a, b, rng) for _ in range(n))
    p = expit(du)
    assert wins / n == pytest.approx(p, abs=4 * np.sqrt(p * (1 - p) / n))
    assert 0.5 < wins / n < 0.99  # mostly, not always
    # Colder: almost always; temperature 0: always.
    cold = sum(person.prefer(a, b, rng, temperature=0.05) for _ in range(200))
    assert cold >= 195
    assert all(person.prefer(a, b, rng, temperature=0.0) for _ in range(50))
    assert not any(person.prefer(b, a, rng, temperature=0.0) for _ in range(50))


def test_noisy_judgement_needs_rng(make_traj):
    with pytest.raises(ValueError, match="rng"):
        SyntheticParticipant.named("cafe").prefer(make_traj(), make_traj(v=0.2))


# ------------------------------------------------------------------ rendering

@pytest.fixture(scope="module")
def renderer(structured_world):
    return PairRenderer(structured_world, ScriptedController(), n_agents=3, steps=40)


def test_both_sides_share_the_env_seed_and_the_oracle_judges_those_trajectories(renderer):
    rng = np.random.default_rng(3)
    pairs = navparams.sample(rng, (4, 2))
    rendered = renderer.render_pairs(pairs, seed=11)
    assert len(rendered) == 4
    for (a, b), (w1, w2) in zip(rendered, pairs):
        assert a.env_seed == b.env_seed == 11
        np.testing.assert_allclose(a.poses[0], b.poses[0])  # same starts
        np.testing.assert_allclose(a.waypoints[0], b.waypoints[0])  # same waypoints
        np.testing.assert_allclose(a.w[0], w1) and np.testing.assert_allclose(b.w[0], w2)
    oracle = MetricOracle("waypointDist")
    win, lose, first = renderer.judge(oracle, pairs, seed=11)
    for (a, b), f, wi, lo, (w1, w2) in zip(rendered, first, win, lose, pairs):
        assert f == (oracle.utility_of(a) >= oracle.utility_of(b))
        np.testing.assert_array_equal(wi, w1 if f else w2)
        np.testing.assert_array_equal(lo, w2 if f else w1)


def test_pairs_with_their_own_seeds_render_as_each_pair_alone(renderer):
    pairs = navparams.sample(np.random.default_rng(4), (3, 2))
    seeds = [21, 22, 23]
    rendered = renderer.render_pairs(pairs, seed=seeds)
    for (a, b), s, pair in zip(rendered, seeds, pairs):
        assert a.env_seed == b.env_seed == s
        (a1, b1), = renderer.render_pairs(pair[None], seed=s)
        np.testing.assert_array_equal(a.poses, a1.poses)  # batched = alone, exactly
        np.testing.assert_array_equal(b.poses, b1.poses)
        np.testing.assert_array_equal(a.waypoints[0], b.waypoints[0])
    assert not np.array_equal(rendered[0][0].poses[0], rendered[1][0].poses[0])  # other seed, other starts
    win, lose, first = renderer.judge(MetricOracle("social"), pairs, seed=seeds)
    assert win.shape == lose.shape == (3, 7) and first.shape == (3,)
    with pytest.raises(ValueError, match="2 seeds for 3 pairs"):
        renderer.render_pairs(pairs, seed=[1, 2])


def test_evaluator_means_over_seeds_and_caches(renderer):
    W = np.stack([navparams.BASELINES["max_max"], navparams.BASELINES["min_min"]])
    ev = MetricEvaluator(renderer, seeds=[5, 6])
    m = ev.metrics(W)
    by_seed = [[oracle_metrics(t) for t in renderer.render(W, s)] for s in (5, 6)]
    for metric in METRICS:
        expected = [np.mean([by_seed[k][i][metric] for k in range(2)]) for i in range(2)]
        np.testing.assert_allclose(m[metric], expected)
    calls = ev.rollout_calls
    np.testing.assert_allclose(ev.metric(W[::-1], "mixed"), m["mixed"][::-1])
    assert ev.rollout_calls == calls  # nothing re-rendered


def test_renderer_rejects_malformed_pairs(renderer):
    with pytest.raises(ValueError):
        renderer.render_pairs(np.zeros((2, 3, 7)), seed=0)
    bad = navparams.sample(np.random.default_rng(0), (1, 2))
    bad[0, 0, navparams.MAX_V] = 5.0
    with pytest.raises(ValueError, match="w_maxV"):
        renderer.render_pairs(bad, seed=0)
