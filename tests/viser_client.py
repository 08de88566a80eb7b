"""A participant's browser, without the drawing: speaks viser's websocket protocol (of the pinned
version) so tests and ``benchmarks/viewer_load.py`` can press buttons and read what the viewer
sends. Server-to-client frames are two little-endian sizes, a zstd-compressed msgpack envelope
``{"messages": [...]}`` and binary buffers (left unread); client-to-server messages are plain msgpack.
"""
from __future__ import annotations

import asyncio

import msgspec
import zstandard


def decode(raw: bytes) -> list[dict]:
    """The messages of one websocket frame from the server."""
    n_inner = int.from_bytes(raw[0:8], "little")
    n_comp = int.from_bytes(raw[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(raw[16:16 + n_comp], max_output_size=n_inner)
    return msgspec.msgpack.decode(inner)["messages"]


def camera(width: int = 1000, height: int = 860) -> bytes:
    """The first message a browser sends: viser counts a client as connected from it on."""
    return msgspec.msgpack.encode({"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0],
                                   "position": [15.5, -8.0, 15.0], "fov": 0.87, "near": 0.01, "far": 1000.0,
                                   "image_height": height, "image_width": width, "look_at": [15.5, 4.4, 0.0],
                                   "up_direction": [0.0, 0.0, 1.0]})


def set_value(uuid: str, value=True) -> bytes:
    """A press of a button (``True``), or a new value of a button group, slider ..."""
    return msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": value}})


def gui_uuid(messages: list[dict], kind: str, label: str) -> str | None:
    """The uuid of the GUI element of message type ``kind`` (e.g. ``GuiButtonMessage``) with ``label``."""
    for m in messages:
        if m.get("type") == kind and m.get("props", {}).get("label") == label:
            return m["uuid"]
    return None


def moved_robots(messages: list[dict], side: str = "A") -> bool:
    return any(m.get("type") == "SceneNodeUpdateMessage" and m.get("name") == f"/{side}/robots"
               and "batched_positions" in m.get("updates", {}) for m in messages)


class SceneReader:
    """What one client was sent: scene node names and markdown texts, frame by frame."""

    def __init__(self, ws):
        self.ws, self.names, self.texts = ws, set(), []

    def _take(self, raw: bytes) -> None:
        for m in decode(raw):
            if isinstance(m.get("name"), str):
                self.names.add(m["name"])
            content = m.get("props", {}).get("_markdown") or m.get("updates", {}).get("_markdown")
            if isinstance(content, str):
                self.texts.append(content)

    async def until_text(self, marker: str, timeout: float = 30.0) -> None:
        """Reads until a markdown text containing ``marker`` has come."""
        while not any(marker in t for t in self.texts):
            self._take(await asyncio.wait_for(self.ws.recv(), timeout))

    async def settle(self, quiet: float = 1.0) -> None:
        """Reads on until nothing has come for ``quiet`` seconds (what was still in flight)."""
        try:
            while True:
                self._take(await asyncio.wait_for(self.ws.recv(), quiet))
        except asyncio.TimeoutError:
            pass
