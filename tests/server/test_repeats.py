"""Repeated pairs (issue 31, item 2), over HTTP on the real app in process.

With ``repeat_share`` 0.5, half of a participant's earlier pairs come back in the next round with
the sides swapped: the same two runs, new trajectory ids, the same payload shape, anywhere in the
round. Self-consistency (same answers of the same two w / repeats) is reported per participant
in the reliability route, the export and ``prefnav study status``; a repeat is never fitted."""
from __future__ import annotations

import random

from typer.testing import CliRunner

from prefnav_cli.main import app as cli_app
from server.render import Renderer
from server.worker import Worker
from tests.server.conftest import ADMIN, bearer, vote_round
from tests.server.inproc import app_client

STUDY = {"name": "repeats", "participants": ["ann", "bob"], "agents": 1, "steps": 10, "iterations": 2,
         "pairs_per_participant": 2, "validation_per_participant": 0, "controller": "scripted",
         "repeat_share": 0.5, "optimizer": {"n_update": 20, "n_sample": 50, "n_forward": 4}}


def test_repeats_come_back_swapped_are_reported_and_never_fitted(tmp_path, monkeypatch):
    admin = bearer(ADMIN)
    with app_client(tmp_path) as client:
        for bad in (-0.1, 0.6, "half"):
            r = client.post("/api/studies", json={**STUDY, "repeat_share": bad}, headers=admin)
            assert r.status_code == 422 and r.json()["errors"][0]["loc"][-1] == "repeat_share", r.text
        created = client.post("/api/studies", json=STUDY, headers=admin).json()
        assert created["settings"]["repeat_share"] == 0.5
        sid = created["id"]
        ann, bob = (p["token"] for p in created["participants"])
        worker = Worker(client.app.state.db, Renderer("scripted"))
        assert worker.run_one()
        client.post(f"/api/studies/{sid}/iterations", headers=admin).raise_for_status()
        # ann answers by what she sees: she keeps preferring the runs she preferred; bob by coin.
        preferred = set()

        def steady(nxt):
            a_key, b_key = str(nxt["A"]["poses"]), str(nxt["B"]["poses"])
            if b_key in preferred:
                return "B"
            preferred.add(a_key)
            return "A"

        rng = random.Random(1)
        first = vote_round(client, ann, steady)
        vote_round(client, bob, lambda n: rng.choice("AB"))
        assert worker.run_one()  # trains round 1, renders round 2 with one repeat each
        client.post(f"/api/studies/{sid}/iterations", headers=admin).raise_for_status()
        second = vote_round(client, ann, steady)
        vote_round(client, bob, lambda n: rng.choice("AB"))
        assert len(first) == 2 and len(second) == 3
        assert all(set(n) == set(first[0]) for n in second), "a repeat's payload must look like any other"
        assert all(set(n["A"]) == set(first[0]["A"]) for n in second)
        old_ids = {n[s]["trajectory_id"] for n in first for s in "AB"}
        assert not old_ids & {n[s]["trajectory_id"] for n in second for s in "AB"}, "a repeat shows new ids"
        firsts = {(str(n["A"]["poses"]), str(n["B"]["poses"])) for n in first}
        assert sum((str(n["B"]["poses"]), str(n["A"]["poses"])) in firsts for n in second) == 1

        assert worker.run_one()
        summ = client.get(f"/api/studies/{sid}/summary", headers=admin).json()
        assert summ["preferences_fitted"] == 8, "10 votes, of which 2 repeats: fitted 8"
        rel = client.get(f"/api/studies/{sid}/reliability", headers=admin).json()
        figs = {p["name"]: p["self_consistency"] for p in rel["participants"]}
        assert figs["ann"] == {"same": 1, "of": 1, "rate": 1.0}
        assert figs["bob"]["of"] == 1
        rnd2 = client.get(f"/api/studies/{sid}/iterations/2", headers=admin).json()["queries"]
        reps = [q for q in rnd2 if q["role"] == "repeat"]
        assert len(reps) == 2 and all(q["repeat_of"] for q in reps)
        body = client.get(f"/api/studies/{sid}/export", headers=admin).json()
        assert {p["name"]: p["self_consistency"] for p in body["reliability"]["participants"]} == figs
        assert sum(v["role"] == "repeat" for v in body["votes"]) == 2
        assert client.get(f"/api/studies/{sid}/export?format=csv", headers=admin).text.splitlines()[0].split(",")[-3:-1] == [
            "role", "repeat_of"]

    monkeypatch.chdir(tmp_path)
    out = CliRunner().invoke(cli_app, ["study", "status", str(sid)],
                             env={"PREFNAV_DATABASE_URL": f"sqlite:///{tmp_path / 'prefnav.db'}"}).output
    assert "repeats 50% of earlier pairs" in out and "ann: self-consistency 100% (1 of 1)" in out, out


def test_no_repeats_by_default(tmp_path):
    admin = bearer(ADMIN)
    with app_client(tmp_path) as client:
        created = client.post("/api/studies", json={**STUDY, "repeat_share": None}, headers=admin).json()
        assert created["settings"]["repeat_share"] == 0.0
        sid = created["id"]
        worker = Worker(client.app.state.db, Renderer("scripted"))
        assert worker.run_one()
        client.post(f"/api/studies/{sid}/iterations", headers=admin).raise_for_status()
        for p in created["participants"]:
            vote_round(client, p["token"], lambda n: "A")
        assert worker.run_one()
        rnd2 = client.get(f"/api/studies/{sid}/iterations/2", headers=admin).json()["queries"]
        assert len(rnd2) == 4 and all(q["role"] is None for q in rnd2)


def test_reliability_figures_over_http(tmp_path, monkeypatch):
    """Pairs of others (shared_share) give units judged by two participants: two participants who
    answer the same of every pair agree perfectly (alpha 1); model agreement and the median time
    to judge are per participant; all three are in the route, the export and `study status`."""
    admin = bearer(ADMIN)
    with app_client(tmp_path) as client:
        r = client.post("/api/studies", json={**STUDY, "shared_share": 0.7}, headers=admin)
        assert r.status_code == 422 and r.json()["errors"][0]["loc"][-1] == "shared_share", r.text
        created = client.post("/api/studies", json={**STUDY, "repeat_share": 0, "shared_share": 0.5},
                              headers=admin).json()
        sid, toks = created["id"], [p["token"] for p in created["participants"]]
        worker = Worker(client.app.state.db, Renderer("scripted"))
        assert worker.run_one()
        def rule(nxt):  # both judge by one rule of what they see, whichever side shows it
            return "A" if str(nxt["A"]["poses"]) >= str(nxt["B"]["poses"]) else "B"

        for _ in range(2):
            client.post(f"/api/studies/{sid}/iterations", headers=admin).raise_for_status()
            for t in toks:
                vote_round(client, t, rule)
            assert worker.run_one()
        rel = client.get(f"/api/studies/{sid}/reliability", headers=admin).json()
        ag = rel["agreement"]
        assert ag["statistic"] == "Krippendorff's alpha (nominal)" and ag["units"] == 2, ag
        assert ag["alpha"] in (1.0, None)  # None only if every answer was the same value
        for p in rel["participants"]:
            assert p["median_judge_s"] is not None and p["median_judge_s"] >= 0
        # Held out: only round 2's votes (2 each), each against the net trained on round 1 alone.
        import numpy as np
        from sqlalchemy import select

        from server import services as svc
        from server.models import Query, Study
        with client.app.state.db.read_session() as s:
            study = s.get(Study, sid)
            net, _ = svc.load_optimizer(s, study, 1)
            by_hand = {}
            for q in s.scalars(select(Query).where(Query.study_id == sid, Query.kind == "optimize",
                                                   Query.role.is_(None))):
                if q.iteration == 2 and q.vote is not None:
                    win, lose = svc._winner_loser(q)
                    mu, _ = net.mean_std(np.array([win, lose]))
                    by_hand.setdefault(q.participant.name, []).append(bool(mu[0] > mu[1]))
        for p in rel["participants"]:
            assert p["model_agreement"]["of"] == 2 == len(by_hand[p["name"]]), p
            assert p["model_agreement"]["same"] == sum(by_hand[p["name"]]), (p, by_hand)
        assert client.get(f"/api/studies/{sid}/export", headers=admin).json()["reliability"]["agreement"] == ag
    monkeypatch.chdir(tmp_path)
    out = CliRunner().invoke(cli_app, ["study", "status", str(sid)],
                             env={"PREFNAV_DATABASE_URL": f"sqlite:///{tmp_path / 'prefnav.db'}"}).output
    assert "agreement between participants: alpha" in out and "over 2 pairs judged by more than one" in out, out
    assert "model agreement" in out and "median time to judge" in out, out
