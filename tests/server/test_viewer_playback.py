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
from server import viewer as viewer_module  # noqa: E402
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
    placements = []  # where the server put side A's labels after each frame
    render = viewer._render_frame

    def recording(sess):
        render(sess)
        placements.append(sess.scene["label_xy"]["A"].copy())

    viewer._render_frame = recording
    frames, label_moves, side, held = asyncio.run(_play_to_the_end(viewer, token))
    final = side.poses[-1, :, :2]
    assert frames >= 10, "robots must move frame by frame (60 steps at 4x take 2.25 s at 15 frames/s)"
    assert label_moves, "no speed label followed its robot"
    # Playback ended, so every label sits exactly on its robot: on the server and as last sent.
    np.testing.assert_allclose(held, final, atol=1e-6)
    for i in range(side.n_agents):
        sent = label_moves.get(f"/A/speed/{i}")
        if sent is not None:
            np.testing.assert_allclose(sent[-1][:2], final[i], atol=1e-5)
        # While playing, a label moved only once its robot was the slack away (the last move
        # is the snap at the end). viser may drop superseded messages, so this is read on the server.
        moves = [p[i] for p, q in zip(placements[1:], placements[:-1]) if not np.array_equal(p[i], q[i])]
        steps = np.hypot(*np.diff(np.array([placements[0][i], *moves]), axis=0).T)
        assert np.all(steps[:-1] >= LABEL_SLACK_M - 1e-9), steps
        # So a robot that travelled d metres moved its label at most d / slack times, plus the snap.
        travelled = np.hypot(*np.diff(side.poses[:, i, :2], axis=0).T).sum()
        assert len(moves) <= travelled / LABEL_SLACK_M + 1


class _Clock:
    """A fake monotonic clock that the playback loop's waits and ticks advance."""

    def __init__(self, stop_at: float):
        self.t, self.stop_at, self.waits = 0.0, stop_at, []

    def monotonic(self) -> float:
        return self.t

    def wait(self, timeout: float) -> bool:  # Event.wait: True means "stop"
        self.waits.append(timeout)
        self.t += timeout
        return self.t >= self.stop_at


@pytest.mark.parametrize("work_s,expected_ticks", [(0.04, 15), (0.10, 9)])
def test_the_playback_thread_keeps_a_fixed_rate_and_always_rests(monkeypatch, work_s, expected_ticks):
    """One pass over the clients taking ``work_s``: frames stay 1/FPS apart while the work fits
    in a period (a rest of a whole period after the work gave 9 frames/s at 40 ms); when it does
    not, the thread still rests MIN_IDLE of a period between passes, and playback time follows the clock."""
    clock = _Clock(stop_at=0.99)  # (not 1.0: the sum of the waits may fall just short of it)
    monkeypatch.setattr(viewer_module.time, "monotonic", clock.monotonic)
    viewer = StudyViewer(db=None, notify=lambda: None)
    viewer._stop = clock
    ticks = []

    def tick(sess, now, elapsed):
        ticks.append((now, elapsed))
        clock.t += work_s

    viewer._tick = tick
    viewer.sessions = {0: object()}
    viewer._loop()
    assert len(ticks) == expected_ticks
    assert min(clock.waits) >= viewer_module.MIN_IDLE / viewer_module.FPS - 1e-12
    # elapsed is the real time between passes, so playback speed does not depend on the load
    assert sum(e for _, e in ticks) == pytest.approx(ticks[-1][0])


def test_playback_follows_the_clock_but_never_jumps_ahead_unseen():
    advance = viewer_module.advance_playback
    dt, steps = 0.15, 500
    # On time, at 1x: one frame (1/15 s) of playback, and it counts as watched.
    step, watched = advance(10.0, 10.0, 1 / 15, 1.0, dt, steps)
    assert step == pytest.approx(10.0 + (1 / 15) / dt) and watched == step
    # A 5 s stall at 4x plays 0.5 s, not 5 s: 13.3 steps instead of 133 never drawn (the old
    # loop counted them as watched, so a stalled server could enable the vote unseen).
    step, watched = advance(10.0, 10.0, 5.0, 4.0, dt, steps)
    assert step == pytest.approx(10.0 + 4.0 * viewer_module.MAX_FRAME_GAP_S / dt)
    assert watched == step
    # Playing on from a point scrubbed ahead of what was watched does not extend it.
    step, watched = advance(300.0, 40.0, 1 / 15, 2.0, dt, steps)
    assert step > 300.0 and watched == 40.0
    # The end is the end.
    assert advance(499.9, 499.9, 0.2, 4.0, dt, steps) == (500.0, 500.0)
