"""A study's public recruitment link (issue 31) in a real Chromium against the real server: each
external participant id (``?pid=``) lands on its own slot's participant page, the same one when
it comes back; a full study, an unknown link and a bad pid get a readable page (not JSON, not a
500, never echoing the pid); a participant who has answered their last (validation) pairs sees,
inside the viewer, the completion code and the link back to the recruitment site while another
participant is still voting. No pid reaches the page or the server's log."""
from __future__ import annotations

import time
from urllib.parse import quote

import httpx
import pytest

from tests.e2e.conftest import E2E_OPTIMIZER, admin_headers, record_missing_files
from tests.server.conftest import bearer, vote_round, wait_for

pytestmark = pytest.mark.e2e

REDIRECT = "https://app.example.org/submissions/complete?cc=X1"
STUDY = {"name": "Recruited cafe study (e2e)", "participants": ["slot1", "slot2"], "controller": "scripted",
         "agents": 2, "steps": 20, "iterations": 1, "pairs_per_participant": 1, "validation_per_participant": 1,
         "auto_advance": True, "recruitment": True, "completion_redirect": REDIRECT, "optimizer": E2E_OPTIMIZER}
PID_A, PID_B, PID_C = "EXT-A-5f3e2a", "EXT-B-77c1d0", "EXT-C-0b9e44"  # distinctive, to look for in texts


@pytest.fixture(scope="module")
def study(e2e_server):
    r = httpx.post(e2e_server.url + "/api/studies", json=STUDY, headers=admin_headers(), timeout=30)
    assert r.status_code == 201, r.text
    created = r.json()
    assert created["join_url"] and created["settings"]["completion_code"]
    # auto_advance opens round 1 once it is rendered
    wait_for(e2e_server.url, created["id"], lambda s: s["state"] == "collecting", timeout=180)
    return created


def _join_url(study: dict, pid: str) -> str:
    return f"{study['join_url']}?pid={quote(pid)}"


def _token_of(page) -> str:
    path = page.url.split("://", 1)[1].split("/", 1)[1]
    assert path.startswith("p/"), page.url
    return path.removeprefix("p/").split("?")[0].split("#")[0]


def _me(url: str, token: str) -> httpx.Response:
    return httpx.get(url + "/api/me", headers=bearer(token), timeout=30)


def _next(url: str, token: str) -> dict:
    return httpx.get(url + "/api/me/next", headers=bearer(token), timeout=30).json()


def _land(browser, study: dict, pid: str, missing: list):
    """A fresh browser opens the recruitment link of ``pid``: (context, page, token, slot name)."""
    from playwright.sync_api import expect

    ctx = browser.new_context(viewport={"width": 1400, "height": 860})
    record_missing_files(ctx, missing)
    page = ctx.new_page()
    resp = page.goto(_join_url(study, pid))
    assert resp is not None and resp.status == 200, (resp and resp.status)
    expect(page.locator("#intro")).to_be_visible()
    expect(page.get_by_text("Which robots suit a cafe better?")).to_be_visible()
    assert pid not in page.url
    token = _token_of(page)
    me = _me(study["join_url"].split("/join/")[0], token)
    assert me.status_code == 200, me.text
    return ctx, page, token, me.json()["name"]


def _texts(page) -> str:
    """The page's text and, where it has one, its viewer's."""
    text = page.locator("body").inner_text()
    if page.locator("#viewer").count() and page.locator("#viewer").is_visible():
        text += "\n" + page.frame_locator("#viewer").locator("body").inner_text()
    return text


def _refused(page, url: str, status: int) -> str:
    """Opens ``url``, which the server refuses with ``status`` and a page a person can read."""
    from playwright.sync_api import expect

    resp = page.goto(url)
    assert resp is not None and resp.status == status, (url, resp and resp.status)
    assert "html" in resp.headers.get("content-type", ""), resp.headers.get("content-type")
    assert resp.headers.get("referrer-policy") == "no-referrer"
    heading = page.get_by_role("heading", level=1)
    expect(heading).to_be_visible()
    text = page.locator("body").inner_text()
    assert '"detail"' not in text and "Internal Server Error" not in text, text
    return heading.inner_text() + "\n" + text


def test_recruitment_link_slots_full_study_and_completion_code(browser, e2e_server, study, artifacts):
    from playwright.sync_api import expect

    url, sid = e2e_server.url, study["id"]
    code = study["settings"]["completion_code"]
    missing: list[str] = []  # files the pages and their viewers failed to load

    # 1. EXT-A's link lands on a slot's participant page, the intro shown.
    ctx_a1, page_a1, tok_a1, name_a = _land(browser, study, PID_A, missing)
    assert name_a in STUDY["participants"]
    # 2. Back again (a reload of the link, then a fresh browser): the same slot.
    page_a1.goto(_join_url(study, PID_A))
    tok_a2 = _token_of(page_a1)
    assert _me(url, tok_a2).json()["name"] == name_a
    ctx_a1.close()
    ctx_a, page_a, tok_a, again = _land(browser, study, PID_A, missing)
    assert again == name_a
    assert _me(url, tok_a1).status_code in (401, 403), "the latest link works, an older one not"
    # EXT-B gets the other slot.
    ctx_b, page_b, tok_b, name_b = _land(browser, study, PID_B, missing)
    assert {name_a, name_b} == set(STUDY["participants"])
    ctx_b.close()
    # EXT-C: every slot taken; a page saying so. Unknown links and bad pids: readable refusals too.
    ctx_c = browser.new_context(viewport={"width": 1200, "height": 800})
    record_missing_files(ctx_c, missing)
    page_c = ctx_c.new_page()
    full = _refused(page_c, _join_url(study, PID_C), 409)
    assert "full" in full.lower() and PID_C not in full, full
    page_c.screenshot(path=str(artifacts / "recruitment-0-full.png"), full_page=True)
    unknown = _refused(page_c, f"{url}/join/not-a-link?pid={PID_C}", 404)
    assert "does not work" in unknown and PID_C not in unknown, unknown
    for bad in (study["join_url"], study["join_url"] + "?pid=", _join_url(study, "two words")):
        refused = _refused(page_c, bad, 422)
        assert "incomplete" in refused and "two words" not in refused, refused
    ctx_c.close()
    assert _me(url, tok_a).json()["name"] == name_a and _me(url, tok_b).json()["name"] == name_b, \
        "the refusals took no slot"

    # 3. Both slots answer round 1 (over the API); it trains; the validation round is started.
    with httpx.Client(base_url=url, timeout=30) as client:
        for tok in (tok_a, tok_b):
            assert len(vote_round(client, tok, lambda pair: "A")) == 1
    wait_for(url, sid, lambda s: s["state"] == "ready", timeout=180)
    # EXT-A opens the viewer while the validation pairs are not there yet ...
    page_a.click("#start")
    viewer = page_a.frame_locator("#viewer")
    expect(viewer.get_by_role("heading", name="Waiting for the next round")).to_be_visible(timeout=60_000)
    r = httpx.post(f"{url}/api/studies/{sid}/validation", headers=admin_headers(), timeout=30)
    assert r.status_code < 300, r.text
    # ... and the page brings the final check round by itself once it is rendered.
    expect(viewer.get_by_text("Final check round")).to_be_visible(timeout=180_000)
    expect(viewer.get_by_text("Pair 1 of 1 this round")).to_be_visible()
    assert _next(url, tok_b)["status"] == "pair"
    viewer.get_by_role("button", name="4×").click()
    viewer.get_by_role("button", name="Play").click()
    vote_a = viewer.get_by_role("button", name="A is better")
    expect(vote_a).to_be_enabled(timeout=60_000)  # played to the end
    vote_a.click()

    # EXT-A is done: the code and the way back, in the viewer, while slot B still has a pair open.
    expect(viewer.get_by_role("heading", name="Done, thank you!")).to_be_visible(timeout=60_000)
    expect(viewer.get_by_text(code)).to_be_visible()
    link = viewer.get_by_role("link", name="Return to the recruitment site")
    expect(link).to_be_visible()
    assert link.get_attribute("href") == REDIRECT
    page_a.wait_for_timeout(500)
    page_a.screenshot(path=str(artifacts / "recruitment-1-done.png"))
    done = _next(url, tok_a)
    assert done["status"] == "done" and done["completion_code"] == code
    assert _next(url, tok_b)["status"] == "pair", "the other slot has not finished"
    assert httpx.get(f"{url}/api/studies/{sid}", headers=admin_headers(), timeout=30).json()["state"] == "validating"

    texts = _texts(page_a)
    assert code in texts
    # The way back opens in the whole tab, not inside the viewer's frame (platforms refuse to be
    # framed: X-Frame-Options). The platform is stood in for, the machine being offline.
    assert link.get_attribute("target") == "_top"
    ctx_a.route(REDIRECT.split("?")[0] + "*", lambda route: route.fulfill(
        status=200, body="<h1>back at the platform</h1>", content_type="text/html",
        headers={"X-Frame-Options": "DENY"}))
    link.click()
    page_a.wait_for_url(REDIRECT, timeout=30_000)
    expect(page_a.get_by_role("heading", name="back at the platform")).to_be_visible()
    ctx_a.close()
    assert [m for m in missing if "/join/" not in m] == []  # the refusals' pages themselves are 4xx
    time.sleep(0.5)  # the access log's last lines written
    log = e2e_server.log()
    for secret in (PID_A, PID_B, PID_C, tok_a, tok_b):
        assert secret not in texts and secret not in log, secret
    assert "/join/***" in log  # the access log is on, the link masked
