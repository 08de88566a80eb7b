"""The experimenter in a real browser: log in, create a study, start an iteration, watch bots'
votes arrive, see the trained results, and replay a pair in the viewer."""
from __future__ import annotations

import json
import shutil

import pytest

from prefnav_cli.bots_cmds import run_bots
from tests.e2e.conftest import ADMIN, E2E_OPTIMIZER, ViewerServer, admin_headers, record_missing_files
from tests.server.conftest import create_study, wait_for

pytestmark = pytest.mark.e2e


def test_dashboard_creates_starts_and_shows_progress(browser, e2e_server, artifacts):
    from playwright.sync_api import expect

    url = e2e_server.url
    ctx = browser.new_context(viewport={"width": 1440, "height": 1000})
    page = ctx.new_page()
    missing = []  # files the pages failed to load (the API's 401/403 below are part of the test)
    record_missing_files(ctx, missing)
    page.goto(url + "/dashboard")
    page.fill("#token", "wrong-token")
    page.click("#login-form button")
    expect(page.locator("#login-error")).to_contain_text("not accepted")
    page.fill("#token", ADMIN)
    page.click("#login-form button")
    expect(page.locator("#no-studies")).to_be_visible()

    form = page.locator("#create-form")
    form.locator("[name=name]").fill("Cafe pilot")
    form.locator("[name=participants]").fill("alice, bob")
    form.locator("[name=iterations]").fill("2")
    form.locator("[name=pairs_per_participant]").fill("1")
    form.locator("[name=validation_per_participant]").fill("1")
    form.locator("[name=steps]").fill("20")
    form.locator("[name=agents]").fill("3")
    form.locator("[name=controller]").select_option("scripted")
    page.locator("#create-form details summary").click()
    form.locator("[name=n_update]").fill("150")
    form.locator("[name=n_sample]").fill("200")
    form.locator("[name=n_forward]").fill("10")
    form.locator("button[type=submit]").click()

    expect(page.locator("#s-name")).to_contain_text("Cafe pilot")
    expect(page.locator("#links-notice")).to_be_visible()
    expect(page.locator("#participants button", has_text="Copy")).to_have_count(2)
    # Issue 31: the reliability table, a row per participant, and the agreement's statistic.
    expect(page.locator("#reliability tr")).to_have_count(2)
    expect(page.locator("#rel-alpha")).to_contain_text("Krippendorff's alpha (nominal)")
    expect(page.locator("#rel-design")).to_contain_text('"About equal" off; repeats 0%')
    start = page.locator("#btn-iteration")
    expect(start).to_have_text("Start iteration 1", timeout=60_000)
    expect(start).to_be_enabled()
    # The net has seen no vote yet: its mu and sigma are prior draws, so no results are shown.
    expect(page.locator("#results-empty")).to_be_visible()
    expect(page.locator("#results")).to_be_hidden()
    page.screenshot(path=str(artifacts / "dashboard-1-created.png"), full_page=True)
    start.click()
    expect(page.locator("#s-state")).to_have_text("collecting votes")

    links = json.loads(page.evaluate("() => localStorage.getItem('prefnav.links.1')"))
    tokens = [p["token"] for p in links["participants"]]
    assert len(tokens) == 2
    # One bot votes: the dashboard shows one of two votes in.
    run_bots(url, tokens[:1], "cafe", study=1, until="round", echo=lambda s: None)
    expect(page.locator("#p-title")).to_contain_text("1 of 2 votes this round", timeout=10_000)
    page.screenshot(path=str(artifacts / "dashboard-2-progress.png"), full_page=True)

    run_bots(url, tokens[1:], "cafe", study=1, until="round", echo=lambda s: None)
    wait_for(url, 1, lambda s: s["state"] == "ready")
    expect(page.locator("#btn-iteration")).to_have_text("Start iteration 2", timeout=20_000)
    expect(page.locator("#results")).to_be_visible(timeout=20_000)
    expect(page.locator("#w-best")).to_contain_text("w_maxV")
    expect(page.locator("#w-best-when")).to_have_text("so far, after iteration 1; final after iteration 2")
    expect(page.locator("#charts-params svg")).to_have_count(7)
    expect(page.locator("#s-job")).to_contain_text("Done")
    page.screenshot(path=str(artifacts / "dashboard-3-trained.png"), full_page=True)

    # Replay a pair of iteration 1 in the viewer (admin token from this browser's storage).
    with ctx.expect_page() as new:
        page.locator("#queries a", has_text="Replay pair").first.click()
    replay = new.value
    viewer = replay.frame_locator("#viewer")
    expect(viewer.get_by_text("Trajectories A = #")).to_be_visible(timeout=60_000)
    expect(viewer.get_by_text("maxV").first).to_be_visible()
    replay.screenshot(path=str(artifacts / "dashboard-4-replay.png"))
    ctx.close()
    assert missing == []
    assert ADMIN not in e2e_server.log()
    for t in tokens:
        assert t not in e2e_server.log()


def test_a_failed_job_is_retried_from_the_dashboard(browser, tmp_path, artifacts):
    """The server points at a policy checkpoint that is not there: the first job fails, the
    dashboard says so and offers a retry; once the file is in place, the retry renders the round."""
    from playwright.sync_api import expect

    from policies import DEFAULT_CHECKPOINT

    if not DEFAULT_CHECKPOINT.is_file():
        pytest.skip("the shipped policy checkpoint is missing")
    checkpoint = tmp_path / "copied-later.pt"
    srv = ViewerServer(tmp_path, {"PREFNAV_CONTROLLER": "policy", "PREFNAV_POLICY": str(checkpoint),
                                  "PREFNAV_JOB_ATTEMPTS": "1"}).start()
    try:
        sid = create_study(srv.url, ["ann"], iterations=1, optimizer=E2E_OPTIMIZER)["id"]
        wait_for(srv.url, sid, lambda s: s["job"]["status"] == "failed")
        ctx = browser.new_context(viewport={"width": 1440, "height": 900})
        page = ctx.new_page()
        page.goto(f"{srv.url}/dashboard?study={sid}")
        page.fill("#token", ADMIN)
        page.click("#login-form button")
        retry = page.locator("#btn-retry")
        expect(retry).to_be_visible(timeout=20_000)
        expect(page.locator("#s-state")).to_have_text("job failed")
        expect(page.locator("#s-job")).to_contain_text("Failed: rendering the pairs of iteration 1")
        expect(page.locator("#s-job")).to_contain_text(f"after 1 attempt: PolicyLoadError: no policy checkpoint at {checkpoint}.")
        expect(page.locator("#s-job-trace")).to_be_visible()  # the frames, folded away
        expect(page.locator("#btn-iteration")).to_be_disabled()
        expect(page.locator("#btn-iteration")).to_have_text("Iteration 1 not rendered")
        page.screenshot(path=str(artifacts / "dashboard-5-job-failed.png"), full_page=True)

        shutil.copyfile(DEFAULT_CHECKPOINT, checkpoint)
        retry.click()
        expect(retry).to_be_hidden(timeout=60_000)
        start = page.locator("#btn-iteration")
        expect(start).to_have_text("Start iteration 1", timeout=60_000)
        expect(start).to_be_enabled(timeout=60_000)
        expect(page.locator("#s-job")).to_contain_text("Done")
        expect(page.locator("#s-job-trace")).to_be_hidden()
        ctx.close()
    finally:
        srv.stop()


def test_a_study_without_validation_and_a_link_to_no_study(browser, tmp_path):
    """A finished study with validation 0 lists its iterations, not a validation round it never
    had (before: the dashboard asked for it, got a 404 and showed "Not rendered yet."); a link
    to an unknown study says so instead of showing an empty study with live buttons."""
    from playwright.sync_api import expect

    srv = ViewerServer(tmp_path).start()
    try:
        made = create_study(srv.url, ["ann", "ben"], iterations=1, pairs_per_participant=1,
                            validation_per_participant=0, auto_advance=True, optimizer=E2E_OPTIMIZER)
        sid = made["id"]
        run_bots(srv.url, [p["token"] for p in made["participants"]], "cafe", study=sid, echo=lambda s: None)
        wait_for(srv.url, sid, lambda s: s["state"] == "done")
        ctx = browser.new_context(viewport={"width": 1440, "height": 900})
        page = ctx.new_page()
        api_errors = []
        ctx.on("response", lambda r: api_errors.append(f"{r.status} {r.url}") if r.status >= 400 else None)
        page.goto(f"{srv.url}/dashboard?study={sid + 998}")
        page.fill("#token", ADMIN)
        page.click("#login-form button")
        expect(page.locator("#empty")).to_have_text(f"There is no study #{sid + 998}. Select a study on the left, or create one.")
        expect(page.locator("#study")).to_be_hidden()
        assert "study=" not in page.url

        page.goto(f"{srv.url}/dashboard?study={sid}")  # logged in: the token is in this browser
        expect(page.locator("#s-state")).to_have_text("done", timeout=20_000)
        expect(page.locator("#s-round")).to_have_text("1 iteration")
        expect(page.locator("#q-iter option")).to_have_text(["iteration 1"])
        expect(page.locator("#queries tr")).to_have_count(2)
        expect(page.locator("#q-empty")).to_contain_text("2 of 2 pairs answered")
        expect(page.locator("#chart-validation")).to_have_text(
            "This study has no validation (validation judgements per participant: 0).")
        expect(page.locator("#w-best-when")).to_have_text("")  # final: the study's own w_best
        mu = page.locator("#cand-head th", has_text="μ ± σ")
        assert mu.evaluate("e => getComputedStyle(e).textTransform") == "none"  # not "Μ ± Σ"
        ctx.close()
        assert api_errors == []
    finally:
        srv.stop()


def test_the_last_step_offers_the_validation(browser, tmp_path, artifacts):
    """Issue 33: once the iterations are done, "Start validation" is the blue button (it was the
    white one beside a blue, disabled "All iterations done"); the status line names no next pairs
    that will never come; the candidates heading counts the rows the table shows; w_accW reads as
    the other rates do; the job's status icon is the page's own, not an emoji glyph."""
    import re

    from playwright.sync_api import expect

    srv = ViewerServer(tmp_path, {"PREFNAV_CONTROLLER": "scripted"}).start()
    try:
        made = create_study(srv.url, ["ann", "ben"], iterations=1, pairs_per_participant=8,
                            validation_per_participant=1, auto_advance=True, optimizer=E2E_OPTIMIZER)
        sid = made["id"]
        tokens = [p["token"] for p in made["participants"]]
        wait_for(srv.url, sid, lambda s: s["state"] == "collecting")  # the round opens by itself
        run_bots(srv.url, tokens, "cafe", study=sid, until="round", echo=lambda s: None)
        wait_for(srv.url, sid, lambda s: s["next_action"] == "start_validation")
        ctx = browser.new_context(viewport={"width": 1440, "height": 1000})
        page = ctx.new_page()
        page.goto(f"{srv.url}/dashboard?study={sid}")
        page.fill("#token", ADMIN)
        page.click("#login-form button")
        bi, bv = page.locator("#btn-iteration"), page.locator("#btn-validation")
        expect(bv).to_have_text("Start validation", timeout=20_000)
        expect(bv).to_be_enabled()
        expect(bv).to_have_class(re.compile(r"\bprimary\b"))
        expect(bi).to_have_text("All iterations done")
        expect(bi).to_be_disabled()
        expect(bi).not_to_have_class(re.compile(r"\bprimary\b"))

        job = page.locator("#s-job")
        expect(job).to_have_text("Done: training the utility net on iteration 1's votes.")
        expect(job.locator(".icon.icon-done")).to_have_count(1)

        expect(page.locator("#results")).to_be_visible(timeout=20_000)
        count = page.locator("#cand-count").inner_text()
        rows = page.locator("#cand-body tr")
        n_rows = rows.count()
        total = int(re.search(r"(\d+), highest", count).group(1))
        assert total > 10, count  # enough candidates that the table cannot show them all at once
        assert count == f"(top {n_rows} of {total}, highest μ first)", (count, n_rows)
        box = page.locator("#cand-body").locator("xpath=ancestor::div[contains(@class,'scroll')]")
        assert box.evaluate("e => e.scrollHeight <= e.clientHeight + 1"), "the heading's rows do not all show"
        page.locator("#cand-all").click()
        expect(page.locator("#cand-count")).to_have_text(f"({total}, highest μ first)")
        expect(rows).to_have_count(total)

        acc_w = page.locator("#w-best dt", has_text="w_accW").locator("xpath=following-sibling::dd[1]")
        expect(acc_w).to_have_text(re.compile(r"^\d+\.\d\d rad/s²$"))
        page.screenshot(path=str(artifacts / "dashboard-6-validation-next.png"), full_page=True)

        bv.click()
        expect(bv).to_have_text(re.compile("Validation (is rendering…|running)"), timeout=20_000)
        expect(bv).not_to_have_class(re.compile(r"\bprimary\b"))
        ctx.close()
    finally:
        srv.stop()


def test_the_dashboard_draws_no_emoji():
    """Its text glyphs render in any font: no emoji or pictographs in the page or its script."""
    import re
    from pathlib import Path

    front = Path(__file__).resolve().parents[2] / "frontend"
    pictographs = re.compile("[\u2300-\u23ff\u2600-\u27bf\U0001f000-\U0001faff]")
    for f in (front / "dashboard.html", front / "static" / "dashboard.js"):
        found = pictographs.findall(f.read_text())
        assert not found, f"{f.name}: {found}"


def _vote_round(url: str, token: str, pick) -> int:
    """Answers every pair of the round over HTTP as a participant whose choice is ``pick(pair)``."""
    import httpx

    auth = {"Authorization": f"Bearer {token}"}
    n = 0
    while (nxt := httpx.get(url + "/api/me/next", headers=auth, timeout=30).json())["status"] == "pair":
        r = httpx.post(url + "/api/me/votes", headers=auth, timeout=30, json={
            "query_id": nxt["query_id"], "choice": pick(nxt), "request_id": f"v{nxt['query_id']}"})
        assert r.status_code == 200, r.text
        n += 1
    return n


def test_a_flagged_participant_is_excluded_and_included_from_the_dashboard(browser, tmp_path, artifacts):
    """Issue 31: the reliability table marks the participant who failed attention checks; its
    Exclude button (with the reason typed beside it) leaves them out of the next training, the
    row and the exclusion log say so, and Include takes them back. A change that would leave
    nobody included is refused with the server's reason."""
    import re

    import httpx
    from playwright.sync_api import expect

    from tests.server.test_attention import watcher

    srv = ViewerServer(tmp_path).start()
    try:
        made = create_study(srv.url, ["ann", "bob"], iterations=1, pairs_per_participant=2,
                            validation_per_participant=1, attention_rate=0.5, attention_fail_share=0.0,
                            controller="scripted", watch_to_vote=False, auto_advance=True,
                            optimizer=E2E_OPTIMIZER)
        sid = made["id"]
        ann, bob = (p["token"] for p in made["participants"])
        wait_for(srv.url, sid, lambda s: s["state"] == "collecting")
        assert _vote_round(srv.url, ann, watcher) == 4  # 2 pairs + 2 checks, answered as one who watches
        # bob picks the side that stops moving: every check failed
        assert _vote_round(srv.url, bob, lambda n: "B" if watcher(n) == "A" else "A") == 4
        wait_for(srv.url, sid, lambda s: s["state"] != "collecting" and s["job"]["status"] == "done")

        ctx = browser.new_context(viewport={"width": 1440, "height": 1000})
        page = ctx.new_page()
        page.goto(f"{srv.url}/dashboard?study={sid}")
        page.fill("#token", ADMIN)
        page.click("#login-form button")
        rows = page.locator("#reliability tr")
        expect(rows).to_have_count(2, timeout=20_000)
        row_ann, row_bob = rows.filter(has_text="ann"), rows.filter(has_text="bob")
        expect(row_bob.locator(".attention")).to_contain_text("0 of 2 passed")
        expect(row_bob.locator("strong.flagged")).to_be_visible()
        expect(row_bob).to_have_class(re.compile(r"\bflagged-row\b"))
        expect(row_ann.locator(".attention")).to_have_text("2 of 2 passed")
        expect(row_ann).not_to_have_class(re.compile(r"\bflagged-row\b"))
        expect(page.locator("#excl-empty")).to_contain_text("No exclusions yet")
        page.screenshot(path=str(artifacts / "dashboard-7-flagged.png"), full_page=True)

        page.fill("#excl-reason", "failed both attention checks")
        row_bob.get_by_role("button", name="Exclude").click()
        expect(row_bob.locator(".training")).to_contain_text("excluded from training")
        expect(row_bob.get_by_role("button", name="Include")).to_be_visible()
        expect(row_bob).to_have_class(re.compile(r"\bexcluded-row\b"))
        log = page.locator("#excl-log tr")
        expect(log).to_have_count(1)
        expect(log.first).to_contain_text("bob")
        expect(log.first).to_contain_text("excluded")
        expect(log.first).to_contain_text("failed both attention checks")
        expect(page.locator("#excl-empty")).to_have_text("Excluded now: bob.")
        expect(page.locator("#excl-reason")).to_have_value("")
        got = httpx.get(f"{srv.url}/api/studies/{sid}/exclusions", headers=admin_headers(), timeout=30).json()
        assert got["excluded"] == ["bob"] and got["log"][0]["reason"] == "failed both attention checks"
        page.screenshot(path=str(artifacts / "dashboard-8-excluded.png"), full_page=True)

        # The validation, with bob excluded: the figure over ann's judgements is shown beside all.
        httpx.post(f"{srv.url}/api/studies/{sid}/validation", headers=admin_headers(), timeout=30).raise_for_status()
        wait_for(srv.url, sid, lambda s: s["state"] == "validating" and s["job"]["status"] == "done")
        assert _vote_round(srv.url, ann, lambda n: "A") == 1 and _vote_round(srv.url, bob, lambda n: "B") == 1
        wait_for(srv.url, sid, lambda s: s["state"] == "done")
        page.reload()
        expect(page.locator("#validation-included")).to_contain_text(
            re.compile(r"^Without bob \(excluded\): w_best preferred in [01] of 1 "), timeout=30_000)

        row_ann.get_by_role("button", name="Exclude").click()  # nobody would be left to train on
        expect(page.locator("#excl-error")).to_contain_text("ann: excluding this participant would leave no votes")
        expect(row_ann.locator(".training")).to_contain_text("included")
        expect(log).to_have_count(1)

        row_bob.get_by_role("button", name="Include").click()
        expect(log).to_have_count(2)
        expect(log.nth(1)).to_contain_text("included again")
        expect(row_bob.get_by_role("button", name="Exclude")).to_be_visible()
        expect(page.locator("#excl-empty")).to_have_text("Nobody is excluded now.")
        ctx.close()
        assert made["participants"][1]["token"] not in srv.log()
    finally:
        srv.stop()
