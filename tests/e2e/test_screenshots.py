"""The README's screenshots, made from the real demo server in Chromium: the experimenter's
dashboard and a participant's page with a pair playing.

With ``PREFNAV_WRITE_SCREENSHOTS=1`` the images replace ``docs/img/dashboard.png`` and
``docs/img/participant.png`` (commit them); otherwise they go to a temporary directory, so the
test still checks that both pages render into non-trivial images.
"""
from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import httpx
import pytest

from prefnav_cli.bots_cmds import run_bots
from tests.e2e.conftest import ADMIN, admin_headers
from tests.server.conftest import ServerProcess, free_port, wait_for

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parents[2]
WRITE = os.environ.get("PREFNAV_WRITE_SCREENSHOTS") == "1"


class DemoServer(ServerProcess):
    """``prefnav serve --demo`` on the embedded SQLite default, with a known admin token (to log
    in to the dashboard) and trajectories of 150 steps (long enough to look like a cafe at work,
    short enough to render in seconds)."""

    def __init__(self, data_dir: Path):
        super().__init__(data_dir, {"PREFNAV_VISER_PORT": str(free_port()), "PREFNAV_STUDY_STEPS": "150"})
        self.env.pop("PREFNAV_DATABASE_URL", None)

    def argv(self) -> list[str]:
        return [sys.executable, "-m", "prefnav_cli.main", "serve", "--demo"]


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    srv = DemoServer(tmp_path_factory.mktemp("demo")).start()
    yield srv
    srv.stop()


def _out_dir(tmp_path: Path) -> Path:
    out = ROOT / "docs" / "img" if WRITE else tmp_path
    out.mkdir(parents=True, exist_ok=True)
    return out


def _assert_not_trivial(png: Path, min_bytes: int = 30_000) -> None:
    """A real picture: big enough, and neither blank nor one flat colour."""
    from PIL import Image, ImageStat

    assert png.stat().st_size > min_bytes, (png, png.stat().st_size)
    img = Image.open(png).convert("L")
    assert img.width >= 800 and img.height >= 500, img.size
    assert ImageStat.Stat(img).stddev[0] > 10, "the screenshot is (nearly) one flat colour"
    assert len(img.getcolors(maxcolors=1 << 16) or range(1 << 16)) > 50, "too few grey levels"


def _wait_for_round(url: str, iteration: int, timeout: float = 300.0) -> dict:
    return wait_for(url, 1, lambda s: s["state"] == "collecting" and s["iteration"] == iteration, timeout=timeout)


def test_screenshots_of_dashboard_and_participant(browser, demo, tmp_path):
    from playwright.sync_api import expect

    out = _out_dir(tmp_path)
    links = json.loads((demo.data_dir / "demo-links.json").read_text())
    people = links["participants"]
    assert [p["name"] for p in people] == ["alice", "bob", "carol", "dave", "erin"]

    # Round 1 (opened by the demo by itself): every participant votes, through bots; the model
    # is trained and round 2 opens. In round 2 all but alice vote, so the dashboard shows a
    # round in progress and results after one iteration, and alice still has a pair to show.
    _wait_for_round(demo.url, 1)
    run_bots(demo.url, [p["token"] for p in people], "cafe", study=1, until="round", echo=lambda s: None)
    _wait_for_round(demo.url, 2)
    run_bots(demo.url, [p["token"] for p in people[1:]], "cafe", study=1, until="round", seed=1,
             echo=lambda s: None)
    summary = httpx.get(f"{demo.url}/api/studies/1/summary", headers=admin_headers(), timeout=30).json()
    assert summary["w_best"] is not None

    ctx = browser.new_context(viewport={"width": 1400, "height": 900})
    page = ctx.new_page()
    page.goto(f"{demo.url}/dashboard?study=1")
    page.fill("#token", ADMIN)
    page.click("#login-form button")
    expect(page.locator("#p-title")).to_contain_text("8 of 10 votes this round", timeout=30_000)
    expect(page.locator("#results")).to_be_visible(timeout=30_000)
    expect(page.locator("#charts-params svg")).to_have_count(7)
    time.sleep(0.5)  # the charts' last layout
    dashboard = out / "dashboard.png"
    page.screenshot(path=str(dashboard))
    ctx.close()

    ctx = browser.new_context(viewport={"width": 1400, "height": 860})
    page = ctx.new_page()
    page.goto(people[0]["url"])
    page.click("#start")
    viewer = page.frame_locator("#viewer")
    expect(viewer.get_by_text("Pair 1 of 2 this round")).to_be_visible(timeout=60_000)
    expect(viewer.get_by_text("Average speed")).to_be_visible()
    # viser warns that WebGL runs in software (headless Chromium has no GPU): not for the picture
    close = viewer.locator("[class*=Notification-closeButton]")
    if close.count():
        close.first.click()
    viewer.get_by_role("button", name="Play").click()
    time.sleep(4)  # the robots a few metres into their runs
    participant = out / "participant.png"
    page.screenshot(path=str(participant))
    ctx.close()

    _assert_not_trivial(dashboard)
    _assert_not_trivial(participant)
