"""Recruitment links (issue 31, item 5), over HTTP on the real app in process: one public link
hands each external participant id (``?pid=``) the next free slot, the same one on a reload; a
full study answers 409; a bad pid is refused naming ``pid``, never echoing it, never logged; the
end shows the completion code and the redirect address."""
from __future__ import annotations

import logging

from server.pages import mask
from server.render import Renderer
from server.worker import Worker
from tests.server.conftest import ADMIN, bearer
from tests.server.inproc import app_client

STUDY = {"name": "recruited", "participants": ["slot1", "slot2"], "agents": 1, "steps": 10, "iterations": 1,
         "pairs_per_participant": 1, "validation_per_participant": 0, "controller": "scripted",
         "auto_advance": True, "recruitment": True, "completion_redirect": "https://app.example.org/submissions/complete?cc=X1",
         "optimizer": {"n_update": 20, "n_sample": 50, "n_forward": 4}}


def _join(client, path, pid=None):
    return client.get(path, params=None if pid is None else {"pid": pid}, follow_redirects=False)


def test_recruitment_link_hands_out_slots_and_ends_with_a_code(tmp_path, caplog):
    admin = bearer(ADMIN)
    caplog.set_level(logging.DEBUG)
    with app_client(tmp_path) as client:
        for bad, field in (({"completion_redirect": "javascript:alert(1)"}, "completion_redirect"),
                           ({"completion_redirect": "https://x.org/a b"}, "completion_redirect"),
                           ({"completion_redirect": "https://x.org/" + "a" * 500}, "completion_redirect"),
                           ({"recruitment": "sometimes"}, "recruitment"),
                           ({"recruitment": False}, "completion_redirect")):
            r = client.post("/api/studies", json={**STUDY, **bad}, headers=admin)
            assert r.status_code == 422 and field in r.text, (bad, r.text)
        plain = client.post("/api/studies", json={**STUDY, "name": "plain", "recruitment": None,
                                                  "completion_redirect": None}, headers=admin).json()
        assert plain["join_url"] is None and "completion_code" not in plain["settings"]
        created = client.post("/api/studies", json=STUDY, headers=admin).json()
        sid, join_url = created["id"], created["join_url"]
        code = created["settings"]["completion_code"]
        assert created["settings"]["recruitment"] is True and len(code) == 8
        path = join_url[join_url.index("/join/"):]

        secret_pid = "PROLIFIC-5f3e2a-secret"
        for bad_pid in ("", "x" * 129, "two words", "tab\there", "\u0000nul"):
            r = _join(client, path, bad_pid)
            assert r.status_code == 422 and "pid" in r.text, r.text
            assert (bad_pid or "\0") not in r.text
        r = _join(client, path)  # no pid at all
        assert r.status_code == 422 and "pid" in r.text
        r = _join(client, f"/join/not-a-link?pid={secret_pid}")
        assert r.status_code == 404 and secret_pid not in r.text
        r = _join(client, f"/join/{plain['participants'][0]['token']}?pid={secret_pid}")
        assert r.status_code == 404

        first = _join(client, f"{path}?pid={secret_pid}")
        assert first.status_code == 303 and first.headers["location"].startswith("/p/")
        tok1 = first.headers["location"].removeprefix("/p/")
        assert client.get("/api/me", headers=bearer(tok1)).json()["name"] == "slot1"
        again = _join(client, f"{path}?pid={secret_pid}")  # a reload: the same slot, a fresh token
        tok1b = again.headers["location"].removeprefix("/p/")
        assert client.get("/api/me", headers=bearer(tok1b)).json()["name"] == "slot1"
        assert client.get("/api/me", headers=bearer(tok1)).status_code in (401, 403), "the latest link works"
        assert client.get("/api/me", headers=bearer(created["participants"][0]["token"])).status_code in (401, 403)
        other = _join(client, f"{path}?pid=ext-2")
        tok2 = other.headers["location"].removeprefix("/p/")
        assert client.get("/api/me", headers=bearer(tok2)).json()["name"] == "slot2"
        r = _join(client, f"{path}?pid=ext-3")
        assert r.status_code == 409 and "ext-3" not in r.text
        assert _join(client, f"{path}?pid=ext-2").status_code == 303, "a claimed slot is kept"
        tok2 = _join(client, f"{path}?pid=ext-2").headers["location"].removeprefix("/p/")
        assert client.get(f"/p/{tok1b}").status_code == 200

        worker = Worker(client.app.state.db, Renderer("scripted"))
        assert worker.run_one() and worker.run_one()  # both studies' first rounds (auto-advance opens them)
        for tok in (tok1b, tok2):
            while (nxt := client.get("/api/me/next", headers=bearer(tok)).json())["status"] == "pair":
                client.post("/api/me/votes", headers=bearer(tok), json={
                    "query_id": nxt["query_id"], "choice": "A", "request_id": f"v{nxt['query_id']}"}).raise_for_status()
        assert worker.run_one()  # trains the last round: done (no validation)
        done = client.get("/api/me/next", headers=bearer(tok1b)).json()
        assert done["status"] == "done" and done["completion_code"] == code
        assert done["completion_redirect"] == STUDY["completion_redirect"]
        assert f"**{code}**" in done["message"] and STUDY["completion_redirect"] in done["message"]
        assert "ext-2" not in str(client.get(f"/api/studies/{sid}/export?format=json", headers=admin).json())
    server_log = "\n".join(r.getMessage() for r in caplog.records if not r.name.startswith("httpx"))  # not the client's
    assert secret_pid not in server_log and "ext-2" not in server_log
    assert "PROLIFIC" not in mask(f'"GET /join/abc?pid={secret_pid} HTTP/1.1" 303')


def test_the_external_id_is_stored_hashed(tmp_path):
    from sqlalchemy import select

    from server.models import Participant

    with app_client(tmp_path) as client:
        created = client.post("/api/studies", json=STUDY, headers=bearer(ADMIN)).json()
        path = created["join_url"][created["join_url"].index("/join/"):]
        assert _join(client, f"{path}?pid=abc123").status_code == 303
        with client.app.state.db.session() as s:
            hashes = [p.external_id_hash for p in s.scalars(select(Participant))]
        assert hashes[0] is not None and "abc123" not in hashes[0] and hashes[1] is None


def test_the_code_comes_with_ones_own_last_validation_vote(tmp_path):
    """Validation is the last round, so a participant who has answered all of theirs is done,
    code included, while another participant still judges (a recruited one need not wait)."""
    admin = bearer(ADMIN)
    with app_client(tmp_path) as client:
        created = client.post("/api/studies", json={**STUDY, "validation_per_participant": 2}, headers=admin).json()
        sid, code = created["id"], created["settings"]["completion_code"]
        path = created["join_url"][created["join_url"].index("/join/"):]
        toks = [_join(client, f"{path}?pid={pid}").headers["location"].removeprefix("/p/") for pid in ("e1", "e2")]
        worker = Worker(client.app.state.db, Renderer("scripted"))
        assert worker.run_one()

        def answer(tok):
            while (nxt := client.get("/api/me/next", headers=bearer(tok)).json())["status"] == "pair":
                client.post("/api/me/votes", headers=bearer(tok), json={
                    "query_id": nxt["query_id"], "choice": "B", "request_id": f"v{nxt['query_id']}"}).raise_for_status()
            return nxt

        assert answer(toks[0])["status"] == "waiting", "an optimisation round is not the end"
        answer(toks[1])
        assert worker.run_one()
        client.post(f"/api/studies/{sid}/validation", headers=admin).raise_for_status()
        assert worker.run_one()
        first = answer(toks[0])
        assert first["status"] == "done" and first["completion_code"] == code, first
        assert "Your part" in first["message"] and f"**{code}**" in first["message"]
        assert client.get(f"/api/studies/{sid}", headers=admin).json()["state"] == "validating"
        assert client.get("/api/me/next", headers=bearer(toks[1])).json()["status"] == "pair", "the other still judges"
        assert answer(toks[1])["status"] == "done"
        assert client.get(f"/api/studies/{sid}", headers=admin).json()["state"] == "done"
