"""The server freezes what start-up leaves out of the garbage collector's full passes (each one
walked ~300,000 objects, ~130 ms holding the GIL, a stall of every request), unless told not to."""
from __future__ import annotations

import asyncio
import gc

import pytest

from server.app import create_app
from server.config import Settings


def _frozen_during_lifespan(settings: Settings) -> int:
    app = create_app(settings, start_worker=False)

    async def run() -> int:
        async with app.router.lifespan_context(app):
            return gc.get_freeze_count()

    try:
        return asyncio.run(run())
    finally:
        gc.unfreeze()  # the test process keeps collecting its own garbage


@pytest.mark.parametrize("freeze", [True, False])
def test_start_up_objects_are_frozen_only_when_configured(tmp_path, freeze):
    gc.unfreeze()
    settings = Settings(_env_file=None, data_dir=tmp_path, database_url=f"sqlite:///{tmp_path / 'prefnav.db'}",
                        viser_enabled=False, gc_freeze=freeze, admin_token="t" * 32, controller="scripted")
    frozen = _frozen_during_lifespan(settings)
    if freeze:
        assert frozen > 10_000, frozen  # the imported modules, the app, the database engine ...
    else:
        assert frozen == 0
