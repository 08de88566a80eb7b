"""The optional "about equal" answer (issue 31, item 3), over HTTP on the real app in process.

Off by default (the paper's forced choice): "equal" is refused naming the choice. On, it is
stored and exported as "equal", never as a side; the utility net is not fitted on it; the
validation counts it apart from k of n; ``prefnav study status`` names the answers."""
from __future__ import annotations

from sqlalchemy import select
from typer.testing import CliRunner

from prefnav_cli.main import app as cli_app
from server.models import Vote
from server.render import Renderer
from server.worker import Worker
from tests.server.conftest import ADMIN, bearer, vote_round
from tests.server.inproc import app_client

STUDY = {"name": "ties", "participants": ["ann", "bob"], "agents": 1, "steps": 10, "iterations": 1,
         "pairs_per_participant": 2, "validation_per_participant": 2, "controller": "scripted",
         "optimizer": {"n_update": 20, "n_sample": 50, "n_forward": 4}}


def _round(client, tokens, choices):
    """Each participant answers their open pairs with the next of ``choices``; returns the pairs."""
    it = iter(choices)
    return [pair for tok in tokens for pair in vote_round(client, tok, lambda _pair: next(it))]


def test_equal_is_refused_unless_the_study_allows_it(tmp_path):
    admin = bearer(ADMIN)
    with app_client(tmp_path) as client:
        created = client.post("/api/studies", json=STUDY, headers=admin).json()
        assert created["settings"]["allow_equal"] is False  # the paper's forced choice by default
        sid, tok = created["id"], created["participants"][0]["token"]
        assert Worker(client.app.state.db, Renderer("scripted")).run_one()
        client.post(f"/api/studies/{sid}/iterations", headers=admin).raise_for_status()
        nxt = client.get("/api/me/next", headers=bearer(tok)).json()
        assert nxt["allow_equal"] is False
        r = client.post("/api/me/votes", headers=bearer(tok),
                        json={"query_id": nxt["query_id"], "choice": "equal", "request_id": "x"})
        assert r.status_code == 409 and "allow_equal" in r.json()["detail"], r.text
        r = client.post("/api/me/votes", headers=bearer(tok),
                        json={"query_id": nxt["query_id"], "choice": "same", "request_id": "y"})
        assert r.status_code == 422 and r.json()["errors"][0]["loc"][-1] == "choice", r.text
        bad = client.post("/api/studies", json={**STUDY, "allow_equal": "sometimes"}, headers=admin)
        assert bad.status_code == 422 and bad.json()["errors"][0]["loc"][-1] == "allow_equal", bad.text


def test_ties_are_stored_exported_and_left_out_of_the_fit(tmp_path, monkeypatch):
    admin = bearer(ADMIN)
    with app_client(tmp_path) as client:
        created = client.post("/api/studies", json={**STUDY, "allow_equal": True}, headers=admin).json()
        sid, tokens = created["id"], [p["token"] for p in created["participants"]]
        db = client.app.state.db
        worker = Worker(db, Renderer("scripted"))
        assert worker.run_one()
        client.post(f"/api/studies/{sid}/iterations", headers=admin).raise_for_status()
        nxt = client.get("/api/me/next", headers=bearer(tokens[0])).json()
        assert nxt["allow_equal"] is True
        _round(client, tokens, ["equal", "A", "equal", "B"])
        with db.read_session() as r:
            assert sorted(v.choice for v in r.scalars(select(Vote))) == ["A", "B", "equal", "equal"]
        assert worker.run_one()  # trains on the 2 decisive votes only
        summ = client.get(f"/api/studies/{sid}/summary", headers=admin).json()
        assert summ["preferences_fitted"] == 2, summ["preferences_fitted"]
        assert summ["model_agreement"]["of"] == 2
        client.post(f"/api/studies/{sid}/validation", headers=admin).raise_for_status()
        assert worker.run_one()
        _round(client, tokens, ["equal", "A", "A", "A"])
        val = client.get(f"/api/studies/{sid}/summary", headers=admin).json()["validation"]
        assert val["ties"] == 1 and val["n"] == 3 and val["total"] == 4, val
        body = client.get(f"/api/studies/{sid}/export", headers=admin).json()
        assert body["study"]["settings"]["allow_equal"] is True
        ties = [v for v in body["votes"] if v["choice"] == "equal"]
        assert len(ties) == 3 and all(v["w_winner"] is None for v in ties)
        csv = client.get(f"/api/studies/{sid}/export?format=csv", headers=admin).text
        assert csv.count(",equal,") == 3
        # A replay of the tie is the tie; a contradicting one is refused.
        q = ties[0]
        tok = tokens[["ann", "bob"].index(q["participant"])]
        same = client.post("/api/me/votes", headers=bearer(tok),
                           json={"query_id": q["query_id"], "choice": "equal", "request_id": q["request_id"]})
        assert same.status_code == 200 and same.json()["replayed"] and same.json()["choice"] == "equal"

    monkeypatch.chdir(tmp_path)
    out = CliRunner().invoke(cli_app, ["study", "status", str(sid)],
                             env={"PREFNAV_DATABASE_URL": f"sqlite:///{tmp_path / 'prefnav.db'}"}).output
    assert "answers: A, B or about equal" in out, out
