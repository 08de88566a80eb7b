"""Every answer says how long the app took (``Server-Timing: app;dur=<ms>``, server.timing), so a
client can split a latency into the server's share and the wait in front of it."""
from __future__ import annotations

import re
import time

import httpx

from tests.server.conftest import ServerProcess, bearer, create_study, wait_for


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


def _metrics(header: str) -> dict[str, tuple[float | None, str | None]]:
    out = {}
    for item in header.split(", "):
        name, *params = item.split(";")
        kv = dict(p.split("=", 1) for p in params)
        out[name] = (float(kv["dur"]) if "dur" in kv else None, kv.get("desc", "").strip('"') or None)
    return out


def test_a_vote_and_a_first_showing_say_where_their_time_went(tmp_path):
    """Each phase of the vote writer (queue, write lock, the batch's SQL, the commit) is in the
    answer, none longer than the app's whole share, and they add up to no more than it."""
    srv = ServerProcess(tmp_path, {"PREFNAV_CONTROLLER": "scripted", "PREFNAV_VISER_ENABLED": "false"}).start()
    try:
        created = create_study(srv.url, ["ann"], pairs_per_participant=2, iterations=1, auto_advance=True,
                               controller="scripted")
        wait_for(srv.url, created["id"], lambda s: s["state"] == "collecting")
        me = bearer(created["participants"][0]["token"])
        phases = ("vote-queue", "vote-lock", "vote-sql", "vote-commit")
        for step in ("first showing", "vote", "first showing", "showing again"):
            if step == "vote":
                r = httpx.post(srv.url + "/api/me/votes", headers=me, timeout=30,
                               json={"query_id": qid, "choice": "A", "request_id": "r1"})
            else:
                r = httpx.get(srv.url + "/api/me/next", headers=me, timeout=30)
                qid = r.json()["query_id"]
            assert r.status_code == 200, r.text
            m = _metrics(r.headers["server-timing"])
            if step == "showing again":  # shown before: nothing was written
                assert list(m) == ["app"], m
                continue
            assert list(m) == ["app", *phases, "vote-batch"], m
            assert m["vote-batch"] == (None, "1")
            durations = [m[p][0] for p in phases]
            assert all(d >= 0 for d in durations), m
            assert sum(durations) <= m["app"][0] + 0.5, m  # each rounded to 0.1 ms
    finally:
        srv.stop()
