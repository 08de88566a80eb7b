"""Property-based fuzzing of every operation in the OpenAPI schema: no answer is a 5xx."""
from __future__ import annotations

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.checks import not_a_server_error

from tests.server.conftest import ADMIN, ServerProcess, create_study

TOKENS: dict[str, str] = {}


@pytest.fixture(scope="module")
def api_schema(tmp_path_factory):
    # No worker: fuzzed studies would otherwise render trajectories of any size.
    srv = ServerProcess(tmp_path_factory.mktemp("fuzz"), {"PREFNAV_RUN_WORKER": "false"}).start()
    created = create_study(srv.url, ["fuzzy"])
    TOKENS["participant"] = created["participants"][0]["token"]
    schema = schemathesis.openapi.from_url(srv.url + "/openapi.json")
    yield schema
    srv.stop()


def test_no_server_errors(api_schema):
    # Drives Hypothesis directly (schemathesis' pytest plugin does not load under pytest 9).
    operations = [result.ok() for result in api_schema.get_all_operations()]
    assert len(operations) >= 12
    for op in operations:
        token = TOKENS["participant"] if op.path.startswith("/api/me") else ADMIN

        @given(case=op.as_strategy())
        @settings(max_examples=30, deadline=None, suppress_health_check=list(HealthCheck), database=None)
        def check(case):
            case.call_and_validate(headers={"Authorization": f"Bearer {token}"}, checks=[not_a_server_error])

        check()


def test_schema_lists_every_route(api_schema):
    paths = set(api_schema.raw_schema["paths"])
    assert {"/api/health", "/api/studies", "/api/studies/{study_id}", "/api/me/next", "/api/me/votes",
            "/api/studies/{study_id}/export", "/api/trajectories/{traj_id}"} <= paths
