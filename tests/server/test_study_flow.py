"""A full study over HTTP: 5 participants, 2 iterations, validation, summary and export."""
from __future__ import annotations

import uuid

import httpx

from tests.server.conftest import bearer, create_study, wait_for


def vote_all(url: str, tokens: list[str], pick=lambda nxt: "A") -> int:
    """Every participant votes on every pair they are shown; returns the number of votes."""
    n = 0
    for tok in tokens:
        while True:
            nxt = httpx.get(url + "/api/me/next", headers=bearer(tok), timeout=30).json()
            if nxt["status"] != "pair":
                break
            assert "w" not in nxt["A"] and "w" not in nxt["B"], "participants must never see w"
            r = httpx.post(url + "/api/me/votes", headers=bearer(tok), timeout=30,
                           json={"query_id": nxt["query_id"], "choice": pick(nxt), "request_id": str(uuid.uuid4())})
            assert r.status_code == 200, r.text
            n += 1
    return n


def test_full_study_two_iterations_and_validation(server, admin):
    url = server.url
    created = create_study(url, ["p1", "p2", "p3", "p4", "p5"], iterations=2, validation_per_participant=2)
    sid = created["id"]
    tokens = [p["token"] for p in created["participants"]]
    assert all(p["url"].endswith("/p/" + p["token"]) for p in created["participants"])
    assert len({p["token"] for p in created["participants"]}) == 5

    # Participants wait until the experimenter starts the iteration.
    before = httpx.get(url + "/api/me/next", headers=bearer(tokens[0])).json()
    assert before["status"] == "waiting" and "has not started yet" in before["message"], before
    assert before["title"] == "Not started yet", before
    wait_for(url, sid, lambda s: s["prepared"] >= 1)
    assert httpx.get(f"{url}/api/studies/{sid}/summary", headers=admin).json()["preferences_fitted"] == 0
    r = httpx.post(f"{url}/api/studies/{sid}/iterations", headers=admin)
    assert r.status_code == 200 and r.json()["state"] == "collecting"
    # Starting again while collecting is an illegal move.
    again = httpx.post(f"{url}/api/studies/{sid}/iterations", headers=admin)
    assert again.status_code == 409 and again.json()["state"] == "collecting"

    nxt = httpx.get(url + "/api/me/next", headers=bearer(tokens[0])).json()
    assert nxt["pair_number"] == 1 and nxt["pairs_this_round"] == 2
    assert set(nxt["A"]["overlay"]) >= {"v", "r_stop", "t_social", "cum_waypointDist", "cum_stop", "cum_socialTimeScore"}
    assert len(nxt["A"]["poses"]) == 21 and nxt["A"]["n_agents"] == 3

    assert vote_all(url, tokens) == 10
    st = wait_for(url, sid, lambda s: s["state"] == "ready")
    assert st["iteration"] == 1 and st["prepared"] == 2 and st["next_action"] == "start_iteration"
    httpx.post(f"{url}/api/studies/{sid}/iterations", headers=admin).raise_for_status()
    assert vote_all(url, tokens, pick=lambda n: "B") == 10
    st = wait_for(url, sid, lambda s: s["state"] == "ready" and s["w_best"] is not None)
    assert st["next_action"] == "start_validation"
    assert httpx.post(f"{url}/api/studies/{sid}/iterations", headers=admin).status_code == 409

    httpx.post(f"{url}/api/studies/{sid}/validation", headers=admin).raise_for_status()
    wait_for(url, sid, lambda s: any(p["assigned"] for p in s["progress"]))
    assert vote_all(url, tokens) == 10
    st = wait_for(url, sid, lambda s: s["state"] == "done")
    finished = httpx.get(url + "/api/me/next", headers=bearer(tokens[0])).json()
    assert finished["status"] == "done" and finished["title"] == "Done, thank you!", finished
    again = httpx.post(f"{url}/api/studies/{sid}/validation", headers=admin)  # once is all
    assert again.status_code == 409 and again.json()["detail"] == "the study is done: its validation has run", again.text
    beyond = httpx.get(f"{url}/api/studies/{sid}/iterations/4", headers=admin)  # 2 iterations + validation
    assert beyond.status_code == 404 and beyond.json()["detail"] == f"study {sid} has 2 iterations; k = 3 is its validation"

    summ = httpx.get(f"{url}/api/studies/{sid}/summary", headers=admin).json()
    assert len(summ["candidates"]) >= 10
    assert summ["votes_per_participant"] == {f"p{i}": 6 for i in range(1, 6)}
    assert summ["validation"]["n"] == 10 and 0 <= summ["validation"]["k"] <= 10
    lo, hi = summ["validation"]["ci95"]
    assert 0.0 <= lo <= summ["validation"]["rate"] <= hi <= 1.0
    assert [h["iteration"] for h in summ["history"]] == [1, 2]
    assert summ["preferences_fitted"] == 20  # two iterations of 10 votes; validation votes are not fitted
    # Every optimisation query paired two candidates, and every one was voted on.
    assert sum(c["times_judged"] for c in summ["candidates"]) == 2 * 20
    assert all(c["times_queried"] == c["times_judged"] for c in summ["candidates"])

    exp = httpx.get(f"{url}/api/studies/{sid}/export?format=json", headers=admin).json()
    assert len(exp["votes"]) == 30
    v = exp["votes"][0]
    assert {"query_id", "participant", "choice", "w_A", "w_B", "shown_at", "voted_at"} <= set(v)
    csv_text = httpx.get(f"{url}/api/studies/{sid}/export?format=csv", headers=admin).text
    assert len(csv_text.strip().splitlines()) == 31
    assert httpx.get(f"{url}/api/studies/{sid}/export?format=xml", headers=admin).status_code == 422

    # The admin can read a trajectory with its w; the iteration listing records the sides.
    it1 = httpx.get(f"{url}/api/studies/{sid}/iterations/1", headers=admin).json()
    q = it1["queries"][0]
    traj = httpx.get(f"{url}/api/trajectories/{q['trajectory_A']}", headers=admin).json()
    assert traj["w"] == (q["w1"] if q["first_is_a"] else q["w2"])


def test_text_with_control_characters_is_refused_before_storage(server, admin):
    """PostgreSQL cannot store NUL: such names are bad input (422 naming the field), not a 500."""
    before = httpx.get(server.url + "/api/studies", headers=admin).json()
    for body, field in (({"name": "cafe\u0000", "participants": ["ann"]}, "name"),
                        ({"name": "cafe", "participants": ["ann", "b\u0000b"]}, "participants")):
        r = httpx.post(server.url + "/api/studies", headers=admin, json=body)
        assert r.status_code == 422 and field in r.json()["errors"][0]["loc"], r.text
    assert httpx.get(server.url + "/api/studies", headers=admin).json() == before


def test_vote_replay_and_contradiction(server, admin):
    url = server.url
    created = create_study(url, ["solo", "other"], iterations=1, pairs_per_participant=2, auto_advance=True)
    tok = created["participants"][0]["token"]
    wait_for(url, created["id"], lambda s: s["state"] == "collecting")
    nxt = httpx.get(url + "/api/me/next", headers=bearer(tok)).json()
    body = {"query_id": nxt["query_id"], "choice": "A", "request_id": "req-1"}
    r1 = httpx.post(url + "/api/me/votes", headers=bearer(tok), json=body)
    r2 = httpx.post(url + "/api/me/votes", headers=bearer(tok), json=body)
    assert r1.status_code == r2.status_code == 200
    assert r1.json()["vote_id"] == r2.json()["vote_id"] and r2.json()["replayed"] is True
    # The replay reads the stored vote back (from SQLite: without a time zone), still in UTC.
    assert r1.json()["created_at"] == r2.json()["created_at"] and r2.json()["created_at"].endswith("Z"), (r1.text, r2.text)
    r3 = httpx.post(url + "/api/me/votes", headers=bearer(tok), json={**body, "choice": "B", "request_id": "req-2"})
    assert r3.status_code == 409
    r4 = httpx.post(url + "/api/me/votes", headers=bearer(tok), json={**body, "choice": "C"})
    assert r4.status_code == 422 and "choice" in r4.text
    r5 = httpx.post(url + "/api/me/votes", headers=bearer(tok), json={**body, "request_id": "req\u0000-3"})
    assert r5.status_code == 422 and "request_id" in r5.text
    exp = httpx.get(f"{url}/api/studies/{created['id']}/export", headers=admin).json()
    assert [v["query_id"] for v in exp["votes"]] == [nxt["query_id"]]
    # The next pair is the participant's second one.
    assert httpx.get(url + "/api/me/next", headers=bearer(tok)).json()["pair_number"] == 2


def test_the_largest_study_seed_renders_and_is_stored(server, admin):
    """Env seeds grow with the study seed past 32 bits; PostgreSQL's INTEGER refused them, and
    the study could never render (migration 0002)."""
    sid = create_study(server.url, ["ann"], iterations=1, seed=2**31 - 1)["id"]
    wait_for(server.url, sid, lambda s: s["prepared"] >= 1)
    queries = httpx.get(f"{server.url}/api/studies/{sid}/iterations/1", headers=admin).json()["queries"]
    seeds = [q["env_seed"] for q in queries]
    assert min(seeds) > 2**31 and len(set(seeds)) == len(seeds), seeds


def test_a_round_beyond_the_study_is_not_found_with_the_reason(server, admin):
    sid = create_study(server.url, ["ann", "bob"], iterations=1, pairs_per_participant=1,
                       validation_per_participant=0)["id"]
    r = httpx.get(f"{server.url}/api/studies/{sid}/iterations/2", headers=admin)
    assert r.status_code == 404 and r.json()["detail"] == f"study {sid} has 1 iteration and no validation", r.text
