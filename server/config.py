"""The one settings object of the server (pydantic-settings, ``PREFNAV_`` environment variables)."""
from __future__ import annotations

import re
from functools import lru_cache
from pathlib import Path
from typing import Literal, TypeVar

from pydantic import Field, ValidationError, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict
from pydantic_settings import SettingsError as PydanticSettingsError

#: The range of each numeric study setting: of the defaults below and of a study's own values
#: (``server.schemas.StudyCreate``).
STUDY_LIMITS: dict[str, tuple[int, int]] = {
    "agents": (1, 20), "steps": (10, 2000), "pairs_per_participant": (1, 20), "iterations": (1, 50),
    "validation_per_participant": (0, 50),
}
Layout = Literal["cafe", "structured", "unstructured", "mixed"]


def bounded(name: str, default: int | None):
    lo, hi = STUDY_LIMITS[name]
    return Field(default, ge=lo, le=hi)


class SettingsError(ValueError):
    """A ``PREFNAV_*`` variable (or ``.env`` line) the server cannot run with; says which."""


class StudyDefaults(BaseSettings):
    """Defaults of a new study (SPEC §9); each may be overridden per study."""

    model_config = SettingsConfigDict(env_prefix="PREFNAV_STUDY_", env_file=".env", extra="ignore")

    layout: Layout = "cafe"
    agents: int = bounded("agents", 10)
    steps: int = bounded("steps", 500)
    pairs_per_participant: int = bounded("pairs_per_participant", 2)
    iterations: int = bounded("iterations", 10)
    validation_per_participant: int = bounded("validation_per_participant", 6)


S = TypeVar("S", bound=BaseSettings)


def load(cls: type[S], **overrides) -> S:
    """``cls(**overrides)``, with an invalid variable reported by its name and value."""
    prefix = cls.model_config.get("env_prefix", "")
    try:
        return cls(**overrides)
    except ValidationError as exc:
        wrong = "; ".join(f"{prefix}{'_'.join(map(str, e['loc'])).upper()}={e.get('input')!r}: {e['msg']}"
                          for e in exc.errors())
    except PydanticSettingsError as exc:  # a list or dict variable that is not JSON
        field = re.search(r'field "([^"]+)"', str(exc))
        name = f"{prefix}{field.group(1).upper()}" if field else f"a {prefix}* variable"
        wrong = f'{name}: not JSON (a list is written like ["https://a.example"])'
    raise SettingsError(f"invalid setting: {wrong} (from the environment, .env or the command line)")


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="PREFNAV_", env_file=".env", extra="ignore")

    data_dir: Path = Field(Path("data"), description="Where the SQLite file lives (logs go to stdout).")
    database_url: str | None = Field(None, description="Any SQLAlchemy URL; default sqlite:///DATA_DIR/prefnav.db")
    db_wait_s: float = Field(30.0, ge=0, description="How long the server waits at start for the database to accept a connection.")
    admin_token: str | None = Field(None, description="Experimenter token; generated and printed once if unset.")
    host: str = "127.0.0.1"
    port: int = Field(8000, ge=1, le=65535, description="Port of the REST API, dashboard and pages.")
    viser_port: int = Field(8080, ge=1, le=65535,
                            description="Port of the participant viewer (viser); the next free one if taken.")
    viser_enabled: bool = Field(True, description="Run the participant viewer (viser) beside the API.")
    viser_host: str | None = Field(None, description="Interface the viewer binds; default HOST.")
    viser_public_url: str | None = Field(
        None, description="Viewer websocket base as browsers reach it (e.g. wss://study.example.org/viser); "
                          "default ws://<page host>:<viser port>.")
    public_url: str | None = Field(None, description="Base URL in participant links; default http://HOST:PORT")
    policy: Path | None = Field(None, description="Policy checkpoint; default the shipped one.")
    controller: str = Field("policy", description="'policy' (the checkpoint) or 'scripted'.")
    cors_origins: list[str] = Field(default_factory=list, description="Allowed CORS origins; none by default.")
    job_attempts: int = Field(3, ge=1, description="How often a failed job is retried before the study shows it failed.")
    job_retry_delay_s: float = Field(
        5.0, ge=0, description="Wait before a failed job's next attempt, doubled after each failure (5, 10, 20 s ...): "
                               "a database restart or a full disk for a moment does not use up every attempt.")
    worker_poll_s: float = Field(1.0, gt=0)
    gc_freeze: bool = Field(
        True, description="Exempt the objects made at start-up (torch, the policy, viser: ~300,000) from "
                          "the garbage collector's full passes, each of which otherwise stalls every request.")
    run_worker: bool = Field(True, description="Run a background worker for this server at all (off for API-only replicas, "
                                                "when another `prefnav worker` serves the database).")
    vote_batch_max: int = Field(
        64, ge=1, le=1000, description="Votes written in one transaction at most (group commit: the votes that arrive "
                                       "together share one fsync); 1 writes each vote on its own.")
    worker_mode: Literal["process", "thread"] = Field(
        "process", description="How `prefnav serve` runs its worker: `process`, a `prefnav worker` beside the server "
                               "(rendering and training then never hold the server's interpreter while votes wait), "
                               "or `thread`, inside the server process.")
    worker_nice: int = Field(
        0, ge=0, le=19, description="The niceness a `prefnav worker` process takes at its start (Unix). Measured on 2 "
                                    "cores (benchmarks/server_load.py): 10 did not make votes faster and made the "
                                    "turnaround 1.7 times longer, so it is 0; raise it where the worker must yield to "
                                    "other work on the machine.")
    worker_threads: int = Field(
        1, ge=1, le=256, description="Threads torch takes in the worker for rendering and training. Measured on 2 cores "
                                     "(benchmarks/server_load.py, worker busy): 1 took the paced vote p99 from 112 to "
                                     "54 ms and the turnaround from 11.0 to 7.0 s against torch's default (one per "
                                     "core), which leaves the server no core of its own.")
    max_body_bytes: int = Field(
        262_144, ge=1024, description="The largest request body taken, in bytes; a larger one is answered 413 "
                                      "before it is read (the largest valid body, a study of 100 participants, is ~15 kB).")
    request_timeout_s: float = Field(
        5.0, gt=0, le=300, description="A connection that has not sent a whole request (head and body) this many seconds "
                                       "after it opened, or after the request's first byte, is closed.")
    keep_alive_s: int = Field(5, ge=1, le=300, description="An idle connection is closed this many seconds after its last answer.")
    max_connections: int = Field(
        512, ge=1, le=100_000, description="Open connections to the API port at most; one more is answered 503 and closed "
                                           "(keep it under the open-file limit, `ulimit -n`, less ~100 for the database and the viewer).")
    max_header_bytes: int = Field(16_384, ge=1024, le=1_048_576,
                                  description="The largest request head (request line and headers); a larger one is answered 431.")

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
    return load(Settings)
