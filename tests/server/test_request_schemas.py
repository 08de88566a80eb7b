"""The request schemas say what the server accepts (issue 30, item 6): a body valid by the
OpenAPI schema is taken, one invalid by it refused (422). Before, ``participants: [""]``, a name
of spaces, a ``reason`` with a control character, ``completion_redirect`` without recruitment
and one participant with one pair were valid to the schema and refused, and ``"recruitment": 0``
or ``"iterations": "5"`` were invalid to it and taken (pydantic's lax mode)."""
from __future__ import annotations

import re
import unicodedata

import jsonschema
import pytest

from server.schemas import HTTP_ADDRESS, PARTICIPANT_NAME, PLAIN_TEXT, StudyCreate, VoteIn
from tests.server.conftest import ADMIN, bearer
from tests.server.inproc import app_client

STUDY = {"name": "bodies", "participants": ["ann", "bob"]}


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    with app_client(tmp_path_factory.mktemp("bodies")) as c:
        c.openapi = c.get("/openapi.json").json()
        yield c


def validator(openapi: dict, name: str) -> jsonschema.Draft202012Validator:
    return jsonschema.Draft202012Validator({"$ref": f"#/components/schemas/{name}", "components": openapi["components"]})


#: Bodies of POST /api/studies on either side of a rule the schema now states, and whether the
#: server takes them. Before, each of the first eleven was valid to the schema and refused, or
#: invalid to it and taken.
BODIES = [
    ({**STUDY, "participants": [""]}, False),
    ({**STUDY, "participants": ["   "]}, False),
    ({**STUDY, "participants": ["ann", "ann "]}, False),
    ({**STUDY, "participants": ["ann\u0007"]}, False),
    ({**STUDY, "recruitment": 0}, False),
    ({**STUDY, "iterations": "5"}, False),
    ({**STUDY, "watch_to_vote": "true"}, False),
    ({**STUDY, "completion_redirect": "https://x.org/done"}, False),
    ({**STUDY, "participants": ["solo"], "pairs_per_participant": 1}, False),
    ({**STUDY, "name": "a\tb"}, False),
    ({**STUDY, "recruitment": True, "completion_redirect": "https://x.org/(done)"}, False),
    ({**STUDY, "recruitment": True, "completion_redirect": "https://x.org/done?u=1"}, True),
    ({**STUDY, "participants": ["solo"], "pairs_per_participant": 2}, True),
    ({**STUDY, "participants": ["solo"]}, True),
    ({**STUDY, "participants": ["ann b", "Ünal", "李"], "name": "ok \u00e9"}, True),
    ({**STUDY, "iterations": 5.0, "repeat_share": 0}, True),
    ({**STUDY, "completion_redirect": None}, True),
]


@pytest.mark.parametrize(("body", "taken"), BODIES)
def test_a_study_body_is_taken_exactly_when_the_schema_says_it_is_valid(client, body, taken):
    assert validator(client.openapi, "StudyCreate").is_valid(body) == taken, body
    r = client.post("/api/studies", json=body, headers=bearer(ADMIN))
    assert r.status_code == (201 if taken else 422), r.text


def test_vote_bodies_take_json_types_only():
    assert VoteIn.model_validate({"query_id": 3.0, "choice": "A", "request_id": "r"}).query_id == 3
    for bad in ({"query_id": "3"}, {"query_id": True}, {"request_id": 5}, {"request_id": "a\x00"}):
        with pytest.raises(ValueError):
            VoteIn.model_validate({"query_id": 3, "choice": "A", "request_id": "r", **bad})


def test_the_text_patterns_say_what_the_validators_do():
    """Every code point: the schema's patterns (Python's re here; they avoid what ECMA-262 and
    jsonschema-rs read differently, such as \\s) against the validators' rules."""
    plain, name = re.compile(PLAIN_TEXT), re.compile(PARTICIPANT_NAME)
    for code in range(0x110000):
        c = chr(code)
        if unicodedata.category(c) == "Cs":
            continue  # unpaired surrogates: refused by the validators, not a character JSON Schema names
        control = unicodedata.category(c) == "Cc"
        assert bool(plain.match(f"a{c}b")) == (not control), hex(code)
        assert bool(name.match(c)) == (not control and not c.isspace()), hex(code)
        assert bool(name.match(f"a{c}b")) == (not control), hex(code)
    for v in ["https://x.org/done?u=1&b=%20", "http://a", "https://x.org/(a)", "https://x .org", "ftp://x", "https://"]:
        try:
            StudyCreate(**STUDY, recruitment=True, completion_redirect=v)
            ok = True
        except ValueError:
            ok = False
        assert bool(re.match(HTTP_ADDRESS, v)) == ok, v
