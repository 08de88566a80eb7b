"""The participant viewer over a real websocket: a client that speaks viser's protocol presses
Play on a rendered pair (real SQLite file, real migrations, scripted controller), and the
viewer plays it to the end: robots move every frame, each speed label ends beside its robot,
and a label is moved only once its robot has gone :data:`LABEL_SLACK_M` from where the label
was last put (every move is a websocket message, sent by one thread for all clients)."""
from __future__ import annotations

import asyncio

import numpy as np
import pytest

viser = pytest.importorskip("viser")
websockets = pytest.importorskip("websockets")

from server import services as svc  # noqa: E402
from server.render import Renderer  # noqa: E402
from server.viewer import LABEL_SLACK_M, StudyViewer  # noqa: E402
from server.worker import Worker  # noqa: E402
from tests.server.conftest import TINY_STUDY  # noqa: E402
from tests.viser_client import camera, decode, gui_uuid, moved_robots, set_value  # noqa: E402


@pytest.fixture
def viewer_with_a_pair(migrated_db):
    db = migrated_db
    with db.session() as s:
        study, tokens = svc.create_study(s, "viewer", ["ann"], **{**TINY_STUDY, "steps": 60, "agents": 4})
        study_id = study.id
    assert Worker(db, Renderer("scripted")).run_one()  # renders round 1
    with db.session() as s:
        svc.start_iteration(s, study_id)
    viewer = StudyViewer(db, notify=lambda: None, port=0).start()
    yield viewer, tokens[0][1]
    viewer.stop()


async def _play_to_the_end(viewer: StudyViewer, token: str):
    """Presses 4x and Play; returns the frames with moving robots, each label's position messages,
    and, before disconnecting, side A's data and where the server holds its labels."""
    label_moves: dict[str, list[list[float]]] = {}
    frames, ended = 0, False
    async with websockets.connect(f"ws://127.0.0.1:{viewer.port}/{token}",
                                  subprotocols=[f"viser-v{viser.__version__}"], max_size=None) as ws:
        await ws.send(camera())
        play = speed = None
        while play is None or speed is None:
            msgs = decode(await asyncio.wait_for(ws.recv(), 30))
            play = play or gui_uuid(msgs, "GuiButtonMessage", "Play")
            speed = speed or gui_uuid(msgs, "GuiButtonGroupMessage", "Speed: 1×")
        await ws.send(set_value(speed, "4×"))
        await ws.send(set_value(play))
        while True:
            try:  # after the end, read on until the viewer falls silent: the last frame may come after
                msgs = decode(await asyncio.wait_for(ws.recv(), 1.0 if ended else 30))
            except asyncio.TimeoutError:
                break
            frames += moved_robots(msgs)
            for m in msgs:
                if m.get("type") == "SetPositionMessage" and m["name"].startswith("/A/speed/"):
                    label_moves.setdefault(m["name"], []).append(m["position"])
                ended |= m.get("type") == "GuiUpdateMessage" and m["updates"].get("label") == "Play again"
        assert ended, "playback never reached the end"
        (sess,) = viewer.sessions.values()
        held = np.array([lab.position[:2] for lab in sess.scene["labels"]["A"]])
        return frames, label_moves, sess.pair.sides["A"], held


def test_playback_moves_robots_and_keeps_each_label_beside_its_robot(viewer_with_a_pair):
    viewer, token = viewer_with_a_pair
    frames, label_moves, side, held = asyncio.run(_play_to_the_end(viewer, token))
    final = side.poses[-1, :, :2]
    assert frames >= 10, "robots must move frame by frame (60 steps at 4x take 2.25 s at 15 frames/s)"
    assert label_moves, "no speed label followed its robot"
    for i in range(side.n_agents):
        name = f"/A/speed/{i}"
        placed = np.array(label_moves.get(name, [[*side.poses[0, i, :2], 0.45]]))
        # Each label ends within the slack of its robot's last pose, on the server and as sent.
        assert np.hypot(*(held[i] - final[i])) < LABEL_SLACK_M
        assert np.hypot(*(placed[-1, :2] - final[i])) < LABEL_SLACK_M
        # Consecutive moves of a label are at least the slack apart: no message for a robot that barely moved.
        if len(placed) > 1:
            assert np.hypot(*np.diff(placed[:, :2], axis=0).T).min() >= LABEL_SLACK_M - 1e-6
        # So a robot that travelled d metres moved its label at most d / slack times.
        travelled = np.hypot(*np.diff(side.poses[:, i, :2], axis=0).T).sum()
        assert len(label_moves.get(name, [])) <= travelled / LABEL_SLACK_M + 1e-9
