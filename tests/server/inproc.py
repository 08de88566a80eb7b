"""The real app in process (Starlette's TestClient), without worker or viewer: for HTTP tests
that need no rendering and should not pay for a server process each."""
from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path

from tests.server.conftest import ADMIN


@contextmanager
def app_client(data_dir: Path, **settings):
    from fastapi.testclient import TestClient

    from server.app import create_app
    from server.config import Settings

    conf = Settings(data_dir=data_dir, admin_token=ADMIN, viser_enabled=False, run_worker=False,
                    gc_freeze=False, controller="scripted", **settings)
    app = create_app(conf, start_worker=False)
    with TestClient(app, raise_server_exceptions=False) as client:
        yield client
