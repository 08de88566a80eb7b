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
