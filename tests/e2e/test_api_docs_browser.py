"""/docs (Swagger UI) renders the API's routes with every request to another host cut (issue 33,
item 1): before, it took its script and style from a CDN and was blank offline."""
from __future__ import annotations

from urllib.parse import urlsplit

import pytest

from tests.server.conftest import ServerProcess

pytestmark = pytest.mark.e2e
LOOPBACK = {"127.0.0.1", "localhost", "::1"}


@pytest.fixture(scope="module")
def docs_server(tmp_path_factory):
    srv = ServerProcess(tmp_path_factory.mktemp("docs"), {"PREFNAV_RUN_WORKER": "false",
                                                          "PREFNAV_VISER_ENABLED": "false"}).start()
    yield srv
    srv.stop()


def _offline_page(browser, cut: list[str], failed: list[str]):
    ctx = browser.new_context()

    def route(r):
        if urlsplit(r.request.url).hostname in LOOPBACK:
            r.continue_()
        else:
            cut.append(r.request.url)
            r.abort()

    ctx.route("**/*", route)
    ctx.on("requestfailed", lambda req: failed.append(req.url))
    ctx.on("response", lambda resp: failed.append(f"{resp.status} {resp.url}") if resp.status >= 400 else None)
    return ctx, ctx.new_page()


def test_swagger_ui_renders_the_routes_offline(browser, docs_server, artifacts):
    from playwright.sync_api import expect

    cut, failed = [], []
    ctx, page = _offline_page(browser, cut, failed)
    try:
        page.goto(docs_server.url + "/docs")
        expect(page.locator(".opblock-summary-path", has_text="/api/me/votes").first).to_be_visible(timeout=20_000)
        expect(page.locator(".opblock-summary-path", has_text="/api/studies").first).to_be_visible()
        page.screenshot(path=str(artifacts / "api-docs-offline.png"))
    finally:
        ctx.close()
    assert cut == [] and failed == [], (cut, failed)
