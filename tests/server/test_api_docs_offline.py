"""/docs loads nothing from another host (issue 33, item 1): FastAPI's own page takes Swagger UI
from a CDN, a blank page on a lab server without internet. ReDoc (/redoc) is off: its bundle
loads its logo from cdn.redoc.ly. The browser test with the network cut is
tests/e2e/test_api_docs_browser.py."""
from __future__ import annotations

import re

import pytest

from tests.server.inproc import app_client

URL_ATTR = re.compile(r"""(?:src|href)\s*=\s*["']([^"']+)["']|url\(\s*["']?([^"')]+)|(?:url|spec-url)\s*:\s*["']([^"']+)["']""")


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    with app_client(tmp_path_factory.mktemp("docs")) as c:
        yield c


def test_the_api_docs_reference_no_other_host(client):
    r = client.get("/docs")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert not re.search(r"https?://|//[a-z0-9.-]+\.[a-z]{2,}/", r.text, re.I), re.findall(r"\S*https?://\S*", r.text)
    urls = [next(g for g in m.groups() if g) for m in URL_ATTR.finditer(r.text)]
    scripts = [u for u in urls if u.endswith(".js")]
    assert scripts, r.text
    for u in urls:
        assert u.startswith("/"), u
        got = client.get(u)
        assert got.status_code == 200, (u, got.status_code)
        if u.endswith(".js"):
            assert len(got.content) > 100_000, u  # the real bundle, not a stub
    assert re.search(r"""["']/openapi.json["']""", r.text), r.text


def test_swagger_ui_is_one_that_renders_openapi_3_1(client):
    """Swagger UI 4 (as swagger-ui-bundle 1.1.0 ships it) shows 'Unable to render this
    definition' for FastAPI's OpenAPI 3.1."""
    assert client.get("/openapi.json").json()["openapi"].startswith("3.1")
    js = client.get(re.search(r'src="([^"]+swagger-ui-bundle\.js)"', client.get("/docs").text).group(1)).text
    major = re.search(r'PACKAGE_VERSION:"(\d+)\.', js)  # swagger-ui 4.15.5's bundle has one too
    assert major and int(major.group(1)) >= 5, major


def test_redoc_is_off(client):
    assert client.get("/redoc").status_code == 404
