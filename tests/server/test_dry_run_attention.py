"""Dry run (issue 31, item 6's check): a whole simulated study of 4 careful bots (``cafe``) and
1 inattentive one (``random``) with attention checks, over HTTP on the real app in process. The
bots judge from the payload only (``prefnav bots``' own :func:`choose`). The inattentive bot is
flagged, the careful ones are not; the same study run again with the flagged bot excluded after
they are flagged trains on the careful bots' votes only (D_preference rebuilt). Both validations are printed (``-s``) for the note."""
from __future__ import annotations

import random

import numpy as np

from prefnav_cli.bots_cmds import choose
from server.render import Renderer
from server.worker import Worker
from tests.server.conftest import ADMIN, bearer
from tests.server.inproc import app_client

KINDS = ["cafe"] * 4 + ["random"]
STUDY = {"participants": [f"p{i}" for i in range(5)], "agents": 2, "steps": 40, "iterations": 3,
         "pairs_per_participant": 2, "validation_per_participant": 4, "controller": "scripted",
         "attention_rate": 0.5, "attention_fail_share": 0.25,
         "optimizer": {"n_update": 30, "n_sample": 60, "n_forward": 4}}


def _answer_round(client, toks, rng):
    for tok, kind in zip(toks, KINDS):
        while (nxt := client.get("/api/me/next", headers=bearer(tok)).json())["status"] == "pair":
            client.post("/api/me/votes", headers=bearer(tok), json={
                "query_id": nxt["query_id"], "choice": choose(nxt, kind, 0.3, rng),
                "request_id": f"v{nxt['query_id']}"}).raise_for_status()


def _run(client, worker, name, exclude_flagged: bool):
    admin = bearer(ADMIN)
    created = client.post("/api/studies", json={**STUDY, "name": name}, headers=admin).json()
    sid, toks = created["id"], [p["token"] for p in created["participants"]]
    rng = np.random.default_rng(0)
    assert worker.run_one()
    for k in range(1, STUDY["iterations"] + 1):
        client.post(f"/api/studies/{sid}/iterations", headers=admin).raise_for_status()
        _answer_round(client, toks, rng)
        if exclude_flagged:  # the experimenter excludes a participant once flagged
            rel = client.get(f"/api/studies/{sid}/reliability", headers=admin).json()
            for p in rel["participants"]:
                if p["attention"]["flagged"] and not p["excluded"]:
                    client.post(f"/api/studies/{sid}/exclusions", headers=admin, json={
                        "participant": p["name"], "excluded": True, "reason": "failed attention checks"}
                    ).raise_for_status()
        assert worker.run_one()
    client.post(f"/api/studies/{sid}/validation", headers=admin).raise_for_status()
    assert worker.run_one()
    _answer_round(client, toks, rng)
    st = client.get(f"/api/studies/{sid}", headers=admin).json()
    assert st["state"] == "done", st
    return (client.get(f"/api/studies/{sid}/reliability", headers=admin).json(),
            client.get(f"/api/studies/{sid}/summary", headers=admin).json())


def test_dry_run_flags_the_inattentive_bot(tmp_path, monkeypatch):
    # Sides and the checks' w from a seeded generator, so the coin-flipping bot's luck is fixed.
    monkeypatch.setattr("server.worker._blind", random.Random(7))
    with app_client(tmp_path) as client:
        worker = Worker(client.app.state.db, Renderer("scripted"))
        rel_in, sum_in = _run(client, worker, "with", exclude_flagged=False)
        rel_out, sum_out = _run(client, worker, "without", exclude_flagged=True)
    for rel in (rel_in, rel_out):
        att = [p["attention"] for p in rel["participants"]]
        assert all(a["of"] == 6 for a in att), att  # 2 + 2 + 2 checks each over 3 rounds
        assert [a["flagged"] for a in att] == [False] * 4 + [True], att
        assert all(a["passed"] == 6 for a in att[:4]), "a careful bot never picks the frozen run"
    assert [p["excluded"] for p in rel_out["participants"]] == [False] * 4 + [True]
    assert sum_out["preferences_fitted"] == 24 and sum_in["preferences_fitted"] == 30
    v_in, v_out = sum_in["validation"], sum_out["validation"]
    assert "included" not in v_in, "nobody excluded: one figure"
    inc = v_out["included"]
    assert inc["excluded"] == ["p4"] and inc["total"] == 16 and v_out["total"] == 20  # 4 per participant
    assert inc["n"] <= v_out["n"] <= inc["n"] + 4 and inc["k"] <= v_out["k"] <= inc["k"] + 4
    careful = lambda rel: [p["attention"]["passed"] for p in rel["participants"]]  # noqa: E731
    print(f"\nDRY RUN with the inattentive bot: validation {v_in['k']}/{v_in['n']}; "
          f"checks passed {careful(rel_in)} of 6; alpha {rel_in['agreement']['alpha']}")
    print(f"DRY RUN it excluded once flagged: validation {v_out['k']}/{v_out['n']}, "
          f"without p4 {inc['k']}/{inc['n']}; "
          f"checks passed {careful(rel_out)} of 6")
