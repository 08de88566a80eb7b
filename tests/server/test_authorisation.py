"""Every endpoint x {no token, participant, other study's participant, admin}."""
from __future__ import annotations

import httpx
import pytest

from tests.server.conftest import bearer, create_study, wait_for

ADMIN_ENDPOINTS = [
    ("GET", "/api/studies"), ("POST", "/api/studies"), ("GET", "/api/studies/{sid}"),
    ("POST", "/api/studies/{sid}/iterations"), ("GET", "/api/studies/{sid}/iterations/1"),
    ("POST", "/api/studies/{sid}/validation"), ("POST", "/api/studies/{sid}/retry"), ("GET", "/api/studies/{sid}/summary"),
    ("GET", "/api/studies/{sid}/export"), ("GET", "/api/trajectories/{tid}"),
]


@pytest.fixture
def two_studies(server, admin):
    s1 = create_study(server.url, ["alice", "bob"], iterations=1, auto_advance=True)
    s2 = create_study(server.url, ["carol"], iterations=1, pairs_per_participant=2, auto_advance=True)
    wait_for(server.url, s1["id"], lambda s: s["state"] == "collecting")
    wait_for(server.url, s2["id"], lambda s: s["state"] == "collecting")
    return s1, s2


def test_authorisation_matrix(server, admin, two_studies):
    s1, s2 = two_studies
    url = server.url
    it = httpx.get(f"{url}/api/studies/{s1['id']}/iterations/1", headers=admin).json()
    tid = it["queries"][0]["trajectory_A"]
    alice, carol = s1["participants"][0]["token"], s2["participants"][0]["token"]
    for method, path in ADMIN_ENDPOINTS:
        p = path.format(sid=s1["id"], tid=tid)
        body = {"name": "x", "participants": ["y"]} if method == "POST" and path == "/api/studies" else None
        assert httpx.request(method, url + p, json=body).status_code == 401, p
        assert httpx.request(method, url + p, json=body, headers=bearer(alice)).status_code == 403, p
        assert httpx.request(method, url + p, json=body, headers=bearer("wrong-token")).status_code == 403, p
    # Participant endpoints: no token 401, a made-up token 403.
    for path in ("/api/me", "/api/me/next"):
        assert httpx.get(url + path).status_code == 401, path
        assert httpx.get(url + path, headers=bearer("nope")).status_code == 403, path
    # /api/me says whose token it is, study included, and nothing of another participant.
    assert httpx.get(url + "/api/me", headers=bearer(carol)).json() == {
        "name": "carol", "study_id": s2["id"], "study_name": s2["name"]}
    assert httpx.post(url + "/api/me/votes", json={"query_id": 1, "choice": "A", "request_id": "r"}).status_code == 401
    # A participant cannot vote on someone else's query, not even in another study.
    alice_q = httpx.get(url + "/api/me/next", headers=bearer(alice)).json()["query_id"]
    r = httpx.post(url + "/api/me/votes", headers=bearer(carol), json={"query_id": alice_q, "choice": "A", "request_id": "x"})
    assert r.status_code == 404
    bob = s1["participants"][1]["token"]
    r = httpx.post(url + "/api/me/votes", headers=bearer(bob), json={"query_id": alice_q, "choice": "A", "request_id": "x"})
    assert r.status_code == 404
    # Admin endpoints answer for the admin; unknown ids are 404.
    assert httpx.get(f"{url}/api/studies/{s1['id']}", headers=admin).status_code == 200
    assert httpx.get(f"{url}/api/studies/999", headers=admin).status_code == 404
    assert httpx.get(f"{url}/api/trajectories/999999", headers=admin).status_code == 404


def test_invalid_bodies_are_422_naming_the_field(server, admin):
    url = server.url
    cases = [({"participants": ["a"]}, "name"), ({"name": "x", "participants": []}, "participants"),
             ({"name": "x", "participants": ["a", "a"]}, "participants"),
             ({"name": "x", "participants": ["a"], "iterations": 0}, "iterations"),
             ({"name": "x", "participants": ["a"], "layout": "moon"}, "layout"),
             ({"name": "x", "participants": ["a"], "bogus": 1}, "bogus"),
             ({"name": "x", "participants": ["a"], "pairs_per_participant": 1}, "pairs_per_participant")]
    for body, field in cases:
        r = httpx.post(url + "/api/studies", json=body, headers=admin)
        assert r.status_code == 422, body
        assert field in r.text, (field, r.text)
    assert httpx.get(url + "/api/studies", headers=admin).json() == []  # nothing was created


def test_422_messages_read_as_sentences_and_do_not_echo_long_inputs(server, admin):
    """Before, our validators' messages came prefixed "Value error, " and a 5,000-character name
    was repeated back whole."""
    r = httpx.post(server.url + "/api/studies", json={"name": "x", "participants": ["a", "a"]}, headers=admin)
    (err,) = r.json()["errors"]
    assert r.status_code == 422 and err["loc"] == ["body", "participants"], r.text
    assert err["msg"] == "participant names must be unique", err
    long = "n" * 5000
    r = httpx.post(server.url + "/api/studies", json={"name": long, "participants": ["a"]}, headers=admin)
    (err,) = r.json()["errors"]
    assert r.status_code == 422 and err["loc"] == ["body", "name"] and err["type"] == "string_too_long", r.text
    assert err["input"] == "n" * 200 + "... (5000 characters)"
    assert len(r.text) < 1000
    # a missing field echoes the whole body: that too is not repeated when it is long
    r = httpx.post(server.url + "/api/studies", json={"name": "x", "notes": ["y" * 50] * 100}, headers=admin)
    errs = {e["loc"][-1]: e for e in r.json()["errors"]}
    assert r.status_code == 422 and errs["participants"]["type"] == "missing", r.text
    assert errs["participants"]["input"] == "(dict of 5424 characters as JSON, not repeated)", errs
    assert errs["notes"]["input"] == "(list of 5400 characters as JSON, not repeated)", errs  # an unknown field
    assert len(r.text) < 1000
    assert httpx.get(server.url + "/api/studies", headers=admin).json() == []
