"""The camera is fitted to the two cafes (issue 33: "the bottom third of the 3D area is empty and
the robots are small"): projected with the camera the viewer sends, the cafes fill the canvas at
the common window sizes, A left of B; a resized canvas is fitted again, but never once the
participant has moved the camera. Over a real websocket (viser's protocol), on the empty cafes a
participant sees before the first round (no rendering needed), real SQLite file and migrations."""
from __future__ import annotations

import asyncio
import math

import msgspec
import numpy as np
import pytest

viser = pytest.importorskip("viser")
websockets = pytest.importorskip("websockets")

from server import services as svc  # noqa: E402
from server.viewer import StudyViewer, cafe_meshes  # noqa: E402
from server.viewer_geometry import fit_camera, screen_axes  # noqa: E402
from tests.server.conftest import TINY_STUDY  # noqa: E402
from tests.viser_client import decode  # noqa: E402

#: The 3D canvas (px) of a participant's page in windows of 1400 x 860, 1280 x 720, 1920 x 1080
#: and 900 x 1000: the window less the page's 47 px header and viser's 400 px docked panel.
CANVASES = {"1400x860": (1000, 813), "1280x720": (880, 673), "1920x1080": (1520, 1033), "900x1000": (500, 953)}
#: Shares of the canvas the two floors must span. Before the fit of issue 33 (seen from the
#: entrance side, 56 degrees up, viser's 75 degree field of view) the cafes spanned 0.28 of the
#: height at 1400 x 860 and 0.13 at 900 x 1000.
MIN_HEIGHT = {"1400x860": 0.5, "1280x720": 0.5, "1920x1080": 0.55, "900x1000": 0.22}
MIN_WIDTH = 0.85
BROWSER_FOV = math.radians(75.0)  #: viser's own field of view, until the viewer sets one


def camera_message(width: int, height: int, position=(15.5, -8.0, 15.0), look_at=(15.5, 4.4, 0.0),
                   fov: float = BROWSER_FOV) -> bytes:
    """What a browser sends when its canvas or camera changes."""
    return msgspec.msgpack.encode({"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0],
                                   "position": list(position), "fov": fov, "near": 0.01, "far": 1000.0,
                                   "image_height": height, "image_width": width, "look_at": list(look_at),
                                   "up_direction": [0.0, 0.0, 1.0]})


def project(points: np.ndarray, position, look_at, fov: float, aspect: float) -> np.ndarray:
    """Normalised device coordinates (-1 to 1 across the canvas, y up) of ``points`` seen from
    ``position`` looking at ``look_at`` with +z up, as three.js draws them."""
    f, r, u = screen_axes(np.asarray(position, float) - np.asarray(look_at, float))
    q = np.asarray(points, float) - np.asarray(position, float)
    depth, t = q @ f, math.tan(fov / 2)
    return np.c_[(q @ r) / (depth * t * aspect), (q @ u) / (depth * t)]


class Camera:
    """The camera and cafe offsets one client was sent, message by message."""

    def __init__(self, ws):
        self.ws, self.position, self.look_at, self.fov, self.offsets = ws, None, None, BROWSER_FOV, {"A": (0.0, 0.0)}
        self.titles: dict[str, str] = {}
        self.moves = 0  #: camera positions received

    def take(self, messages: list[dict]) -> None:
        for m in messages:
            t = m.get("type")
            if t == "SetCameraPositionMessage":
                self.position, self.moves = m["position"], self.moves + 1
            elif t == "SetCameraLookAtMessage":
                self.look_at = m["look_at"]
            elif t == "SetCameraFovMessage":
                self.fov = m["fov"]
            elif t == "SetPositionMessage" and m["name"] in ("/A", "/B"):
                self.offsets[m["name"][1:]] = tuple(m["position"][:2])
            elif t == "LabelMessage" and m["name"].endswith("/title"):
                self.titles[m["name"]] = m["props"]["text"]

    async def until_built(self, timeout: float = 30.0) -> None:
        """Reads until both cafes are built, and what followed (the camera fitted to them)."""
        while "/B/title" not in self.titles:
            self.take(decode(await asyncio.wait_for(self.ws.recv(), timeout)))
        await self.settle()

    async def until_moved(self, moves: int, timeout: float) -> bool:
        """Reads until ``moves`` camera positions in all have come, and what followed; whether they came."""
        try:
            while self.moves < moves:
                self.take(decode(await asyncio.wait_for(self.ws.recv(), timeout)))
        except asyncio.TimeoutError:
            return False
        await self.settle()
        return True

    async def settle(self, quiet: float = 1.0) -> None:
        try:
            while True:
                self.take(decode(await asyncio.wait_for(self.ws.recv(), quiet)))
        except asyncio.TimeoutError:
            pass

    def floors(self, layout: str, width: int, height: int) -> dict[str, np.ndarray]:
        """Each side's floor corners in normalised device coordinates."""
        x0, y0, x1, y1 = cafe_meshes(layout)[0].bounds
        out = {}
        for side in ("A", "B"):
            ox, oy = self.offsets.get(side, (0.0, 0.0))
            corners = [(x + ox, y + oy, 0.0) for x in (x0, x1) for y in (y0, y1)]
            out[side] = project(np.array(corners), self.position, self.look_at, self.fov, width / height)
        return out


def _connect(viewer: StudyViewer, token: str):
    return websockets.connect(f"ws://127.0.0.1:{viewer.port}/{token}",
                              subprotocols=[f"viser-v{viser.__version__}"], max_size=None)


@pytest.fixture
def waiting_viewer(migrated_db):
    """A participant of a study not started: the page shows both empty cafes."""
    with migrated_db.session() as s:
        _, tokens = svc.create_study(s, "camera", ["ann"], **TINY_STUDY)
    viewer = StudyViewer(migrated_db, notify=lambda: None, port=0).start()
    yield viewer, tokens[0][1]
    viewer.stop()


def _shares(floors: dict[str, np.ndarray]) -> tuple[float, float]:
    pts = np.concatenate(list(floors.values()))
    return float(np.ptp(pts[:, 0]) / 2), float(np.ptp(pts[:, 1]) / 2)


def test_the_two_cafes_fill_the_canvas_at_common_window_sizes(waiting_viewer):
    viewer, token = waiting_viewer

    async def fitted(width: int, height: int) -> Camera:
        async with _connect(viewer, token) as ws:
            await ws.send(camera_message(width, height))
            cam = Camera(ws)
            await cam.until_built()
            return cam

    for name, (w, h) in CANVASES.items():
        cam = asyncio.run(fitted(w, h))
        floors = cam.floors("cafe", w, h)
        wide, high = _shares(floors)
        assert high >= MIN_HEIGHT[name] and wide >= MIN_WIDTH, (name, wide, high)
        pts = np.concatenate(list(floors.values()))
        assert np.all(np.abs(pts) <= 1.0), (name, pts)  # nothing cut off
        assert floors["A"][:, 0].max() < floors["B"][:, 0].min(), "A is left of B, as the page's legend says"
        assert cam.titles == {"/A/title": "Robots A", "/B/title": "Robots B"}


def test_the_fit_is_as_close_as_the_margins_allow():
    """Every point inside the margins, and the nearest such camera: the points touch both edges
    of one direction (top and bottom, or left and right)."""
    x0, y0, x1, y1 = cafe_meshes("cafe")[0].bounds
    points = np.array([(x, y, z) for x in (x0, x1) for y in (y0 - 13, y1) for z in (0.0, 1.2)])
    direction = np.array([-math.cos(1.2), 0.0, math.sin(1.2)])
    top, right, bottom, left = margins = (0.08, 0.02, 0.03, 0.02)
    for aspect in (0.5, 1.0, 1.23, 2.0, 4.0):
        position, look_at = fit_camera(points, direction, 0.8, aspect, margins)
        x, y = project(points, position, look_at, 0.8, aspect).T
        assert look_at[2] == pytest.approx(0.0)
        eps = 1e-9
        assert x.max() <= 1 - 2 * right + eps and x.min() >= -1 + 2 * left - eps, aspect
        assert y.max() <= 1 - 2 * top + eps and y.min() >= -1 + 2 * bottom - eps, aspect
        across = x.max() == pytest.approx(1 - 2 * right) and x.min() == pytest.approx(-1 + 2 * left)
        up = y.max() == pytest.approx(1 - 2 * top) and y.min() == pytest.approx(-1 + 2 * bottom)
        assert across or up, aspect


def test_a_resized_canvas_is_fitted_again_unless_the_participant_moved_the_camera(waiting_viewer):
    viewer, token = waiting_viewer

    async def session() -> dict:
        out = {}
        async with _connect(viewer, token) as ws:
            await ws.send(camera_message(1000, 813))
            cam = Camera(ws)
            await cam.until_built()
            # The window narrows; the browser reports the camera it was told to use.
            await ws.send(camera_message(500, 953, cam.position, cam.look_at, cam.fov))
            out["refitted"] = await cam.until_moved(cam.moves + 1, timeout=15.0)
            out["narrow"] = _shares(cam.floors("cafe", 500, 953))
            # The participant turns the view, then widens the window: the view stays theirs.
            moved = (cam.position[0] + 2.0, cam.position[1] + 1.0, cam.position[2])
            await ws.send(camera_message(500, 953, moved, cam.look_at, cam.fov))
            await ws.send(camera_message(1520, 1033, moved, cam.look_at, cam.fov))
            moves = cam.moves
            (sess,) = viewer.sessions.values()
            for _ in range(300):  # until the server has the wide canvas (its callbacks follow)
                if sess.client.camera.image_width == 1520:
                    break
                await asyncio.sleep(0.05)
            await cam.settle(2.0)
            out["moved_after_drag"] = cam.moves > moves
        return out

    out = asyncio.run(session())
    assert out["refitted"], "a narrower canvas keeps the view fitted to the wide one"
    assert out["narrow"][0] >= MIN_WIDTH and out["narrow"][1] >= MIN_HEIGHT["900x1000"], out
    assert not out["moved_after_drag"], "the viewer took the camera back from the participant"



def test_two_quick_resizes_end_fitted_to_the_last_canvas(waiting_viewer):
    """A browser whose canvas changes twice before the first refit reaches it reports the second
    size with the camera it had before: that is not the participant's drag, and the view ends
    fitted to the last canvas, as a page opened at that size is (CI caught the view left fitted
    to the size before, at 1920 x 1080)."""
    viewer, token = waiting_viewer

    async def session() -> dict:
        async with _connect(viewer, token) as ws:
            await ws.send(camera_message(1520, 1033))
            cam = Camera(ws)
            await cam.until_built()
            wide = cam.position
        async with _connect(viewer, token) as ws:
            await ws.send(camera_message(1000, 813))
            cam = Camera(ws)
            await cam.until_built()
            before = (cam.position, cam.look_at, cam.fov)
            await ws.send(camera_message(880, 673, *before))
            await cam.until_moved(cam.moves + 1, timeout=15.0)  # the server refitted to 880 x 673
            await ws.send(camera_message(1520, 1033, *before))  # sent before that refit came
            await cam.until_moved(cam.moves + 1, timeout=5.0)
            return {"wide": wide, "after": cam.position}

    out = asyncio.run(session())
    assert np.allclose(out["after"], out["wide"], atol=0.01), out
