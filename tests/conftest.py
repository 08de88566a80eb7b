"""Shared setup for the preference tests: one thread (2 shared cores), small configs."""
import os

# numpy's OpenBLAS reads this when it loads; harmless if numpy is already loaded.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

from preference import PreferenceConfig  # noqa: E402
from sim import params as navparams  # noqa: E402

torch.set_num_threads(1)


@pytest.fixture
def small_config() -> PreferenceConfig:
    """Algorithm 2 with the paper's structure but a budget a unit test can afford."""
    return PreferenceConfig(n_query=6, n_top=3, n_update=60, n_sample=200, n_forward=12)


@pytest.fixture
def sub_box():
    """``sub_box(rng, n, lo, hi)``: ``(n, 7)`` uniform w, normalised coordinates in [lo, hi]."""

    def draw(rng: np.random.Generator, n: int, lo: float, hi: float) -> np.ndarray:
        return navparams.denormalize(rng.uniform(lo, hi, size=(n, navparams.DIM)))

    return draw


@pytest.fixture(scope="session")
def structured_world():
    """The structured evaluation layout, compiled once per test session (a few seconds)."""
    from sim.bank import World

    return World.named("structured")


def fake_trajectory(*, T: int = 40, N: int = 2, w=None, v: float = 0.5, omega: float = 0.1,
                    waypoint_dist: float = 0.0, t_social: float = 4.0, stop_every: int = 0):
    """A hand-made :class:`sim.trajectory.Trajectory` with constant features (no simulator).

    ``waypoint_dist`` is the per-step r_waypointDist of every agent, ``t_social`` every step's
    time to collision, ``stop_every`` > 0 flags an emergency stop every that many steps.
    """
    from sim.env import REWARD_PARTS
    from sim.trajectory import Trajectory

    w = np.asarray(navparams.BASELINES["mid_mid"] if w is None else w, dtype=np.float64)
    parts = np.zeros((T, N, len(REWARD_PARTS)))
    parts[..., REWARD_PARTS.index("waypointDist")] = waypoint_dist
    stop = np.zeros((T, N), bool)
    if stop_every:
        stop[::stop_every] = True
    return Trajectory("fake", 0, 0, np.repeat(w[None], N, axis=0), np.zeros((T + 1, N, 3)),
                      np.full((T, N), float(v)), np.full((T, N), float(omega)), parts, stop,
                      np.zeros((T, N), bool), np.full((T, N), float(t_social)), np.zeros((T + 1, N, 2)))


@pytest.fixture
def make_traj():
    """``make_traj(**kw)``: :func:`fake_trajectory`."""
    return fake_trajectory
