"""A whole study run by `prefnav bots`: 5 bots of the `cafe` utility through 10 iterations and the
validation, over HTTP, with the experimenter's moves driven by the bots (``--drive``). Faster
settings than the paper (short scripted trajectories, a small optimizer); the bots must prefer
w_best in most validation pairs."""
from __future__ import annotations

import json

import httpx
import numpy as np
import pytest
from typer.testing import CliRunner

from prefnav_cli import bots_cmds
from tests.e2e.conftest import ADMIN, admin_headers
from tests.server.conftest import ServerProcess

pytestmark = pytest.mark.e2e


def _pair(v, omega, t_social, r_stop, dt=0.15) -> dict:
    return {"dt": dt, "overlay": {"v": v, "omega": omega, "t_social": t_social, "r_stop": r_stop}}


def test_utilities_rank_what_they_should():
    T, N = 40, 3
    slow = _pair(np.full((T, N), 0.3), np.zeros((T, N)), np.full((T, N), 4.0), np.zeros((T, N)))
    walk = _pair(np.full((T, N), 0.75), np.zeros((T, N)), np.full((T, N), 4.0), np.zeros((T, N)))
    fast = _pair(np.full((T, N), 1.2), np.zeros((T, N)), np.full((T, N), 4.0), np.zeros((T, N)))
    jerky = _pair(np.full((T, N), 0.75), np.tile([[1.0], [-1.0]], (T // 2, N)), np.full((T, N), 4.0), np.zeros((T, N)))
    close = _pair(np.full((T, N), 0.75), np.zeros((T, N)), np.full((T, N), 1.0), np.zeros((T, N)))
    u = bots_cmds.utility_of
    assert u(fast, "speedy") > u(walk, "speedy") > u(slow, "speedy")
    assert u(slow, "cautious") > u(walk, "cautious") > u(close, "cautious")
    assert u(walk, "cafe") > max(u(slow, "cafe"), u(fast, "cafe"), u(jerky, "cafe"), u(close, "cafe"))
    rng = np.random.default_rng(0)
    assert {bots_cmds.choose({"A": walk, "B": fast}, "cafe", 0.0, rng) for _ in range(5)} == {"A"}


def test_cafe_bots_run_a_whole_study(tmp_path):
    srv = ServerProcess(tmp_path, {"PREFNAV_VISER_ENABLED": "false"}).start()
    try:
        body = {"name": "bots", "participants": [f"bot{i}" for i in range(5)], "steps": 60, "agents": 10,
                "iterations": 10, "pairs_per_participant": 2, "validation_per_participant": 6, "seed": 2,
                "optimizer": {"n_update": 2000, "n_sample": 1000, "n_forward": 20}}
        created = httpx.post(srv.url + "/api/studies", json=body, headers=admin_headers(), timeout=30).json()
        links = tmp_path / "links.json"
        links.write_text(json.dumps(created))
        result = CliRunner().invoke(bots_cmds.app, [
            "--study", str(created["id"]), "--utility", "cafe", "--noise", "0.2", "--url", srv.url,
            "--links", str(links), "--drive", "--admin-token", ADMIN, "--timeout", "900"])
        assert result.exit_code == 0, result.output
        stats = json.loads(result.output.strip().splitlines()[-1])
        assert stats["votes"] == 10 * 10 + 30 and stats["rounds"] == 11, result.output
        summary = httpx.get(f"{srv.url}/api/studies/{created['id']}/summary", headers=admin_headers(), timeout=30).json()
        assert summary["state"] == "done" and len(summary["history"]) == 10
        val = summary["validation"]
        assert val["n"] == 30
        print(f"validation: w_best preferred in {val['k']} of 30")
        assert val["k"] > 15, f"the cafe bots preferred w_best in only {val['k']} of 30 validation pairs"
    finally:
        srv.stop()
