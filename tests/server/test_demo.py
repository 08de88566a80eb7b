"""The README's main job, ``prefnav serve --demo``, as a newcomer runs it: a real server process
with the shipped policy, whose printed participant links lead to pairs without anyone visiting the
dashboard, and whose second start creates no second study."""
from __future__ import annotations

import re
import sys
import time
from pathlib import Path

import httpx
import pytest

from tests.server.conftest import POSTGRES_URL, ServerProcess, bearer, free_port

LINK = re.compile(r"^\s*(\w+): (http://\S+)/p/(\S+)$", re.M)


class DemoServer(ServerProcess):
    """``prefnav serve --demo`` as a newcomer starts it: no admin token set, the embedded SQLite
    default; tiny trajectories keep the first round's rendering short."""

    def __init__(self, data_dir: Path):
        super().__init__(data_dir, {"PREFNAV_VISER_PORT": str(free_port()), "PREFNAV_STUDY_STEPS": "20"})
        for name in ("PREFNAV_ADMIN_TOKEN", "PREFNAV_DATABASE_URL", "PREFNAV_CONTROLLER"):
            self.env.pop(name, None)
        log = data_dir / "server.log"
        self.offset = log.stat().st_size if log.exists() else 0  # the log file is shared by both starts

    def argv(self) -> list[str]:
        return [sys.executable, "-m", "prefnav_cli.main", "serve", "--demo"]

    @property
    def output(self) -> str:
        """What this start printed."""
        return (self.data_dir / "server.log").read_bytes()[self.offset:].decode(errors="replace")


def _first_pair(url: str, token: str, timeout: float = 120.0, waits: list | None = None) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        nxt = httpx.get(url + "/api/me/next", headers=bearer(token), timeout=30).json()
        if nxt["status"] != "waiting" or time.monotonic() > deadline:
            return nxt
        if waits is not None:
            waits.append(nxt["message"])
        time.sleep(0.2)


@pytest.mark.skipif(bool(POSTGRES_URL), reason="the demo runs on the embedded SQLite default: the SQLite pass covers it")
def test_demo_links_lead_to_pairs_and_a_restart_keeps_the_one_study(tmp_path):
    server = DemoServer(tmp_path).start()
    try:
        links = LINK.findall(server.output)
        assert [name for name, _, _ in links] == ["alice", "bob", "carol", "dave", "erin"], server.output
        assert all(base == server.url for _, base, _ in links)
        assert f"experimenter dashboard on {server.url}/dashboard" in server.output
        assert "generated admin token" in server.output
        # the same links in a file that `prefnav bots --links` reads, readable by its owner only
        from prefnav_cli.bots_cmds import read_tokens

        links_file = tmp_path / "demo-links.json"
        assert f"(also in {links_file}, for `prefnav bots --study 1 --links {links_file}`)" in server.output
        assert read_tokens(links_file, None, 1) == [tok for _, _, tok in links]
        assert links_file.stat().st_mode & 0o777 == 0o600
        # Nobody starts iteration 1: the demo's rounds open by themselves once rendered, and
        # the printed link's token gets a pair rendered with the shipped policy.
        waits: list[str] = []
        nxt = _first_pair(server.url, links[0][2], waits=waits)
        assert nxt["status"] == "pair", nxt
        # Before the round opens the page says it is being prepared, never that the
        # experimenter has to start it (nobody will, in the demo).
        assert all("being prepared" in m for m in waits), waits
        assert (nxt["iteration"], nxt["pair_number"], nxt["pairs_this_round"]) == (1, 1, 2)
        a, b = nxt["A"], nxt["B"]
        assert a["layout"] == "cafe" and (a["steps"], a["n_agents"]) == (20, 10)
        assert a["poses"] != b["poses"]  # two different w drive differently
    finally:
        server.stop()

    # A second start on the same data creates no second study and prints no new links; the
    # old links still work.
    server = DemoServer(tmp_path).start()
    try:
        assert not LINK.findall(server.output) and "demo study" not in server.output, server.output
        assert "generated admin token" not in server.output
        assert _first_pair(server.url, links[1][2])["status"] == "pair"
    finally:
        server.stop()
