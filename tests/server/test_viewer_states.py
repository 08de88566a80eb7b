"""What a participant sees around a pair (issue 33): the plots start at t = 0 at step 0, the
chosen speed is marked, a vote is followed by a loading word over the empty cafes until the
next pair arrives whole, "Done, thank you!" is said once, and speed labels of bunched robots
do not pile up. Over a real websocket (viser's protocol), real SQLite file and migrations."""
from __future__ import annotations

import asyncio

import numpy as np
import pytest

viser = pytest.importorskip("viser")
websockets = pytest.importorskip("websockets")

from server import services as svc  # noqa: E402
from server.models import Study  # noqa: E402
from server.viewer import StudyViewer, labels_apart, speed_options  # noqa: E402
from tests.server.conftest import TINY_STUDY, open_tiny_study  # noqa: E402
from tests.viser_client import SceneReader, camera, decode, gui_uuid, set_value  # noqa: E402


def _connect(viewer: StudyViewer, token: str):
    return websockets.connect(f"ws://127.0.0.1:{viewer.port}/{token}",
                              subprotocols=[f"viser-v{viser.__version__}"], max_size=None)


@pytest.fixture
def viewer_with_pairs(migrated_db):
    _, token = open_tiny_study(migrated_db, "states")
    viewer = StudyViewer(migrated_db, notify=lambda: None, port=0).start()
    yield viewer, token
    viewer.stop()


async def _watch_and_vote(viewer: StudyViewer, token: str) -> dict:
    out: dict = {}
    async with _connect(viewer, token) as ws:
        await ws.send(camera())
        ids: dict = {}
        while len(ids) < 3:
            msgs = decode(await asyncio.wait_for(ws.recv(), 30))
            for key, kind, label in (("play", "GuiButtonMessage", "Play"), ("speed", "GuiButtonGroupMessage", "Speed: 1×"),
                                     ("A", "GuiButtonMessage", "A is better")):
                ids[key] = ids.get(key) or gui_uuid(msgs, kind, label)
            ids = {k: v for k, v in ids.items() if v}
        for _ in range(100):  # the session is registered once its pair is shown
            if viewer.sessions:
                break
            await asyncio.sleep(0.05)
        (sess,) = viewer.sessions.values()
        with sess.lock:
            out["plot_x_at_0"] = np.asarray(sess.gui["plots"]["cum_waypointDist"].data[0]).tolist()
            out["options_at_0"] = tuple(sess.gui["speed"].options)
        await ws.send(set_value(ids["speed"], "4×"))
        await ws.send(set_value(ids["play"]))
        ended = False
        while not ended:
            for m in decode(await asyncio.wait_for(ws.recv(), 30)):
                ended |= m.get("type") == "GuiUpdateMessage" and m["updates"].get("label") == "Play again"
        out["options_after"] = tuple(sess.gui["speed"].options)
        await ws.send(set_value(ids["A"]))
        names = []  # (message type, scene node) in the order sent after the vote
        try:
            while not any(t == "RemoveSceneNodeMessage" and n == "/loading" for t, n in names):
                names += [(m.get("type"), m.get("name")) for m in decode(await asyncio.wait_for(ws.recv(), 30))]
            for _ in range(3):
                names += [(m.get("type"), m.get("name")) for m in decode(await asyncio.wait_for(ws.recv(), 1.0))]
        except asyncio.TimeoutError:
            pass
        out["after_vote"] = names
    return out


def test_plots_start_at_zero_the_speed_is_marked_and_a_vote_shows_loading(viewer_with_pairs):
    viewer, token = viewer_with_pairs
    out = asyncio.run(_watch_and_vote(viewer, token))
    assert out["plot_x_at_0"] == [0.0]  # was [0.15]: a point one step in while every number read 0.0
    assert out["options_at_0"] == ("1× ✓", "2×", "4×")
    assert out["options_after"] == ("1×", "2×", "4× ✓")
    names = out["after_vote"]
    added = [i for i, (t, n) in enumerate(names) if n == "/loading" and t != "RemoveSceneNodeMessage"]
    removed = names.index(("RemoveSceneNodeMessage", "/loading"))
    assert added and added[0] < removed, names
    robots_again = [i for i, (t, n) in enumerate(names) if n == "/A/robots" and t != "RemoveSceneNodeMessage"
                    and i > added[0]]
    assert robots_again and robots_again[0] > removed, "the next pair's robots came while 'Loading' still showed"


def test_done_is_said_once(migrated_db):
    with migrated_db.session() as s:
        study, tokens = svc.create_study(s, "done", ["ann"], **TINY_STUDY)
        s.get(Study, study.id).state = "done"
    viewer = StudyViewer(migrated_db, notify=lambda: None, port=0).start()

    async def texts():
        async with _connect(viewer, tokens[0][1]) as ws:
            await ws.send(camera())
            seen = SceneReader(ws)
            await seen.until_text("Done, thank you!")
            await seen.settle()
            return seen.texts

    try:
        shown = asyncio.run(texts())
    finally:
        viewer.stop()
    assert sum(t.count("Done, thank you!") for t in set(shown)) == 1, shown  # (a text may be sent twice)
    assert any("All judgements of this study are in." in t for t in shown), shown


def test_speed_labels_of_bunched_robots_are_dropped():
    xy = np.array([[0.0, 0.0], [0.3, 0.0], [2.0, 0.0], [2.0, 0.5], [2.0, 1.2], [5.0, 5.0]])
    assert labels_apart(xy, 0.6).tolist() == [True, False, True, False, True, True]
    assert labels_apart(xy, 0.0).all()
    assert labels_apart(np.zeros((0, 2)), 0.6).tolist() == []


def test_speed_options_mark_the_chosen():
    assert speed_options("2×") == ("1×", "2× ✓", "4×")
