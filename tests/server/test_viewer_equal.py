"""The viewer's third button, "About equal" (issue 31, item 3): shown only in a study with
``allow_equal``, and a click stores the vote "equal". Over a real websocket (viser's protocol),
real SQLite file and migrations."""
from __future__ import annotations

import asyncio

import pytest

viser = pytest.importorskip("viser")
websockets = pytest.importorskip("websockets")

from sqlalchemy import select  # noqa: E402

from server import services as svc  # noqa: E402
from server.models import Vote  # noqa: E402
from server.render import Renderer  # noqa: E402
from server.viewer import StudyViewer  # noqa: E402
from server.worker import Worker  # noqa: E402
from tests.server.conftest import TINY_STUDY  # noqa: E402
from tests.viser_client import camera, decode, gui_uuid, set_value  # noqa: E402


def _viewer(db, allow_equal: bool):
    with db.session() as s:
        study, tokens = svc.create_study(s, "ties", ["ann"], **TINY_STUDY, watch_to_vote=False,
                                         allow_equal=allow_equal)
        sid = study.id
    assert Worker(db, Renderer("scripted")).run_one()
    with db.session() as s:
        svc.start_iteration(s, sid)
    return StudyViewer(db, notify=lambda: None, port=0).start(), tokens[0][1]


async def _session_and_button(viewer, token, click: bool):
    async with websockets.connect(f"ws://127.0.0.1:{viewer.port}/{token}",
                                  subprotocols=[f"viser-v{viser.__version__}"], max_size=None) as ws:
        await ws.send(camera())
        uuid = None
        while uuid is None:
            uuid = gui_uuid(decode(await asyncio.wait_for(ws.recv(), 30)), "GuiButtonMessage", "About equal")
        for _ in range(200):  # the session is registered once its pair is shown
            if viewer.sessions and next(iter(viewer.sessions.values())).mode == "pair":
                break
            await asyncio.sleep(0.05)
        (sess,) = viewer.sessions.values()
        with sess.lock:
            visible, disabled = sess.gui["vote_equal"].visible, sess.gui["vote_equal"].disabled
        if click:
            await ws.send(set_value(uuid))
            for _ in range(100):
                if sess.saved_vote is not None:
                    break
                await asyncio.sleep(0.05)
        return visible, disabled


@pytest.mark.parametrize("allow_equal", [True, False])
def test_the_third_button_shows_only_when_the_study_allows_ties(migrated_db, allow_equal):
    viewer, token = _viewer(migrated_db, allow_equal)
    try:
        visible, disabled = asyncio.run(_session_and_button(viewer, token, click=allow_equal))
    finally:
        viewer.stop()
    assert visible is allow_equal
    if allow_equal:
        assert not disabled
        with migrated_db.read_session() as r:
            assert [v.choice for v in r.scalars(select(Vote))] == ["equal"]
