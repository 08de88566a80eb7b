"""Excluding a participant's votes from training and including them again (issue 31, item 1):
admin route and ``prefnav study exclude/include``, each change logged (migration 0006) and in
the export; the training job rebuilds D_preference from the included participants' votes."""
from __future__ import annotations

from typer.testing import CliRunner

from prefnav_cli.main import app as cli_app
from server.render import Renderer
from server.worker import Worker
from tests.server.conftest import ADMIN, bearer
from tests.server.inproc import app_client

STUDY = {"name": "exclusion", "participants": ["ann", "bob", "cy"], "agents": 1, "steps": 10, "iterations": 3,
         "pairs_per_participant": 2, "validation_per_participant": 0, "controller": "scripted",
         "optimizer": {"n_update": 20, "n_sample": 50, "n_forward": 4}}


def _vote_all(client, tokens):
    for tok in tokens:
        while (nxt := client.get("/api/me/next", headers=bearer(tok)).json())["status"] == "pair":
            client.post("/api/me/votes", headers=bearer(tok), json={
                "query_id": nxt["query_id"], "choice": "A", "request_id": f"v{nxt['query_id']}"}).raise_for_status()


def test_exclude_include_logged_and_training_rebuilds_d_preference(tmp_path, monkeypatch):
    admin = bearer(ADMIN)
    with app_client(tmp_path) as client:
        created = client.post("/api/studies", json=STUDY, headers=admin).json()
        sid = created["id"]
        toks = [p["token"] for p in created["participants"]]
        worker = Worker(client.app.state.db, Renderer("scripted"))
        assert worker.run_one()
        url = f"/api/studies/{sid}/exclusions"
        for bad in ({"participant": "bob"}, {"participant": "", "excluded": True},
                    {"participant": "bob", "excluded": True, "reason": "x" * 501},
                    {"participant": "bob", "excluded": "maybe"}, {"participant": "bob", "excluded": True, "extra": 1}):
            r = client.post(url, json=bad, headers=admin)
            assert r.status_code == 422, (bad, r.text)
        assert client.post(url, json={"participant": "bob", "excluded": True}).status_code in (401, 403)
        r = client.post(url, json={"participant": "nobody", "excluded": True}, headers=admin)
        assert r.status_code == 404 and "nobody" not in r.text
        assert client.post(f"/api/studies/999/exclusions", json={"participant": "bob", "excluded": True},
                           headers=admin).status_code == 404
        assert client.post(url, json={"participant": "bob", "excluded": False}, headers=admin).status_code == 409

        client.post(f"/api/studies/{sid}/iterations", headers=admin).raise_for_status()
        _vote_all(client, toks)
        r = client.post(url, json={"participant": "bob", "excluded": True, "reason": "failed checks"}, headers=admin)
        assert r.status_code == 200 and r.json()["excluded"] is True and r.json()["reason"] == "failed checks"
        assert client.post(url, json={"participant": "bob", "excluded": True}, headers=admin).status_code == 409
        client.post(url, json={"participant": "cy", "excluded": True}, headers=admin).raise_for_status()
        r = client.post(url, json={"participant": "ann", "excluded": True}, headers=admin)
        assert r.status_code == 409, "nobody would be left to train on"
        client.post(url, json={"participant": "cy", "excluded": False}, headers=admin).raise_for_status()
        assert worker.run_one()  # training 1 without bob: ann's and cy's 4 votes
        assert client.get(f"/api/studies/{sid}/summary", headers=admin).json()["preferences_fitted"] == 4

        client.post(f"/api/studies/{sid}/iterations", headers=admin).raise_for_status()
        _vote_all(client, toks)
        assert worker.run_one()  # training 2, bob still out: 8 of 12
        assert client.get(f"/api/studies/{sid}/summary", headers=admin).json()["preferences_fitted"] == 8
        rel = client.get(f"/api/studies/{sid}/reliability", headers=admin).json()
        assert [p["excluded"] for p in rel["participants"]] == [False, True, False]

        client.post(url, json={"participant": "bob", "excluded": False, "reason": "ok after all"},
                    headers=admin).raise_for_status()
        client.post(f"/api/studies/{sid}/iterations", headers=admin).raise_for_status()
        _vote_all(client, toks)
        assert worker.run_one()  # training 3 rebuilds D_preference with bob's earlier votes back: all 18
        assert client.get(f"/api/studies/{sid}/summary", headers=admin).json()["preferences_fitted"] == 18

        log = client.get(url, headers=admin).json()
        assert [(e["participant"], e["excluded"]) for e in log["log"]] == [
            ("bob", True), ("cy", True), ("cy", False), ("bob", False)]
        assert log["excluded"] == [] and log["log"][0]["at"].endswith("Z")
        exp = client.get(f"/api/studies/{sid}/export?format=json", headers=admin).json()
        assert exp["exclusions"] == log["log"]
        assert "participant_excluded" in client.get(f"/api/studies/{sid}/export?format=csv",
                                                    headers=admin).text.splitlines()[0]

    monkeypatch.chdir(tmp_path)
    env = {"PREFNAV_DATABASE_URL": f"sqlite:///{tmp_path / 'prefnav.db'}"}
    res = CliRunner().invoke(cli_app, ["study", "exclude", str(sid), "cy", "--reason", "test"], env=env)
    assert res.exit_code == 0 and "cy's votes are excluded" in res.output, res.output
    res = CliRunner().invoke(cli_app, ["study", "exclude", str(sid), "cy"], env=env)
    assert res.exit_code == 1 and "already excluded" in res.output
    res = CliRunner().invoke(cli_app, ["study", "status", str(sid)], env=env)
    assert "cy: " in res.output and "EXCLUDED from training" in res.output, res.output
    res = CliRunner().invoke(cli_app, ["study", "include", str(sid), "cy"], env=env)
    assert res.exit_code == 0 and "included in" in res.output
    res = CliRunner().invoke(cli_app, ["study", "include", str(sid), "nobody"], env=env)
    assert res.exit_code == 2
