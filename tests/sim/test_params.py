"""NavParams (SPEC §1): bounds, baselines, sampling, normalisation, CLI parsing."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sim import params as P
from sim.errors import ParamsError


def test_table_i_bounds_in_spec_order():
    assert P.NAMES == ("w_stop", "w_socialLimit", "w_social", "w_maxV", "w_accV", "w_maxW", "w_accW")
    np.testing.assert_allclose(P.LOW, [-1, 0, -1, 0.33, 0.5, 0.33, 0.25 * math.pi])
    np.testing.assert_allclose(P.HIGH, [0, 4, 0, 1.2, 2.0, 1.2, math.pi])


@pytest.mark.parametrize("name, expected", [
    ("min_min", (-0.1, 0, 0, 0.33, 0.5, 0.33, 0.25 * math.pi)),
    ("mid_mid", (-0.55, 2, -0.5, 0.75, 1.25, 0.75, 0.625 * math.pi)),
    ("max_max", (-1, 4, -1, 1.2, 2, 1.2, math.pi)),
    ("min_max", (-0.1, 0, 0, 1.2, 2, 1.2, math.pi)),
    ("max_min", (-1, 4, -1, 0.33, 0.5, 0.33, 0.25 * math.pi)),
])
def test_table_ii_baselines(name, expected):
    np.testing.assert_allclose(P.BASELINES[name], expected)


def test_nine_baselines_all_inside_the_bounds():
    assert len(P.BASELINES) == 9
    for w in P.BASELINES.values():
        P.validate(w)


def test_sample_is_uniform_in_the_box():
    w = P.sample(np.random.default_rng(0), (4000,))
    assert w.shape == (4000, 7)
    assert np.all(w >= P.LOW) and np.all(w <= P.HIGH)
    assert np.all(np.abs(w.mean(axis=0) - (P.LOW + P.HIGH) / 2) < 0.05 * (P.HIGH - P.LOW))
    assert P.sample(np.random.default_rng(0)).shape == (7,)
    assert P.sample(np.random.default_rng(1), 3).shape == (3, 7)


def test_normalize_maps_bounds_to_minus_one_one_and_round_trips():
    np.testing.assert_allclose(P.normalize(P.LOW), -1.0)
    np.testing.assert_allclose(P.normalize(P.HIGH), 1.0)
    np.testing.assert_allclose(P.normalize((P.LOW + P.HIGH) / 2), 0.0, atol=1e-12)
    w = P.sample(np.random.default_rng(2), (5, 3))
    np.testing.assert_allclose(P.denormalize(P.normalize(w)), w)
    np.testing.assert_allclose(P.normalize(P.denormalize(np.linspace(-1, 1, 7))), np.linspace(-1, 1, 7), atol=1e-12)


def test_parse_baseline_name_and_seven_numbers():
    np.testing.assert_array_equal(P.parse("mid_mid"), P.BASELINES["mid_mid"])
    np.testing.assert_array_equal(P.parse(" max_min "), P.BASELINES["max_min"])
    text = "-0.91,3.53,-0.99,1.04,0.5,0.38,3.0"
    np.testing.assert_allclose(P.parse(text), [-0.91, 3.53, -0.99, 1.04, 0.5, 0.38, 3.0])
    # parse(format) round trip
    w = P.sample(np.random.default_rng(3))
    np.testing.assert_allclose(P.parse(",".join(repr(float(x)) for x in w)), w)


@pytest.mark.parametrize("text, words", [
    ("mid", ["baseline name", "mid_mid", "7 comma-separated numbers", "'mid'"]),
    ("1,2,3", ["7 comma-separated numbers", "w_stop", "w_accW"]),
    ("-0.5,2,-0.5,fast,1,1,2", ["not a number", "fast"]),
    ("-0.5,2,-0.5,1.5,1,1,2", ["w_maxV", "1.5", "[0.33, 1.2]", "m/s"]),
    ("0.2,2,-0.5,1,1,1,2", ["w_stop", "[-1, 0]"]),
    ("-0.5,5,-0.5,1,1,1,2", ["w_socialLimit", "[0, 4] s"]),
    ("-0.5,2,-0.5,1,1,1,4", ["w_accW", "[0.785398, 3.14159] rad/s²"]),
])
def test_parse_errors_name_the_parameter_and_bounds(text, words):
    with pytest.raises(ParamsError) as info:
        P.parse(text)
    for word in words:
        assert word in str(info.value)


def test_validate_shapes_and_values():
    assert P.validate(P.BASELINES["mid_mid"]).shape == (7,)
    assert P.validate(np.tile(P.BASELINES["mid_mid"], (2, 3, 1))).shape == (2, 3, 7)
    with pytest.raises(ParamsError, match="7 values"):
        P.validate(np.zeros(6))
    with pytest.raises(ParamsError, match="7 values"):
        P.validate(1.0)
    with pytest.raises(ParamsError, match="NaN"):
        P.validate(np.full(7, np.nan))
    # Values a rounding error outside are clipped onto the bound, not refused.
    np.testing.assert_array_equal(P.validate(P.HIGH + 1e-12), P.HIGH)


def test_describe_names_every_parameter_with_units():
    text = P.describe(P.BASELINES["mid_mid"])
    for name in P.NAMES:
        assert name in text
    assert "w_maxV=0.75 m/s" in text and "w_socialLimit=2.00 s" in text
