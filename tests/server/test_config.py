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
