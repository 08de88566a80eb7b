"""Trajectory files (versioned npz) and the numbers derived from them (SPEC §8, §9)."""
from __future__ import annotations

import io
import math

import numpy as np
import pytest

from sim import params as P
from sim.errors import TrajectoryFormatError
from sim.trajectory import (VERSION, Trajectory, oracle_metrics, overlay_series, social_time_score,
                            summary)


def tiny(max_v: float = 0.5) -> Trajectory:
    """T = 3 steps, N = 2 agents, every number chosen by hand."""
    w = np.tile(P.BASELINES["mid_mid"], (2, 1))
    w[:, P.MAX_V] = max_v
    # parts columns: base, waypointDist, waypoint, stop, social
    parts = np.zeros((3, 2, 5))
    parts[..., 0] = -0.01
    parts[:, :, 1] = [[0.5, -0.2], [0.1, 0.0], [0.3, 0.4]]
    parts[2, 0, 2] = 1.0
    stop = np.array([[False, True], [False, False], [True, False]])
    collision = np.array([[False, False], [True, False], [True, False]])
    parts[..., 3] = np.where(stop | collision, -0.55, 0.0)
    t_social = np.array([[4.0, 1.0], [2.0, 4.0], [0.4, 3.0]])
    parts[..., 4] = np.where(t_social < 2.0, -0.5, 0.0)
    poses = np.arange(4 * 2 * 3, dtype=np.float64).reshape(4, 2, 3) / 10
    return Trajectory("cafe", 0, 7, w, poses, v=np.array([[0.1, -0.2], [0.3, 0.0], [0.5, 0.6]]),
                      omega=np.array([[0.0, 0.1], [-0.2, 0.3], [0.0, -0.4]]), parts=parts, stop=stop,
                      collision=collision, t_social=t_social, waypoints=np.ones((4, 2, 2)),
                      controller="hand")


def test_overlay_series_by_hand():
    tr = tiny(max_v=0.5)
    s = overlay_series(tr)
    np.testing.assert_allclose(s["v"], tr.v)
    np.testing.assert_allclose(s["omega"], tr.omega)
    np.testing.assert_allclose(s["r_stop"], [[0, -1], [-1, 0], [-1, 0]])  # w_stop = -1
    np.testing.assert_allclose(s["t_social"], tr.t_social)
    np.testing.assert_allclose(s["min_t_social"], [1.0, 2.0, 0.4])
    # r_waypointDist ~ 1/sqrt(w_maxV): recomputed for w_maxV = 1 it is sqrt(0.5) of the recorded.
    k = math.sqrt(0.5)
    np.testing.assert_allclose(s["cum_waypointDist"], np.cumsum([0.3 * k, 0.1 * k, 0.7 * k]))
    np.testing.assert_allclose(s["cum_stop"], [-1, -2, -3])
    # r_socialTimeScore = -max(0, 1 - t/4): per step sums -(0 + 0.75), -(0.5 + 0), -(0.9 + 0.25)
    np.testing.assert_allclose(s["cum_socialTimeScore"], np.cumsum([-0.75, -0.5, -1.15]))
    for key in ("cum_waypointDist", "cum_stop", "cum_socialTimeScore", "min_t_social"):
        assert s[key].shape == (3,)


def test_social_time_score():
    np.testing.assert_allclose(social_time_score([0.0, 1.0, 4.0, 5.0]), [-1.0, -0.75, 0.0, 0.0])


def test_summary_and_oracle_metrics_by_hand():
    tr = tiny(max_v=0.5)
    s = summary(tr)
    assert set(s) == {"mean_speed", "mean_abs_angular", "waypoints_per_agent", "stops_per_agent",
                      "collisions_per_agent", "mean_t_social", "min_t_social", "score"}
    assert s["mean_speed"] == pytest.approx(np.abs(tr.v).mean())
    assert s["mean_abs_angular"] == pytest.approx(1.0 / 6)
    assert s["waypoints_per_agent"] == 0.5
    assert s["stops_per_agent"] == 0.5  # a stop in the same step as a collision counts once, as a collision
    assert s["collisions_per_agent"] == 1.0
    assert s["min_t_social"] == 0.4 and s["mean_t_social"] == pytest.approx(14.4 / 6)
    expected = -0.01 * 6 + 0.1 * 1.1 + 1.0 - 0.55 * 3 - 0.5 * 2  # 3 stop-or-collision, 2 social
    assert s["score"] == pytest.approx(expected)
    m = oracle_metrics(tr)
    assert m["waypointDist"] == pytest.approx(1.1 * math.sqrt(0.5))
    assert m["social"] == -4.0  # t_social < 4 in four agent-steps
    assert m["mixed"] == pytest.approx(m["waypointDist"] - 40.0)


def test_file_round_trip(tmp_path):
    tr = tiny()
    path = tmp_path / "t.npz"
    tr.save(path)
    back = Trajectory.load(path)
    assert (back.layout, back.layout_seed, back.env_seed, back.controller) == ("cafe", 0, 7, "hand")
    assert back.dt == tr.dt and back.steps == 3 and back.n_agents == 2
    for name in ("w", "stop", "collision"):
        np.testing.assert_array_equal(getattr(back, name), getattr(tr, name))
    for name in ("poses", "v", "omega", "parts", "t_social", "waypoints"):
        np.testing.assert_allclose(getattr(back, name), getattr(tr, name), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(back.reward(), tr.reward(), atol=1e-6)


def test_a_500_step_10_agent_file_is_compact(cafe_world):
    from sim.rollout import rollout
    from sim.scripted import ScriptedController

    tr = rollout(cafe_world, ScriptedController(), P.BASELINES["mid_mid"], n_agents=10, steps=500)[0]
    assert len(tr.to_bytes()) < 150_000


@pytest.mark.parametrize("payload", [b"", b"definitely not numpy", b"PK\x03\x04garbage"])
def test_bad_bytes_are_a_format_error(payload):
    with pytest.raises(TrajectoryFormatError):
        Trajectory.from_bytes(payload)


def test_other_npz_files_and_versions_are_refused():
    buf = io.BytesIO()
    np.savez(buf, x=np.zeros(3))
    with pytest.raises(TrajectoryFormatError, match="not a prefnav trajectory"):
        Trajectory.from_bytes(buf.getvalue())
    z = dict(np.load(io.BytesIO(tiny().to_bytes())))
    z["version"] = np.array(VERSION + 1)
    buf = io.BytesIO()
    np.savez(buf, **z)
    with pytest.raises(TrajectoryFormatError, match=f"version {VERSION + 1}"):
        Trajectory.from_bytes(buf.getvalue())
