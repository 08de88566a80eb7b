"""server/viewer.py without a browser: the websocket-path mechanism of the pinned viser, routes,
geometry, numbers, and token masking in the access log."""
from __future__ import annotations

import asyncio
import logging
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

viser = pytest.importorskip("viser")
websockets = pytest.importorskip("websockets")

from server.pages import MaskTokens, mask  # noqa: E402
from server.viewer import (VISER_VERSION, Route, SideData, _extrude, cafe_meshes, numbers_at, speed_text,  # noqa: E402
                           parse_route, websocket_path)

ROOT = Path(__file__).resolve().parents[2]


def test_viser_is_pinned_to_the_version_the_viewer_was_written_for():
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    pins = [d for d in deps if re.match(r"viser\b", d)]
    assert pins == [f"viser=={VISER_VERSION}"], pins
    assert viser.__version__ == VISER_VERSION, "installed viser differs from the pin: pip install -e ."


def test_the_server_sees_each_clients_websocket_path():
    """The participant is identified by the websocket path (``/<token>``). viser has no public
    API for it; this guards the internals :func:`websocket_path` reads, across upgrades."""
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    seen: dict[int, str | None] = {}

    @server._websock_server.on_client_connect
    def _(conn):  # the same connection object the ClientHandle is built on
        seen[conn.client_id] = websocket_path(server, conn.client_id)

    async def connect(path: str):
        async with websockets.connect(f"ws://127.0.0.1:{server.get_port()}{path}",
                                      subprotocols=[f"viser-v{viser.__version__}"]):
            for _ in range(50):
                if len(seen) >= 1 and path in seen.values():
                    return
                await asyncio.sleep(0.02)

    try:
        asyncio.run(connect("/tok-ABC_123"))
        asyncio.run(connect("/replay/admin-tok/4/5?x=1"))
    finally:
        server.stop()
    assert sorted(v for v in seen.values()) == ["/replay/admin-tok/4/5?x=1", "/tok-ABC_123"]
    # A viser ClientHandle carries the connection's id, so the path is found from the handle too.
    assert "self.client_id: int = conn.client_id" in Path(viser.__file__).with_name("_viser.py").read_text()


@pytest.mark.parametrize("path,route", [
    ("/abcDEF-_123", Route("participant", "abcDEF-_123")),
    ("/abc?websocket=1", Route("participant", "abc")),
    ("/replay/tok/12", Route("replay", "tok", (12,))),
    ("/replay/tok/12/13", Route("replay", "tok", (12, 13))),
    ("/replay/tok/x", Route("invalid")),
    ("/replay", Route("invalid")),
    ("/", Route("invalid")),
    (None, Route("invalid")),
    ("/a/b", Route("invalid")),
])
def test_routes(path, route):
    assert parse_route(path) == route


def test_extruded_polygons_are_closed_and_face_outwards():
    verts, faces = _extrude(np.array([[0, 0], [0, 1], [1, 1], [1, 0]], float), 0.0, 2.0)  # clockwise input
    tri = verts[faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    outward = (tri.mean(axis=1) - verts.mean(axis=0))
    assert (np.einsum("ij,ij->i", normals, outward) > 0).all()
    # Every edge is shared by exactly two faces (a closed surface).
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert (counts == 2).all()


def test_cafe_meshes_have_walls_and_furniture():
    layout, meshes = cafe_meshes("cafe")
    assert {"wall", "table", "chair", "counter"} <= set(meshes)
    for v, f in meshes.values():
        assert v.shape[1] == 3 and f.max() < len(v)
    x0, y0, x1, y1 = layout.bounds
    v = meshes["wall"][0]
    assert v[:, 0].min() >= x0 - 0.2 and v[:, 0].max() <= x1 + 0.2 and v[:, 2].max() > 0.5


def _side(T=4, N=2) -> SideData:
    return SideData(trajectory_id=1, layout="cafe", dt=0.15, poses=np.zeros((T + 1, N, 3)),
                    v=np.full((T, N), 0.456), stopped=np.array([[False, False], [True, False], [True, True], [False, False]]),
                    t_social=np.array([[9.0, 4.0], [1.23, 4.0], [0.5, 3.0], [4.0, 4.0]]),
                    cum={"cum_waypointDist": np.array([1.0, 2.0, 150.4, 2345.6]), "cum_stop": np.array([0.0, -1, -3, -3]),
                         "cum_socialTimeScore": np.array([0.0, -0.69, -1.5, -1.5])})


def test_numbers_read_well():
    s = _side()
    assert numbers_at(s, -1)["speed"] == "—"
    n = numbers_at(s, 1)
    assert n == {"speed": "0.46 m/s", "r_stop": "−1 (1 stopped)", "t_social": "1.2 s", "cum_waypointDist": "2.0",
                 "cum_stop": "−1", "cum_socialTimeScore": "−0.7"}
    assert numbers_at(s, 0)["t_social"] == "≥ 4 s"
    assert numbers_at(s, 3)["cum_waypointDist"] == "2,346"
    assert numbers_at(s, 99) == numbers_at(s, 3)


def test_values_that_round_to_zero_have_no_minus_sign():
    assert speed_text(-0.04) == "0.0 m/s" and speed_text(-0.004, 2) == "0.00 m/s"
    assert speed_text(-0.3) == "−0.3 m/s" and speed_text(0.84) == "0.8 m/s"
    s = _side()
    s.v[:] = -0.001
    s.cum["cum_socialTimeScore"][:] = -0.02
    n = numbers_at(s, 2)
    assert n["speed"] == "0.00 m/s" and n["cum_socialTimeScore"] == "0.0"


def test_tokens_are_masked_in_access_logs():
    assert mask("GET /p/Zm9vYmFy-_x HTTP/1.1") == "GET /p/*** HTTP/1.1"
    rec = logging.LogRecord("uvicorn.access", logging.INFO, __file__, 1, '%s - "%s %s HTTP/%s" %d',
                            ("127.0.0.1:5", "GET", "/p/secret-token?x=1", "1.1", 200), None)
    MaskTokens().filter(rec)
    assert "secret-token" not in rec.getMessage() and "/p/***" in rec.getMessage()
