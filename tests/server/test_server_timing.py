"""Every answer says how long the app took (``Server-Timing: app;dur=<ms>``, server.timing), so a
client can split a latency into the server's share and the wait in front of it."""
from __future__ import annotations

import re
import time

import httpx

from tests.server.conftest import ServerProcess


def test_every_answer_carries_the_apps_time(tmp_path):
    srv = ServerProcess(tmp_path, {"PREFNAV_CONTROLLER": "scripted", "PREFNAV_VISER_ENABLED": "false"}).start()
    try:
        for path, status in (("/api/health", 200), ("/api/studies", 401), ("/no/such/page", 404)):
            t0 = time.perf_counter()
            r = httpx.get(srv.url + path, timeout=30)
            outside_ms = (time.perf_counter() - t0) * 1000
            assert r.status_code == status, (path, r.text)
            m = re.fullmatch(r"app;dur=(\d+\.\d)", r.headers["server-timing"])
            assert m, r.headers
            assert 0 <= float(m.group(1)) <= outside_ms + 0.1, (path, m.group(1), outside_ms)
        big = httpx.post(srv.url + "/api/studies", content=b"x" * 2_000_000, timeout=30,
                         headers={"Content-Type": "application/json"})
        assert big.status_code == 413 and "server-timing" in big.headers  # refused in front of the app, still timed
    finally:
        srv.stop()
