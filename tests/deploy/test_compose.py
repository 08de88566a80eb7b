"""docker-compose.yml and the Dockerfile, checked without a Docker engine."""
from __future__ import annotations

import json
import re
import shlex
from pathlib import Path

import jsonschema
import yaml

ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent


def _compose() -> dict:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def test_compose_file_is_valid_against_the_compose_spec_schema():
    schema = json.loads((HERE / "compose_spec.json").read_text())
    jsonschema.validate(_compose(), schema)  # raises with the offending path


def test_schema_check_can_fail():
    schema = json.loads((HERE / "compose_spec.json").read_text())
    bad = _compose()
    bad["services"]["app"]["ports"] = {"not": "a list"}
    try:
        jsonschema.validate(bad, schema)
    except jsonschema.ValidationError:
        return
    raise AssertionError("an invalid compose file passed validation")


def test_compose_has_app_volume_ports_and_postgres_profile():
    c = _compose()
    app = c["services"]["app"]
    assert any(str(v).startswith("prefnav-data:") for v in app["volumes"]) and "prefnav-data" in c["volumes"]
    ports = [_interpolate(p) for p in app["ports"]]
    assert ports == ["8000:8000", "8080:8080"]
    # The pages tell browsers the viewer's own port: with another host port in .env, the
    # container's viewer must listen on that same port.
    other = {"PREFNAV_VISER_PORT": "9191"}
    assert _interpolate(app["ports"][1], other) == "9191:9191"
    assert _interpolate(app["environment"]["PREFNAV_VISER_PORT"], other) == "9191"
    assert c["services"]["postgres"]["profiles"] == ["postgres"]
    env_example = (ROOT / ".env.example").read_text()
    for key in ("PREFNAV_DATABASE_URL", "PREFNAV_ADMIN_TOKEN", "PREFNAV_PUBLIC_URL", "PREFNAV_VISER_PUBLIC_URL"):
        assert key in env_example and key in json.dumps(app["environment"])


def _interpolate(value: str, env: dict | None = None) -> str:
    """Compose's ``${VAR:-default}`` substitution (the only form the file uses)."""
    env = env or {}
    return re.sub(r"\$\{(\w+):-([^}]*)\}", lambda m: env.get(m.group(1)) or m.group(2), str(value))


def _readme_main_command() -> str:
    text = (ROOT / "README.md").read_text()
    block = re.search(r"<!-- main-job -->\s*```(?:bash|sh)?\n(.+?)\n```", text, re.S)
    assert block, "README must mark its main-job command with <!-- main-job -->"
    return block.group(1).strip()


def test_container_installs_and_starts_like_the_readme():
    docker = (ROOT / "Dockerfile").read_text()
    assert "FROM python:3.11-slim" in docker
    assert re.search(r"^USER (?!root)\w+", docker, re.M), "the container must not run as root"
    assert "HEALTHCHECK" in docker and "/api/health" in docker
    assert "scripts/setup.sh" in docker
    cmd = json.loads(re.search(r"^CMD (\[.+\])$", docker, re.M).group(1))
    main = _readme_main_command()
    assert "scripts/setup.sh" in main
    serve = main.split("&&")[-1].strip()
    assert shlex.split(serve) == cmd, (serve, cmd)


def test_compose_runs_the_worker_as_a_service_on_the_apps_database():
    c = _compose()
    app, worker = c["services"]["app"], c["services"]["worker"]
    # The app must not start a worker of its own beside the service (two workers per database).
    assert app["environment"]["PREFNAV_RUN_WORKER"] == "false"
    assert worker["command"] == [".venv/bin/prefnav", "worker"] and worker["image"] == app["image"]
    assert [v for v in worker["volumes"] if str(v).startswith("prefnav-data:")] == \
        [v for v in app["volumes"] if str(v).startswith("prefnav-data:")]
    for key in ("PREFNAV_DATA_DIR", "PREFNAV_DATABASE_URL"):
        assert worker["environment"][key] == app["environment"][key]
    assert "ports" not in worker  # it serves nothing
    assert worker["healthcheck"] == {"disable": True}  # the image's check asks port 8000, the app's
