"""End-to-end fixtures: a real server process (API + worker + viser viewer) and Debian's Chromium.

The browser is Debian's ``chromium`` package driven by Playwright (never ``playwright install``);
tests that need it are skipped with the reason when ``/usr/bin/chromium`` or Playwright is
missing. Screenshots go to ``test-artifacts/e2e/`` (git-ignored).
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

from tests.server.conftest import ADMIN, ServerProcess, free_port

CHROMIUM = os.environ.get("PREFNAV_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run",
                 "--disable-dev-shm-usage", "--use-gl=swiftshader", "--enable-unsafe-swiftshader"]
ARTIFACTS = Path(__file__).resolve().parents[2] / "test-artifacts" / "e2e"
E2E_OPTIMIZER = {"n_update": 150, "n_sample": 200, "n_forward": 10}


class ViewerServer(ServerProcess):
    """The server with its viser viewer on a free port and the access log on (to check masking)."""

    def __init__(self, data_dir: Path, extra_env: dict | None = None):
        self.viser_port = free_port()
        super().__init__(data_dir, {"PREFNAV_VISER_PORT": str(self.viser_port), **(extra_env or {})})

    log_level = "info"  # the access log on


@pytest.fixture(scope="module")
def e2e_server(tmp_path_factory):
    srv = ViewerServer(tmp_path_factory.mktemp("e2e")).start()
    yield srv
    srv.stop()


def _playwright_or_skip():
    if not Path(CHROMIUM).exists() and shutil.which(CHROMIUM) is None:
        pytest.skip(f"{CHROMIUM} missing: apt-get install -y chromium (Debian's package; never `playwright install`)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("playwright missing: pip install -e '.[test]'")
    return sync_playwright


@pytest.fixture(scope="module")
def browser():
    sync_playwright = _playwright_or_skip()
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture
def artifacts() -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return ARTIFACTS


def admin_headers() -> dict:
    return {"Authorization": f"Bearer {ADMIN}"}


def record_missing_files(ctx, missing: list[str]) -> None:
    """Collects into ``missing`` every file (not an API answer) that a page of ``ctx`` failed to get.
    Headless Chromium asks for no favicon: ``tests/server/test_pages.py`` checks the icons."""
    ctx.on("response", lambda r: missing.append(f"{r.status} {r.url}") if r.status >= 400 and "/api/" not in r.url else None)
