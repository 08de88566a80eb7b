"""Settings come from the environment and from a `.env` file in the working directory."""
from __future__ import annotations

from server.config import Settings, StudyDefaults


def test_dotenv_sets_server_and_study_defaults_and_the_environment_wins(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for var in ("PREFNAV_PORT", "PREFNAV_STUDY_STEPS", "PREFNAV_STUDY_AGENTS"):
        monkeypatch.delenv(var, raising=False)
    (tmp_path / ".env").write_text("PREFNAV_PORT=8123\nPREFNAV_STUDY_STEPS=321\nPREFNAV_STUDY_AGENTS=4\n")
    monkeypatch.setenv("PREFNAV_STUDY_AGENTS", "6")
    assert Settings().port == 8123
    study = StudyDefaults()
    assert study.steps == 321
    assert study.agents == 6
    assert study.iterations == 10  # untouched defaults stay the paper's


def test_a_bad_study_default_stops_the_start_naming_the_variable(tmp_path, monkeypatch):
    """Before, the server started and every POST /api/studies answered 500 (``ten``), or every
    new study got a setting no request may set (``0`` iterations: stuck in draft)."""
    import pytest
    from typer.testing import CliRunner

    from prefnav_cli.main import app as cli
    from server.app import create_app
    from server.config import SettingsError, load

    monkeypatch.chdir(tmp_path)
    for value, reason in (("ten", "valid integer"), ("0", "greater than or equal to 1")):
        monkeypatch.setenv("PREFNAV_STUDY_ITERATIONS", value)
        with pytest.raises(SettingsError, match=rf"PREFNAV_STUDY_ITERATIONS='{value}': .*{reason}"):
            load(StudyDefaults)
        with pytest.raises(SettingsError, match="PREFNAV_STUDY_ITERATIONS"):
            create_app(Settings(data_dir=tmp_path / "data"))
        assert not (tmp_path / "data").exists()  # refused before anything was made
        result = CliRunner().invoke(cli, ["serve"], env={"PREFNAV_DATA_DIR": str(tmp_path / "data")})
        assert result.exit_code == 2 and f"PREFNAV_STUDY_ITERATIONS='{value}'" in result.output, result.output
        result = CliRunner().invoke(cli, ["study", "create", "--name", "x", "--participants", "a,b"],
                                    env={"PREFNAV_DATA_DIR": str(tmp_path / "data")})
        assert result.exit_code == 2 and f"PREFNAV_STUDY_ITERATIONS='{value}'" in result.output, result.output
    monkeypatch.setenv("PREFNAV_STUDY_ITERATIONS", "3")
    monkeypatch.setenv("PREFNAV_JOB_ATTEMPTS", "0")
    result = CliRunner().invoke(cli, ["study", "status"])
    assert result.exit_code == 2 and "PREFNAV_JOB_ATTEMPTS='0'" in result.output, result.output
    monkeypatch.delenv("PREFNAV_JOB_ATTEMPTS")
    monkeypatch.setenv("PREFNAV_CORS_ORIGINS", "https://a.example")  # a list must be JSON
    result = CliRunner().invoke(cli, ["serve"])
    assert result.exit_code == 2 and "PREFNAV_CORS_ORIGINS: not JSON" in result.output, result.output
    assert not (tmp_path / "data").exists()


def test_serve_refuses_a_port_it_cannot_listen_on_before_making_anything(tmp_path, monkeypatch):
    """Before, ``--port 99999`` listened on 34463 (mod 65536) and ``--port -1`` or a port in use
    failed only after migrations and the viewer had started."""
    import socket

    from typer.testing import CliRunner

    from prefnav_cli.main import app as cli

    monkeypatch.chdir(tmp_path)
    env = {"PREFNAV_DATA_DIR": str(tmp_path / "data")}
    for bad in ("99999", "0", "-1"):
        result = CliRunner().invoke(cli, ["serve", "--port", bad], env=env)
        assert result.exit_code == 2 and "--port" in result.output, result.output
    result = CliRunner().invoke(cli, ["serve"], env={**env, "PREFNAV_PORT": "99999"})
    assert result.exit_code == 2 and "PREFNAV_PORT='99999'" in result.output, result.output
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        result = CliRunner().invoke(cli, ["serve", "--port", str(port)], env=env)
    assert result.exit_code == 2, result.output
    assert f"cannot listen on 127.0.0.1:{port} (the port is in use)" in " ".join(result.output.split())
    assert not (tmp_path / "data").exists()  # no database was made or migrated


def test_the_port_check_binds_as_uvicorn_does():
    """IPv6 sockets are IPv6-only, as asyncio's server makes them: "::" is free while only IPv4
    listens on the port (before, a dual-stack test bind called it in use)."""
    import socket

    from prefnav_cli.server_cmds import _port_taken

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        assert _port_taken("127.0.0.1", port) == ("the port is in use", "--port or PREFNAV_PORT")
        assert _port_taken("::", port) is None
    assert _port_taken("127.0.0.1", port) is None  # closed: free again
