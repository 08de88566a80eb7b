"""Nothing a participant gets tells the sides of a pair apart (issue 30, item 1).

The worker stored w1's trajectory first, and in the validation w1 is w_best: in every
validation pair the smaller ``trajectory_id`` was w_best's. Over a whole study, walked as a
participant walks it over HTTP (GET /api/me/next, vote, next), the smaller id, and side A, must
be w1's (w_best's) about half the time, in the optimisation round and in the validation.
"""
from __future__ import annotations

import random

from scipy.stats import binomtest

from server.render import Renderer
from server.worker import Worker
from tests.server.conftest import ADMIN, bearer
from tests.server.inproc import app_client

#: 40 optimisation pairs and 100 validation judgements; small renders (1 agent, 10 steps).
STUDY = {"name": "blind", "participants": ["ann", "bob"], "agents": 1, "steps": 10, "iterations": 1,
         "pairs_per_participant": 20, "validation_per_participant": 50, "controller": "scripted",
         "optimizer": {"n_update": 20, "n_sample": 50, "n_forward": 4}}
#: A fair coin fails this once in a thousand runs; the old order failed it every time.
ALPHA = 1e-3


def _walk(client, tokens, seen, rng):
    """Every pair of the open round as each participant gets it, voted at random."""
    for tok in tokens:
        while True:
            nxt = client.get("/api/me/next", headers=bearer(tok)).json()
            if nxt["status"] != "pair":
                break
            seen[nxt["query_id"]] = (nxt["A"]["trajectory_id"], nxt["B"]["trajectory_id"])
            r = client.post("/api/me/votes", headers=bearer(tok), json={
                "query_id": nxt["query_id"], "choice": rng.choice("AB"), "request_id": f"v{nxt['query_id']}"})
            assert r.status_code == 200, r.text


def _fair(hits: int, n: int, what: str) -> None:
    p = binomtest(hits, n, 0.5).pvalue
    assert p >= ALPHA, f"{what}: {hits} of {n} (p = {p:.2g})"


def test_the_smaller_trajectory_id_and_side_a_say_nothing_of_which_w_it_is(tmp_path):
    rng = random.Random(0)
    with app_client(tmp_path) as client:
        admin = bearer(ADMIN)
        created = client.post("/api/studies", json=STUDY, headers=admin).json()
        sid, tokens = created["id"], [p["token"] for p in created["participants"]]
        worker = Worker(client.app.state.db, Renderer("scripted"))
        assert worker.run_one()  # renders iteration 1
        assert client.post(f"/api/studies/{sid}/iterations", headers=admin).status_code == 200
        seen: dict[int, tuple[int, int]] = {}
        _walk(client, tokens, seen, rng)
        assert worker.run_one()  # trains: w_best
        assert client.post(f"/api/studies/{sid}/validation", headers=admin).status_code == 200
        assert worker.run_one()  # renders the validation
        _walk(client, tokens, seen, rng)
        assert client.get(f"/api/studies/{sid}", headers=admin).json()["state"] == "done"
        w_best = client.get(f"/api/studies/{sid}", headers=admin).json()["w_best"]
        for k, kind, n in ((1, "optimize", 40), (2, "validation", 100)):
            queries = client.get(f"/api/studies/{sid}/iterations/{k}", headers=admin).json()["queries"]
            assert len(queries) == n and {q["query_id"] for q in queries} <= set(seen)
            smaller_is_w1 = a_is_w1 = 0
            for q in queries:
                a, b = seen[q["query_id"]]
                assert (a, b) == (q["trajectory_A"], q["trajectory_B"])
                w1_id = a if q["first_is_a"] else b
                if kind == "validation":
                    assert q["w1"] == w_best
                smaller_is_w1 += min(a, b) == w1_id
                a_is_w1 += q["first_is_a"]
            _fair(smaller_is_w1, n, f"{kind}: the smaller trajectory id was w1's")
            _fair(a_is_w1, n, f"{kind}: side A was w1")
