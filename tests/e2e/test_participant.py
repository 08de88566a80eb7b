"""A participant in a real browser: the link, the explanation, the viser viewer, playing a pair,
voting, the next pair, a reload that resumes, the waiting state; a second participant at once."""
from __future__ import annotations

import time

import httpx
import pytest

from tests.e2e.conftest import E2E_OPTIMIZER, admin_headers, record_missing_files
from tests.server.conftest import wait_for

pytestmark = pytest.mark.e2e


def _votes(url: str, sid: int) -> list[dict]:
    return httpx.get(f"{url}/api/studies/{sid}/export", headers=admin_headers(), timeout=30).json()["votes"]


def _next(url: str, token: str) -> dict:
    return httpx.get(url + "/api/me/next", headers={"Authorization": f"Bearer {token}"}, timeout=30).json()


@pytest.fixture(scope="module")
def study(e2e_server):
    body = {"name": "Cafe study (e2e)", "participants": ["p1", "p2"], "steps": 30, "agents": 10, "iterations": 2,
            "pairs_per_participant": 2, "optimizer": E2E_OPTIMIZER}
    created = httpx.post(e2e_server.url + "/api/studies", json=body, headers=admin_headers(), timeout=30).json()
    wait_for(e2e_server.url, created["id"], lambda s: s["prepared"] >= 1)
    httpx.post(f"{e2e_server.url}/api/studies/{created['id']}/iterations", headers=admin_headers()).raise_for_status()
    return created


def test_unknown_link_is_a_friendly_404(e2e_server):
    r = httpx.get(e2e_server.url + "/p/not-a-token")
    assert r.status_code == 404 and "This link does not work" in r.text
    assert r.headers["referrer-policy"] == "no-referrer"


def test_participant_plays_votes_resumes_and_waits(browser, e2e_server, study, artifacts):
    from playwright.sync_api import expect

    url, sid = e2e_server.url, study["id"]
    p1, p2 = study["participants"]
    first_query = _next(url, p1["token"])["query_id"]

    ctx = browser.new_context(viewport={"width": 1400, "height": 860})
    page = ctx.new_page()
    missing = []  # files the pages and their viewer failed to load
    record_missing_files(ctx, missing)
    page.goto(p1["url"])
    expect(page.locator("#intro")).to_be_visible()
    expect(page.get_by_text("Which robots suit a cafe better?")).to_be_visible()
    page.screenshot(path=str(artifacts / "participant-1-intro.png"), full_page=True)
    page.click("#start")

    viewer = page.frame_locator("#viewer")
    expect(viewer.get_by_text("Pair 1 of 2 this round")).to_be_visible(timeout=60_000)
    vote_a = viewer.get_by_role("button", name="A is better")
    vote_b = viewer.get_by_role("button", name="B is better")
    expect(vote_a).to_be_disabled()  # not watched yet
    expect(viewer.get_by_text("Average speed")).to_be_visible()

    # A second participant at the same time gets their own pair.
    ctx2 = browser.new_context(viewport={"width": 1200, "height": 800})
    record_missing_files(ctx2, missing)
    page2 = ctx2.new_page()
    page2.goto(p2["url"])
    page2.click("#start")
    expect(page2.frame_locator("#viewer").get_by_text("Pair 1 of 2 this round")).to_be_visible(timeout=60_000)

    viewer.get_by_role("button", name="4×").click()
    viewer.get_by_role("button", name="Play").click()
    time.sleep(0.6)
    page.screenshot(path=str(artifacts / "participant-2-playing.png"))
    expect(vote_a).to_be_enabled(timeout=30_000)  # played to the end
    page.screenshot(path=str(artifacts / "participant-3-watched.png"))
    vote_a.click()
    # The "Thank you!" screen lasts 1.2 s, which a loaded browser can skip over; the
    # acknowledgement that must be seen is the one that stays on the next pair.
    expect(viewer.get_by_text("Pair 2 of 2 this round")).to_be_visible(timeout=20_000)
    expect(viewer.get_by_text("Your vote on the last pair, A is better, is saved.")).to_be_visible()

    votes = _votes(url, sid)
    assert [(v["participant"], v["query_id"], v["choice"]) for v in votes] == [("p1", first_query, "A")]

    # Watch pair 2 to the end, then reload: the same pair comes back, already watched.
    second_query = _next(url, p1["token"])["query_id"]
    assert second_query != first_query
    viewer.get_by_role("button", name="4×").click()
    viewer.get_by_role("button", name="Play").click()
    expect(vote_b).to_be_enabled(timeout=30_000)
    page.reload()
    viewer = page.frame_locator("#viewer")  # the intro was seen: straight to the viewer
    expect(viewer.get_by_text("Pair 2 of 2 this round")).to_be_visible(timeout=60_000)
    vote_b = viewer.get_by_role("button", name="B is better")
    expect(vote_b).to_be_enabled(timeout=5_000)
    page.screenshot(path=str(artifacts / "participant-4-resumed.png"))
    vote_b.click()
    expect(viewer.get_by_text("Waiting for the next round")).to_be_visible(timeout=20_000)
    expect(viewer.get_by_text("Your vote on the last pair, B is better, is saved.")).to_be_visible()
    page.screenshot(path=str(artifacts / "participant-5-waiting.png"))

    votes = _votes(url, sid)
    assert [(v["participant"], v["query_id"], v["choice"]) for v in votes] == [
        ("p1", first_query, "A"), ("p1", second_query, "B")]
    ctx2.close()
    ctx.close()
    assert missing == []
    assert p1["token"] not in e2e_server.log() and p2["token"] not in e2e_server.log()


def test_participant_of_a_study_not_started_is_told_so(browser, e2e_server, artifacts):
    from playwright.sync_api import expect

    body = {"name": "Not started (e2e)", "participants": ["q1"], "steps": 20, "agents": 2, "iterations": 1,
            "pairs_per_participant": 2, "optimizer": E2E_OPTIMIZER}
    created = httpx.post(e2e_server.url + "/api/studies", json=body, headers=admin_headers(), timeout=30).json()
    ctx = browser.new_context(viewport={"width": 1200, "height": 800})
    page = ctx.new_page()
    page.goto(created["participants"][0]["url"])
    page.click("#start")
    viewer = page.frame_locator("#viewer")
    expect(viewer.get_by_role("heading", name="Not started yet")).to_be_visible(timeout=30_000)
    expect(viewer.get_by_text("This study has not started yet")).to_be_visible()
    page.wait_for_timeout(1500)  # the empty cafe (tests/server/test_viewer_waiting.py) drawn
    page.screenshot(path=str(artifacts / "participant-0-not-started.png"))
    ctx.close()
