"""Bodies that Python's JSON reader accepts but JSON cannot answer with (issue 30, item 2):
NaN, Infinity, 1e400 (read as infinity) and lone surrogates. Each is a 422 that names the
field and stores nothing; before, building the 422 that echoes the input raised (a 500)."""
from __future__ import annotations

import pytest

from tests.server.conftest import ADMIN, bearer
from tests.server.inproc import app_client

JSON = {"Content-Type": "application/json"}
ADMIN_H = {**bearer(ADMIN), **JSON}
STUDY = '"name": "s", "participants": ["ann", "bob"]'

#: (body, the field the answer must name); ``None``: the body as a whole.
STUDY_BODIES = [
    ('{%s, "iterations": NaN}' % STUDY, "iterations"),
    ('{%s, "iterations": Infinity}' % STUDY, "iterations"),
    ('{%s, "iterations": -Infinity}' % STUDY, "iterations"),
    ('{%s, "steps": 1e400}' % STUDY, "steps"),
    ('{%s, "seed": -1e400}' % STUDY, "seed"),
    ('{%s, "optimizer": {"n_top": NaN}}' % STUDY, "n_top"),
    ('{%s, "auto_advance": NaN}' % STUDY, "auto_advance"),
    ('{%s, "layout": NaN}' % STUDY, "layout"),
    ('{%s, "unknown": NaN}' % STUDY, "unknown"),
    ('{"name": "\\ud800", "participants": ["ann", "bob"]}', "name"),
    ('{"name": "a\\udfffb", "participants": ["ann", "bob"]}', "name"),
    ('{"name": "s", "participants": ["ann", "\\ud800"]}', "participants"),
    ('{"name": NaN, "participants": ["ann", "bob"]}', "name"),
    ('{"name": "s", "participants": [NaN, "bob"]}', "participants"),
    ('{%s, "layout": "\\ud800"}' % STUDY, "layout"),
    ('{%s, "\\ud800x": 1}' % STUDY, None),
    ("NaN", None),
    ('"\\ud800"', None),
    ("[1e400]", None),
]
VOTE_BODIES = [
    ('{"query_id": NaN, "choice": "A", "request_id": "r"}', "query_id"),
    ('{"query_id": Infinity, "choice": "A", "request_id": "r"}', "query_id"),
    ('{"query_id": 1e400, "choice": "A", "request_id": "r"}', "query_id"),
    ('{"query_id": 1, "choice": NaN, "request_id": "r"}', "choice"),
    ('{"query_id": 1, "choice": "\\ud800", "request_id": "r"}', "choice"),
    ('{"query_id": 1, "choice": "A", "request_id": "\\ud800"}', "request_id"),
    ('{"query_id": 1, "choice": "A", "request_id": NaN}', "request_id"),
    ('{"query_id": 1, "choice": "A", "request_id": "r", "extra": -Infinity}', "extra"),
    ("Infinity", None),
]


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    with app_client(tmp_path_factory.mktemp("hostile")) as c:
        r = c.post("/api/studies", json={"name": "votes", "participants": ["ann", "bob"]}, headers=bearer(ADMIN))
        assert r.status_code == 201, r.text
        c.participant = r.json()["participants"][0]["token"]
        yield c


def _check_422(r, field):
    assert r.status_code == 422, (r.status_code, r.text)
    body = r.json()  # the answer is JSON that parses
    errors = body["errors"]
    assert isinstance(errors, list) and errors and isinstance(body["detail"], str)
    locs = [e["loc"] for e in errors]
    assert all(loc[0] == "body" for loc in locs), locs
    if field is not None:
        assert any(field in map(str, loc) for loc in locs), (field, locs)
        assert field in body["detail"], body


@pytest.mark.parametrize(("body", "field"), STUDY_BODIES)
def test_a_study_body_json_cannot_echo_is_a_422_naming_the_field(client, body, field):
    before = client.get("/api/studies", headers=bearer(ADMIN)).json()
    _check_422(client.post("/api/studies", content=body, headers=ADMIN_H), field)
    assert client.get("/api/studies", headers=bearer(ADMIN)).json() == before


@pytest.mark.parametrize(("body", "field"), VOTE_BODIES)
def test_a_vote_body_json_cannot_echo_is_a_422_naming_the_field(client, body, field):
    _check_422(client.post("/api/me/votes", content=body, headers={**bearer(client.participant), **JSON}), field)
    assert client.get("/api/studies", headers=bearer(ADMIN)).json()[0]["progress"][0]["voted"] == 0


def test_the_echoed_input_says_what_was_sent(client):
    r = client.post("/api/me/votes", content='{"query_id": NaN, "choice": "A", "request_id": "a\\ud800"}',
                    headers={**bearer(client.participant), **JSON})
    by_field = {e["loc"][-1]: e for e in r.json()["errors"]}
    assert by_field["query_id"]["input"] == "NaN"
    assert by_field["request_id"]["input"] == "a\\ud800"
