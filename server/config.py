"""The one settings object of the server (pydantic-settings, ``PREFNAV_`` environment variables)."""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class StudyDefaults(BaseSettings):
    """Defaults of a new study (SPEC §9); each may be overridden per study."""

    model_config = SettingsConfigDict(env_prefix="PREFNAV_STUDY_", env_file=".env", extra="ignore")

    layout: str = "cafe"
    agents: int = 10
    steps: int = 500
    pairs_per_participant: int = 2
    iterations: int = 10
    validation_per_participant: int = 6


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="PREFNAV_", env_file=".env", extra="ignore")

    data_dir: Path = Field(Path("data"), description="Where the SQLite file lives (logs go to stdout).")
    database_url: str | None = Field(None, description="Any SQLAlchemy URL; default sqlite:///DATA_DIR/prefnav.db")
    db_wait_s: float = Field(30.0, ge=0, description="How long the server waits at start for the database to accept a connection.")
    admin_token: str | None = Field(None, description="Experimenter token; generated and printed once if unset.")
    host: str = "127.0.0.1"
    port: int = 8000
    viser_port: int = Field(8080, description="Port of the participant viewer (viser); the next free one if taken.")
    viser_enabled: bool = Field(True, description="Run the participant viewer (viser) beside the API.")
    viser_host: str | None = Field(None, description="Interface the viewer binds; default HOST.")
    viser_public_url: str | None = Field(
        None, description="Viewer websocket base as browsers reach it (e.g. wss://study.example.org/viser); "
                          "default ws://<page host>:<viser port>.")
    public_url: str | None = Field(None, description="Base URL in participant links; default http://HOST:PORT")
    policy: Path | None = Field(None, description="Policy checkpoint; default the shipped one.")
    controller: str = Field("policy", description="'policy' (the checkpoint) or 'scripted'.")
    cors_origins: list[str] = Field(default_factory=list, description="Allowed CORS origins; none by default.")
    job_attempts: int = Field(3, description="How often a failed job is retried before the study shows it failed.")
    worker_poll_s: float = 1.0
    gc_freeze: bool = Field(
        True, description="Exempt the objects made at start-up (torch, the policy, viser: ~300,000) from "
                          "the garbage collector's full passes, each of which otherwise stalls every request.")
    run_worker: bool = Field(True, description="Run the background worker in this process (off for API-only replicas).")

    @field_validator("controller")
    @classmethod
    def _controller(cls, v: str) -> str:
        if v not in ("policy", "scripted"):
            raise ValueError("controller must be 'policy' or 'scripted'")
        return v

    @property
    def url(self) -> str:
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'prefnav.db').resolve()}"

    @property
    def base_url(self) -> str:
        return (self.public_url or f"http://{self.host}:{self.port}").rstrip("/")


@lru_cache
def get_settings() -> Settings:
    return Settings()
