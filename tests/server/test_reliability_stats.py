"""Krippendorff's alpha (nominal) against cases worked by hand."""
from __future__ import annotations

import pytest

from server.reliability import alpha_with_ci, krippendorff_alpha_nominal


def test_a_small_case_worked_by_hand():
    # Units: [a, a], [a, b], [b, b], [a, a, b].
    # Coincidences: u1: o_aa += 2; u2: o_ab += 1, o_ba += 1; u3: o_bb += 2;
    # u3 (m = 3, weight 1/2): ordered pairs aa x2, ab x2, ba x2 -> o_aa += 1, o_ab += 1, o_ba += 1.
    # o_aa = 3, o_ab = o_ba = 2, o_bb = 2; n_a = 5, n_b = 4, n = 9.
    # alpha = 1 - (n - 1) * (o_ab + o_ba) / (n_a n_b + n_b n_a) = 1 - 8 * 4 / 40 = 0.2
    assert krippendorff_alpha_nominal([["a", "a"], ["a", "b"], ["b", "b"], ["a", "a", "b"]]) == pytest.approx(0.2)


def test_perfect_chance_and_undefined():
    assert krippendorff_alpha_nominal([["a", "a"], ["b", "b"]]) == pytest.approx(1.0)
    # [a, b], [b, a]: o_ab = o_ba = 2, n_a = n_b = 2, n = 4: 1 - 3 * 4 / 8 = -0.5
    assert krippendorff_alpha_nominal([["a", "b"], ["b", "a"]]) == pytest.approx(-0.5)
    assert krippendorff_alpha_nominal([["a", "a"], ["a", "a"]]) is None  # no expected disagreement
    assert krippendorff_alpha_nominal([["a"], ["b"]]) is None  # nothing pairable
    out = alpha_with_ci([["a", "a"], ["b", "b"], ["a", "a"], ["b", "b", "b"], ["a"]])
    assert out["units"] == 4 and out["values"] == 9 and out["alpha"] == pytest.approx(1.0)
    assert out["ci95"] == [pytest.approx(1.0), pytest.approx(1.0)]
