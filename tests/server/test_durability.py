"""Nothing acknowledged is lost: SIGKILL mid-burst, concurrency, restarts resume the study."""
from __future__ import annotations

import threading
import uuid

import httpx

from tests.server.conftest import ADMIN, ServerProcess, bearer, create_study, wait_for


def _votes_in_export(url: str, sid: int) -> list[dict]:
    return httpx.get(f"{url}/api/studies/{sid}/export", headers={"Authorization": f"Bearer {ADMIN}"}, timeout=30).json()["votes"]


def test_sigkill_during_vote_burst_loses_no_acknowledged_vote(tmp_path):
    srv = ServerProcess(tmp_path).start()
    names = [f"p{i}" for i in range(12)]
    created = create_study(srv.url, names, iterations=2, pairs_per_participant=2, auto_advance=True)
    sid = created["id"]
    wait_for(srv.url, sid, lambda s: s["state"] == "collecting")
    acked: list[tuple[int, str]] = []
    lock = threading.Lock()
    killed = threading.Event()

    def participant(token: str):
        with httpx.Client(base_url=srv.url, headers=bearer(token), timeout=10) as c:
            while not killed.is_set():
                try:
                    nxt = c.get("/api/me/next").json()
                    if nxt["status"] != "pair":
                        return
                    r = c.post("/api/me/votes", json={"query_id": nxt["query_id"], "choice": "A",
                                                       "request_id": str(uuid.uuid4())})
                except httpx.HTTPError:
                    return  # the server died under us: this vote was never acknowledged
                if r.status_code == 200:
                    with lock:
                        acked.append((nxt["query_id"], r.json()["choice"]))
                        if len(acked) == 9:
                            srv.kill()
                            killed.set()

    threads = [threading.Thread(target=participant, args=(p["token"],)) for p in created["participants"]]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    srv.kill()
    assert len(acked) >= 9

    again = ServerProcess(tmp_path).start()
    try:
        stored = _votes_in_export(again.url, sid)
        stored_ids = [v["query_id"] for v in stored]
        assert len(stored_ids) == len(set(stored_ids)), "a vote was stored twice"
        for qid, choice in acked:
            assert stored_ids.count(qid) == 1, f"acknowledged vote on query {qid} lost"
        # The study goes on from where it was: the rest of the round can still vote.
        remaining = 0
        for p in created["participants"]:
            while True:
                nxt = httpx.get(again.url + "/api/me/next", headers=bearer(p["token"])).json()
                if nxt["status"] != "pair":
                    break
                httpx.post(again.url + "/api/me/votes", headers=bearer(p["token"]),
                           json={"query_id": nxt["query_id"], "choice": "B", "request_id": str(uuid.uuid4())}).raise_for_status()
                remaining += 1
        assert len(stored) + remaining == 24
        wait_for(again.url, sid, lambda s: s["state"] == "collecting" and s["iteration"] == 2)
    finally:
        again.stop()


def test_sigkill_during_training_resumes_the_job(tmp_path):
    srv = ServerProcess(tmp_path).start()
    created = create_study(srv.url, ["a", "b"], iterations=2, pairs_per_participant=2, auto_advance=True,
                           optimizer={"n_update": 3000, "n_sample": 200, "n_forward": 10})
    sid = created["id"]
    wait_for(srv.url, sid, lambda s: s["state"] == "collecting")
    for p in created["participants"]:
        for _ in range(2):
            nxt = httpx.get(srv.url + "/api/me/next", headers=bearer(p["token"])).json()
            httpx.post(srv.url + "/api/me/votes", headers=bearer(p["token"]),
                       json={"query_id": nxt["query_id"], "choice": "A", "request_id": str(uuid.uuid4())}).raise_for_status()
    wait_for(srv.url, sid, lambda s: s["state"] == "training" and s["job"]["status"] == "running")
    srv.kill()
    again = ServerProcess(tmp_path).start()
    try:
        st = wait_for(again.url, sid, lambda s: s["state"] == "collecting" and s["iteration"] == 2, timeout=180)
        assert st["job"]["attempts"] == 2  # the interrupted attempt, then the one that finished
        assert len(_votes_in_export(again.url, sid)) == 4
    finally:
        again.stop()


def test_twenty_participants_vote_concurrently(server):
    names = [f"c{i}" for i in range(20)]
    created = create_study(server.url, names, iterations=1, pairs_per_participant=1, auto_advance=True)
    sid = created["id"]
    wait_for(server.url, sid, lambda s: s["state"] == "collecting")
    barrier = threading.Barrier(20)
    codes = []

    def vote(token: str):
        nxt = httpx.get(server.url + "/api/me/next", headers=bearer(token), timeout=30).json()
        barrier.wait()
        r = httpx.post(server.url + "/api/me/votes", headers=bearer(token), timeout=30,
                       json={"query_id": nxt["query_id"], "choice": "A", "request_id": "same-id-everywhere"})
        codes.append(r.status_code)

    threads = [threading.Thread(target=vote, args=(p["token"],)) for p in created["participants"]]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert codes == [200] * 20
    votes = _votes_in_export(server.url, sid)
    assert sorted(v["participant"] for v in votes) == sorted(names)
    # The last of the 20 votes moved the study to training exactly once.
    wait_for(server.url, sid, lambda s: s["state"] == "ready" and s["w_best"] is not None)
