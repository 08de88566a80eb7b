"""`prefnav bots`: inattentive kinds (random, always-A) and a mixed crowd (issue 31, item 6)."""
from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from prefnav_cli import bots_cmds
from prefnav_cli.main import app


def test_inattentive_kinds_ignore_the_pair():
    rng = np.random.default_rng(0)
    pair = {"A": None, "B": None}  # they never look at it
    assert {bots_cmds.choose(pair, "always-A", 0.3, rng) for _ in range(20)} == {"A"}
    picks = [bots_cmds.choose(pair, "random", 0.3, rng) for _ in range(400)]
    assert 150 < picks.count("A") < 250


def test_a_mixed_crowd_names_each_token_and_a_bad_one_is_refused_by_name(tmp_path):
    assert bots_cmds.parse_crowd("4:cafe, 1:random", 5) == ["cafe"] * 4 + ["random"]
    with pytest.raises(ValueError, match="the crowd has 2 bots, the tokens are 3"):
        bots_cmds.parse_crowd("1:cafe,1:always-A", 3)
    with pytest.raises(ValueError, match="COUNT:KIND"):
        bots_cmds.parse_crowd("2:sleepy", 2)
    out = CliRunner().invoke(app, ["bots", "--study", "1", "--tokens", "a,b", "--crowd", "1:cafe",
                                   "--url", "http://127.0.0.1:9"])
    assert out.exit_code == 2 and "--crowd" in out.output and "the tokens are 2" in " ".join(out.output.split())
