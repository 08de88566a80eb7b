"""Issue 33: "the replay page opened from the dashboard stays washed out and lacks the A/B labels".

viser's client connects once, then retries a lost connection only while its own document has
the focus; the replay page never focused its viewer iframe, so after one failed or dropped
connection the viewer stayed "Inactive", its panel dimmed to half opacity and no scene (no
"Robots A" / "Robots B"). Here the viewer is reached through a proxy (the setup
``PREFNAV_VISER_PUBLIC_URL`` is for) that refuses the first websocket and later cuts the live
one: the replay must come back each time, undimmed, with both cafes, and the page's legend names
A (left) and B (right)."""
from __future__ import annotations

import asyncio
import threading
import time

import httpx
import pytest

from tests.e2e.conftest import ADMIN, E2E_OPTIMIZER, ViewerServer, admin_headers
from tests.e2e.test_viewer_fit import measure
from tests.server.conftest import create_study, wait_for

pytestmark = pytest.mark.e2e


class FlakyProxy:
    """A TCP proxy to ``target_port`` on loopback that refuses the first websocket upgrade and
    can cut the live connections; plain HTTP (viser's page and its files) passes through."""

    def __init__(self, target_port: int):
        self.target_port, self.refused, self.websockets = target_port, 0, 0
        self._live: list[asyncio.StreamWriter] = []
        self._loop = asyncio.new_event_loop()
        started = threading.Event()
        threading.Thread(target=self._run, args=(started,), daemon=True).start()
        started.wait(10)

    def _run(self, started: threading.Event) -> None:
        async def main():
            self._server = await asyncio.start_server(self._handle, "127.0.0.1", 0)
            self.port = self._server.sockets[0].getsockname()[1]
            started.set()
            async with self._server:
                await self._server.serve_forever()

        try:
            self._loop.run_until_complete(main())
        except asyncio.CancelledError:
            pass

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        head = await reader.read(65536)
        if b"upgrade: websocket" in head.lower():
            if self.refused == 0:
                self.refused += 1
                writer.close()
                return
            self.websockets += 1
        up_reader, up_writer = await asyncio.open_connection("127.0.0.1", self.target_port)
        up_writer.write(head)
        self._live += [writer, up_writer]

        async def pipe(src: asyncio.StreamReader, dst: asyncio.StreamWriter) -> None:
            try:
                while data := await src.read(65536):
                    dst.write(data)
                    await dst.drain()
            except (ConnectionError, OSError):
                pass
            finally:
                dst.close()

        await asyncio.gather(pipe(reader, up_writer), pipe(up_reader, writer))

    def cut(self) -> None:
        """Close every connection open now (a network blip, a proxy restart)."""
        def close_all():
            for w in self._live:
                w.close()
            self._live.clear()
        self._loop.call_soon_threadsafe(close_all)

    def stop(self) -> None:
        self._loop.call_soon_threadsafe(self._server.close)


@pytest.fixture(scope="module")
def proxied(tmp_path_factory):
    srv = ViewerServer(tmp_path_factory.mktemp("replay"), {"PREFNAV_CONTROLLER": "scripted"})
    proxy = FlakyProxy(srv.viser_port)
    srv.env["PREFNAV_VISER_PUBLIC_URL"] = f"ws://127.0.0.1:{proxy.port}"
    srv.start()
    yield srv, proxy
    srv.stop()
    proxy.stop()


_PANEL_OPACITY = """(text) => {
  const el = [...document.querySelectorAll("h1, h2, h3")].find((e) => e.textContent.trim() === text);
  if (!el) return null;
  let o = 1;
  for (let e = el; e; e = e.parentElement) o *= parseFloat(getComputedStyle(e).opacity);
  return o;
}"""


def test_the_replay_reconnects_undimmed_with_both_cafes_and_a_legend(browser, proxied, artifacts):
    from playwright.sync_api import expect

    srv, proxy = proxied
    sid = create_study(srv.url, ["r1"], name="Replay (e2e)", iterations=1, pairs_per_participant=2,
                       controller="scripted", optimizer=E2E_OPTIMIZER)["id"]
    wait_for(srv.url, sid, lambda s: s["prepared"] >= 1)
    q = httpx.get(f"{srv.url}/api/studies/{sid}/iterations/1", headers=admin_headers(), timeout=30).json()["queries"][0]
    a, b = q["trajectory_A"], q["trajectory_B"]

    ctx = browser.new_context(viewport={"width": 1400, "height": 860})
    page = ctx.new_page()
    page.goto(srv.url + "/dashboard")
    page.evaluate("(t) => localStorage.setItem('prefnav.adminToken', t)", ADMIN)
    page.goto(f"{srv.url}/dashboard/replay?t={a},{b}")
    expect(page.locator("#legend")).to_be_visible()
    assert " ".join(page.locator("#legend").inner_text().split()) == f"A #{a} left B #{b} right"
    viewer = page.frame_locator("#viewer")
    # The first websocket was refused: the viewer must try again by itself.
    expect(viewer.get_by_text(f"Trajectories A = #{a}, B = #{b}")).to_be_visible(timeout=30_000)
    assert proxy.refused == 1
    frame = page.frames[1]
    assert frame.evaluate(_PANEL_OPACITY, "Replay") == 1.0, "the replay's panel is dimmed (not connected)"
    close = viewer.locator("[class*=Notification-closeButton]")  # viser's "software WebGL" note
    if close.count():
        close.first.click()
    time.sleep(1.5)  # the scene drawn
    page.screenshot(path=str(artifacts / "replay-1-reconnected.png"))
    drawn = measure(page.screenshot(clip=viewer.locator("canvas").first.bounding_box()))
    assert drawn["a_x"] is not None and drawn["b_x"] is not None and drawn["a_x"] < drawn["b_x"], drawn

    # The live connection drops (a blip, a proxy restart): the replay comes back by itself.
    connected = proxy.websockets
    proxy.cut()
    deadline = time.time() + 30
    while proxy.websockets == connected and time.time() < deadline:
        time.sleep(0.2)
    assert proxy.websockets > connected, "the viewer did not reconnect after the connection dropped"
    expect(viewer.get_by_text(f"Trajectories A = #{a}, B = #{b}")).to_be_visible(timeout=30_000)
    deadline = time.time() + 10
    while frame.evaluate(_PANEL_OPACITY, "Replay") != 1.0 and time.time() < deadline:
        time.sleep(0.2)
    assert frame.evaluate(_PANEL_OPACITY, "Replay") == 1.0, "the replay's panel stays dimmed after a drop"
    page.screenshot(path=str(artifacts / "replay-2-after-drop.png"))
    ctx.close()
