"""Attention checks (issue 31, item 1), over HTTP on the real app in process.

With ``attention_rate`` 0.5 half of a participant's pairs are checks: a clean run beside the same
run with every robot frozen a third of the way in. The payload looks like any other pair's; the
checks are never fitted; passed / of and the flag come in the reliability route, the export and
``prefnav study status``."""
from __future__ import annotations

import numpy as np
from typer.testing import CliRunner

from prefnav_cli.main import app as cli_app
from server import attention
from server.render import Renderer
from server.worker import Worker
from tests.server.conftest import ADMIN, bearer, vote_round
from tests.server.inproc import app_client

STUDY = {"name": "attention", "participants": ["ann", "bob"], "agents": 2, "steps": 30, "iterations": 2,
         "pairs_per_participant": 2, "validation_per_participant": 0, "controller": "scripted",
         "attention_rate": 0.5, "attention_fail_share": 0.25,
         "optimizer": {"n_update": 20, "n_sample": 50, "n_forward": 4}}


def moved_late(side: dict) -> float:
    """How far the robots move in the last half of a side (0 for a frozen side)."""
    poses = np.asarray(side["poses"])
    half = len(poses) // 2
    return float(np.abs(np.diff(poses[half:, :, :2], axis=0)).sum())


def watcher(nxt):  # looks: the side that still moves late in the clip
    return "A" if moved_late(nxt["A"]) >= moved_late(nxt["B"]) else "B"


def test_frozen_copy_stops_and_is_marked_stopped():
    from sim.params import HIGH, LOW
    from sim.trajectory import Trajectory

    r = Renderer("scripted")
    w = (LOW + HIGH) / 2
    clean, _ = next(iter(r.render_pairs("cafe", [(w, w)], 2, 30, [3])))
    clean = Trajectory.from_bytes(clean.to_bytes())
    fz = attention.frozen(clean)
    at = attention.freeze_step(30)
    assert at == 10
    assert np.array_equal(fz.poses[:at + 1], clean.poses[:at + 1]) and (fz.poses[at:] == fz.poses[at]).all()
    assert (fz.v[at:] == 0).all() and fz.stop[at:].all() and fz.steps == clean.steps
    assert attention.checks_due(0.5, 2, 0) == 2 and attention.checks_due(0.2, 4, 0) == 1
    assert attention.checks_due(0.0, 10, 0) == 0 and attention.checks_due(0.5, 2, 2) == 0


def test_checks_look_like_pairs_are_never_fitted_and_flag_the_inattentive(tmp_path, monkeypatch):
    admin = bearer(ADMIN)
    with app_client(tmp_path) as client:
        for key, bad in (("attention_rate", 0.6), ("attention_rate", -0.1), ("attention_rate", "x"),
                         ("attention_fail_share", 1.5), ("attention_fail_share", -0.01)):
            r = client.post("/api/studies", json={**STUDY, key: bad}, headers=admin)
            assert r.status_code == 422 and r.json()["errors"][0]["loc"][-1] == key, r.text
        plain = client.post("/api/studies", json={**STUDY, "name": "plain", "attention_rate": None,
                                                  "attention_fail_share": None}, headers=admin).json()
        assert plain["settings"]["attention_rate"] == 0.0 and plain["settings"]["attention_fail_share"] == 0.25
        created = client.post("/api/studies", json=STUDY, headers=admin).json()
        sid = created["id"]
        ann, bob = (p["token"] for p in created["participants"])
        worker = Worker(client.app.state.db, Renderer("scripted"))
        assert worker.run_one() and worker.run_one()  # both studies' first rounds
        client.post(f"/api/studies/{sid}/iterations", headers=admin).raise_for_status()
        first = vote_round(client, ann, watcher)
        vote_round(client, bob, lambda n: "A")
        assert len(first) == 4, "2 pairs + 2 checks (half of the pairs)"
        keys = set(first[0])
        assert all(set(n) == keys and set(n["A"]) == set(first[0]["A"]) for n in first), "same payload shape"
        assert not any("role" in n or "attention" in str(n.keys()) for n in first)
        rnd = client.get(f"/api/studies/{sid}/iterations/1", headers=admin).json()["queries"]
        checks = [q for q in rnd if q["role"] == "attention"]
        assert len(checks) == 4 and all(q["w1"] == q["w2"] for q in checks)
        ids = sorted(t for q in rnd for t in (q["trajectory_A"], q["trajectory_B"]))
        assert ids == list(range(ids[0], ids[0] + len(ids))), "ids are consecutive whatever the pair is"
        seeds = [q["env_seed"] for q in rnd]
        assert len(set(seeds)) == len(seeds)
        assert worker.run_one()  # trains round 1, renders round 2 with its checks
        summ = client.get(f"/api/studies/{sid}/summary", headers=admin).json()
        assert summ["preferences_fitted"] == 4, "8 votes, of which 4 on checks: fitted 4"
        client.post(f"/api/studies/{sid}/iterations", headers=admin).raise_for_status()
        second = vote_round(client, ann, watcher)
        vote_round(client, bob, lambda n: "A")
        assert len(second) == 4
        assert worker.run_one()
        summ = client.get(f"/api/studies/{sid}/summary", headers=admin).json()
        assert summ["preferences_fitted"] == 8
        rel = client.get(f"/api/studies/{sid}/reliability", headers=admin).json()
        figs = {p["name"]: p["attention"] for p in rel["participants"]}
        assert figs["ann"] == {"passed": 4, "of": 4, "failed": 0, "flagged": False}
        assert figs["bob"]["of"] == 4 and figs["bob"]["passed"] + figs["bob"]["failed"] == 4
        # bob answers "A" whatever is shown: flagged when more than a quarter of his checks failed
        assert figs["bob"]["flagged"] == (figs["bob"]["failed"] > 1)
        assert rel["settings"]["attention_rate"] == 0.5
        exp = client.get(f"/api/studies/{sid}/export?format=json", headers=admin).json()
        assert {p["name"]: p["attention"] for p in exp["reliability"]["participants"]} == figs
        assert sum(v["role"] == "attention" for v in exp["votes"]) == 8
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(cli_app, ["study", "status", str(sid)],
                             env={"PREFNAV_DATABASE_URL": f"sqlite:///{tmp_path / 'prefnav.db'}"})
    assert res.exit_code == 0, res.output
    assert "ann: " in res.output and "attention checks 4 of 4 passed" in res.output
    assert "attention checks 50% of pairs" in res.output
