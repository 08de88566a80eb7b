"""A participant who opens the page before the first round sees the study's layout, both sides
empty, under the waiting message: not a blank canvas. Over a real websocket (viser's protocol),
real SQLite file and migrations."""
from __future__ import annotations

import asyncio

import pytest

viser = pytest.importorskip("viser")
websockets = pytest.importorskip("websockets")

from server import services as svc  # noqa: E402
from server.viewer import StudyViewer  # noqa: E402
from tests.server.conftest import TINY_STUDY  # noqa: E402
from tests.viser_client import SceneReader, camera  # noqa: E402


async def _scene_until_waiting(viewer: StudyViewer, token: str) -> tuple[set[str], list[str], str | None]:
    """Names of the scene nodes sent, the markdown texts up to the waiting heading, and the
    layout the server holds as built (read before disconnecting, which drops the session)."""
    async with websockets.connect(f"ws://127.0.0.1:{viewer.port}/{token}",
                                  subprotocols=[f"viser-v{viser.__version__}"], max_size=None) as ws:
        await ws.send(camera())
        seen = SceneReader(ws)
        await seen.until_text("Not started yet")
        await seen.settle()  # the scene is built before the heading is set
        (sess,) = viewer.sessions.values()
        built = sess.layout_built
    return seen.names, seen.texts, built


@pytest.mark.parametrize("layout", ["cafe", "structured"])
def test_a_waiting_participant_sees_the_empty_layout(migrated_db, layout):
    with migrated_db.session() as s:
        _, tokens = svc.create_study(s, "waiting", ["ann"], **{**TINY_STUDY, "layout": layout})
    viewer = StudyViewer(migrated_db, notify=lambda: None, port=0).start()
    try:
        names, texts, built = asyncio.run(_scene_until_waiting(viewer, tokens[0][1]))
        assert built == layout
    finally:
        viewer.stop()
    for side in ("A", "B"):
        assert {f"/{side}/floor", f"/{side}/wall", f"/{side}/title"} <= names, sorted(names)
        assert not any(n.startswith(f"/{side}/robots") or n.startswith(f"/{side}/speed") for n in names), sorted(names)
