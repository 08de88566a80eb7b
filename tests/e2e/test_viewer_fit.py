"""Issue 33: "the bottom third of the 3D area is empty and the robots are small". In Chromium, at
common window sizes, the two cafes (walls, floors and their "Robots A" / "Robots B" titles) span
most of the 3D canvas, none of it cut off; measured on the canvas's pixels, on the empty cafes a
participant sees before the first round (``tests/server/test_viewer_camera.py`` checks the same
from the camera the viewer sends, and that A is left of B)."""
from __future__ import annotations

import io
import time

import numpy as np
import pytest

from tests.e2e.conftest import E2E_OPTIMIZER
from tests.server.conftest import create_study

pytestmark = pytest.mark.e2e

#: window -> the shares of the canvas's height the cafes must span (before issue 33's fit:
#: 0.33, 0.36, 0.37 and 0.16; with it 0.67, 0.71, 0.77 and 0.32; the width was filled before too).
WINDOWS = {(1400, 860): 0.5, (1280, 720): 0.5, (1920, 1080): 0.55, (900, 1000): 0.25}
MIN_WIDTH = 0.85


def measure(png: bytes) -> dict:
    """Where a picture of the 3D canvas differs from its background (its corner pixel): the
    shares of its height and width that span and the first row drawn; and where A's blue robots
    and B's orange ones are (their mean x as a share of the width, None without any). The right
    16 px are left out: the docked panel casts a faint shadow there."""
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)[:, :-16]
    h, w, _ = img.shape
    drawn = np.abs(img - img[2, 2]).max(axis=2) > 6
    rows = np.flatnonzero(drawn.sum(axis=1) >= 5)
    cols = np.flatnonzero(drawn.sum(axis=0) >= 5)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    blue = np.flatnonzero((b - r >= 60).any(axis=0))
    orange = np.flatnonzero(((r - b >= 60) & (r - g >= 50)).any(axis=0))  # not the brown furniture
    return {"height": (rows[-1] - rows[0] + 1) / h if len(rows) else 0.0,
            "width": (cols[-1] - cols[0] + 1) / w if len(cols) else 0.0,
            "first_row": int(rows[0]) if len(rows) else -1,
            "a_x": float(blue.mean() / w) if len(blue) else None,
            "b_x": float(orange.mean() / w) if len(orange) else None}


def test_the_cafes_fill_the_3d_area_at_common_window_sizes(browser, e2e_server, artifacts):
    from playwright.sync_api import expect

    link = create_study(e2e_server.url, ["f1"], name="Camera fit (e2e)", agents=2, iterations=1,
                        pairs_per_participant=2, optimizer=E2E_OPTIMIZER)["participants"][0]["url"]
    ctx = browser.new_context(viewport={"width": 1400, "height": 860})
    page = ctx.new_page()
    page.goto(link)
    page.click("#start")  # the empty cafes under "Not started yet"
    viewer = page.frame_locator("#viewer")
    expect(viewer.get_by_text("This study has not started yet")).to_be_visible(timeout=30_000)
    close = viewer.locator("[class*=Notification-closeButton]")  # viser's "software WebGL" note
    if close.count():
        close.first.click()
    canvas = viewer.locator("canvas").first
    failures, seen = [], {}
    for (width, height), min_height in WINDOWS.items():
        page.set_viewport_size({"width": width, "height": height})
        # The canvas reports its new size, the viewer fits the camera again: wait until two
        # pictures a moment apart agree and meet the bounds. Two that agree but fall short are
        # not yet an answer: on a loaded machine the refit can arrive after a steady second
        # (CI once caught the old camera at 1920x1080, width 0.80); the 30 s limit decides.
        ok = lambda m: m["height"] >= min_height and m["width"] >= MIN_WIDTH and m["first_row"] > 0  # noqa: E731
        last, deadline = None, time.time() + 30
        while time.time() < deadline:
            time.sleep(1.0)
            box = canvas.bounding_box()  # in the page's coordinates
            now = measure(page.screenshot(clip=box))
            steady = last is not None and abs(now["height"] - last["height"]) < 0.01 and now["width"] > 0
            if steady and ok(now):
                break
            last = now
        page.screenshot(path=str(artifacts / f"viewer-fit-{width}x{height}.png"))
        seen[(width, height)] = {**now, "canvas": (round(box["width"]), round(box["height"]))}
        if not ok(now):
            failures.append(((width, height), now))
    ctx.close()
    assert not failures, (failures, seen)
