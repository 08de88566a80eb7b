"""``prefnav --help`` and option errors answer at once: the heavy parts (torch, the policies, the
server) are imported only inside the commands that need them (issue 33: a mistyped option of
``prefnav bots`` took 13 s to be told so)."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ("torch", "policies", "server", "experiments", "preference", "fastapi", "viser", "sqlalchemy", "matplotlib")

_PROBE = """
import json, sys
from typer.testing import CliRunner
from prefnav_cli.main import app
result = CliRunner().invoke(app, sys.argv[1:])
print(json.dumps({"code": result.exit_code, "output": result.output,
                  "heavy": sorted(m for m in %r if m in sys.modules)}))
""" % (HEAVY,)


def _run(*args: str) -> dict:
    out = subprocess.run([sys.executable, "-c", _PROBE, *args], capture_output=True, text=True, timeout=120, check=True)
    return json.loads(out.stdout.splitlines()[-1])


@pytest.mark.parametrize("args", [["--help"], ["bots", "--help"], ["serve", "--help"], ["study", "--help"],
                                  ["sim", "--help"], ["oracle", "--help"], ["train", "--help"]])
def test_help_imports_nothing_heavy(args):
    r = _run(*args)
    assert r["code"] == 0, r["output"]
    assert "Usage" in r["output"]
    assert r["heavy"] == [], f"prefnav {' '.join(args)} imported {r['heavy']}"


def test_a_bad_option_of_bots_is_told_without_the_heavy_parts():
    r = _run("bots", "--study", "1", "--utility", "nobody", "--tokens", "x")
    assert r["code"] == 2 and "--utility" in r["output"], r["output"]
    assert r["heavy"] == [], r["heavy"]


def test_bots_utilities_are_the_oracle_participants():
    from experiments.oracle import PARTICIPANTS
    from prefnav_cli import bots_cmds

    assert bots_cmds.UTILITIES == tuple(PARTICIPANTS)
    assert bots_cmds.DEFAULT_UTILITY in PARTICIPANTS


def test_bots_needs_no_utility_option():
    """The line `serve --demo` prints names no --utility: parsing reaches the links check."""
    r = _run("bots", "--study", "1", "--url", "http://127.0.0.1:9")
    assert r["code"] == 2, r["output"]
    assert "Missing option" not in r["output"] and "--links" in r["output"], r["output"]
