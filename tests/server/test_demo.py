"""The README's main job, ``prefnav serve --demo``, as a newcomer runs it: a real server process
with the shipped policy, whose printed participant links lead to pairs without anyone visiting the
dashboard, and whose second start creates no second study."""
from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest

from tests.server.conftest import POSTGRES_URL, bearer, free_port

ROOT = Path(__file__).resolve().parents[2]
LINK = re.compile(r"^\s*(\w+): (http://\S+)/p/(\S+)$", re.M)


def _serve_demo(data_dir: Path, port: int) -> subprocess.Popen:
    # Tiny trajectories keep the first round's rendering short; everything else is the default.
    env = {**os.environ, "PREFNAV_DATA_DIR": str(data_dir), "PREFNAV_PORT": str(port),
           "PREFNAV_VISER_PORT": str(free_port()), "PREFNAV_STUDY_STEPS": "20", "PREFNAV_WORKER_POLL_S": "0.2",
           "OMP_NUM_THREADS": "1"}
    env.pop("PREFNAV_ADMIN_TOKEN", None)
    env.pop("PREFNAV_DATABASE_URL", None)  # the demo runs on its embedded default, SQLite
    return subprocess.Popen([sys.executable, "-m", "prefnav_cli.main", "serve", "--demo"], env=env, cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


class DemoServer:
    """``prefnav serve --demo`` in its own process; its output is read as it comes."""

    def __init__(self, data_dir: Path, port: int):
        self.url = f"http://127.0.0.1:{port}"
        self.proc = _serve_demo(data_dir, port)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=lambda: self.lines.extend(self.proc.stdout), daemon=True)
        self._reader.start()

    @property
    def output(self) -> str:
        return "".join(self.lines)

    def wait_up(self, timeout: float = 120.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            assert self.proc.poll() is None, self.output
            try:
                if httpx.get(self.url + "/api/health", timeout=2).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.3)
        raise AssertionError(f"server did not come up:\n{self.output}")

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._reader.join(timeout=10)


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
    port = free_port()
    server = DemoServer(tmp_path, port)
    try:
        server.wait_up()
        links = LINK.findall(server.output)
        assert [name for name, _, _ in links] == ["alice", "bob", "carol", "dave", "erin"], server.output
        assert all(base == server.url for _, base, _ in links)
        assert f"experimenter dashboard on {server.url}/dashboard" in server.output
        assert "generated admin token" in server.output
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
    server = DemoServer(tmp_path, port)
    try:
        server.wait_up()
        assert not LINK.findall(server.output) and "demo study" not in server.output, server.output
        assert "generated admin token" not in server.output
        assert _first_pair(server.url, links[1][2])["status"] == "pair"
    finally:
        server.stop()
