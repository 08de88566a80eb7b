"""One error body for every refusal, as the OpenAPI documents it (issue 30, item 6). Before, a
422 had ``detail`` as a list (request validation) or a string (the service layer), 401, 403,
404 and 409 were undocumented, and ``OPTIONS /api/studies`` was 405 with ``Allow: POST`` only.

The real app in process; the protocol's own answers (431, 503) in test_connections.py."""
from __future__ import annotations

import jsonschema
import pytest
from starlette.routing import compile_path

from tests.server.conftest import ADMIN, bearer
from tests.server.inproc import app_client

STUDY = {"name": "shapes", "participants": ["ann", "bob"]}
LIMIT = 4096


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    with app_client(tmp_path_factory.mktemp("shapes"), max_body_bytes=LIMIT) as c:
        c.openapi = c.get("/openapi.json").json()
        c.study = c.post("/api/studies", json=STUDY, headers=bearer(ADMIN)).json()
        yield c


def validator(openapi: dict, name: str) -> jsonschema.Draft202012Validator:
    return jsonschema.Draft202012Validator({"$ref": f"#/components/schemas/{name}",
                                            "components": openapi["components"]})


def documented(openapi: dict, method: str, path: str) -> dict | None:
    """The operation's ``responses`` for a request path, None for a path the schema has not."""
    for template, operations in openapi["paths"].items():
        if compile_path(template)[0].match(path):
            return operations.get(method.lower(), {}).get("responses")
    return None


def refusals(c) -> list[tuple[str, str, dict, int]]:
    sid = c.study["id"]
    admin, participant = bearer(ADMIN), bearer(c.study["participants"][0]["token"])
    return [
        ("GET", "/api/studies", {}, 401),
        ("GET", "/api/studies", {"headers": bearer("not-a-token")}, 403),
        ("GET", "/api/me", {"headers": admin}, 403),
        ("POST", "/api/me/votes", {"headers": participant, "json": {"query_id": 1, "choice": "A", "request_id": "r"}}, 404),
        ("GET", "/api/studies/999", {"headers": admin}, 404),
        ("GET", "/api/trajectories/5", {"headers": admin}, 404),
        ("GET", f"/api/studies/{sid}/iterations/1", {"headers": admin}, 404),
        ("GET", "/api/nowhere", {"headers": admin}, 404),
        ("DELETE", "/api/studies", {"headers": admin}, 405),
        ("POST", f"/api/studies/{sid}/iterations", {"headers": admin}, 409),
        ("POST", f"/api/studies/{sid}/retry", {"headers": admin}, 409),
        ("POST", f"/api/studies/{sid}/exclusions", {"headers": admin, "json": {"participant": "ann", "excluded": False}}, 409),
        ("POST", "/api/studies", {"headers": admin, "json": {**STUDY, "name": "n" * LIMIT}}, 413),
        ("POST", "/api/studies", {"headers": admin, "json": {**STUDY, "participants": [""]}}, 422),
        ("POST", "/api/studies", {"headers": admin, "json": {**STUDY, "completion_redirect": "https://x.org"}}, 422),
        ("POST", "/api/studies", {"headers": {**admin, "Content-Type": "application/json"}, "content": b"\xff{}"}, 422),
        ("POST", "/api/studies", {"headers": {**admin, "Content-Type": "application/json"}, "content": b"{"}, 422),
        ("GET", f"/api/studies/{sid}/export?format=xml", {"headers": admin}, 422),
        ("GET", "/api/studies/99999999999", {"headers": admin}, 422),
    ]


def test_every_refusal_has_the_one_documented_body(client):
    error = validator(client.openapi, "ErrorOut")
    for method, path, kwargs, status in refusals(client):
        r = client.request(method, path, **kwargs)
        assert r.status_code == status, (method, path, r.status_code, r.text)
        assert r.headers["content-type"] == "application/json", (method, path)
        body = r.json()
        error.validate(body)
        assert isinstance(body["detail"], str) and body["detail"], body
        assert ("errors" in body) == (status == 422), body
        responses = documented(client.openapi, method, path.split("?")[0])
        if responses is not None and status != 405:  # 405: a method the path does not have
            assert str(status) in responses, (method, path, status, sorted(responses))
            schema = responses[str(status)]["content"]["application/json"]["schema"]
            assert schema == {"$ref": "#/components/schemas/ErrorOut"}, (method, path, schema)


def test_each_refusal_names_what_is_wrong(client):
    sid = client.study["id"]
    r = client.get("/api/studies")
    assert r.headers["www-authenticate"] == "Bearer" and r.json() == {"detail": "missing bearer token"}
    r = client.delete("/api/studies", headers=bearer(ADMIN))
    assert r.headers["allow"] == "GET, HEAD, POST"  # Starlette named only the first route's, POST
    r = client.post(f"/api/studies/{sid}/iterations", headers=bearer(ADMIN)).json()
    assert r["state"] == "draft" and r["iteration"] == 0 and "being rendered" in r["detail"], r
    r = client.post("/api/studies", json={**STUDY, "participants": ["ann", 5]}, headers=bearer(ADMIN)).json()
    assert r["detail"] == "participants[1]: Input should be a valid string", r
    assert r["errors"][0]["loc"] == ["body", "participants", 1] and r["errors"][0]["type"] == "string_type", r
    r = client.post("/api/studies", json={**STUDY, "optimizer": {"n_top": 0}}, headers=bearer(ADMIN)).json()
    assert r["detail"] == "optimizer.n_top: Input should be greater than or equal to 1", r
    r = client.post("/api/studies", json={**STUDY, "completion_redirect": "https://x.org"}, headers=bearer(ADMIN)).json()
    assert r["errors"] == [{"loc": ["body", "completion_redirect"], "msg": r["detail"], "type": "value_error"}], r
    assert r["field"] == "completion_redirect" and "only a study with recruitment" in r["detail"], r
    r = client.post("/api/studies", content=b"\xff{}", headers={**bearer(ADMIN), "Content-Type": "application/json"})
    assert r.json()["errors"][0]["loc"] == ["body"] and "not UTF-8" in r.json()["detail"], r.text
    r = client.post("/api/studies", content=b'{"name": ', headers={**bearer(ADMIN), "Content-Type": "application/json"})
    assert r.json()["detail"].startswith("body: JSON decode error (Expecting value, at character 9)"), r.text
    r = client.get(f"/api/studies/{sid}/export?format=xml", headers=bearer(ADMIN)).json()
    assert r["detail"].startswith("format: Input should be 'json' or 'csv'") and r["errors"][0]["loc"] == ["query", "format"]
