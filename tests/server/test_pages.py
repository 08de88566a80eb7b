"""The pages' own files: everything a page links or loads is served, and the conventional
``/favicon.ico`` leads to the icon the pages link."""
from __future__ import annotations

from html.parser import HTMLParser

import httpx


class _Refs(HTMLParser):
    def __init__(self):
        super().__init__()
        self.refs: list[str] = []
        self.icons: list[str] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "link" and a.get("href"):
            self.refs.append(a["href"])
            if "icon" in (a.get("rel") or "").split():
                self.icons.append(a["href"])
        elif tag == "script" and a.get("src"):
            self.refs.append(a["src"])


def test_every_page_links_an_icon_and_only_files_that_exist(server, admin):
    url = server.url
    created = httpx.post(url + "/api/studies", headers=admin, timeout=30,
                         json={"name": "pages", "participants": ["p1"], "steps": 20, "agents": 3}).json()
    pages = {"/dashboard": 200, "/dashboard/replay": 200, "/p/" + created["participants"][0]["token"]: 200,
             "/p/not-a-token": 404}  # an unknown link still gets the page, saying so
    for page, code in pages.items():
        r = httpx.get(url + page)
        assert r.status_code == code and r.headers["content-type"].startswith("text/html"), page
        parser = _Refs()
        parser.feed(r.text)
        assert parser.icons, f"{page} links no icon"
        for ref in parser.refs:
            assert ref.startswith("/"), f"{page} links {ref} relative to its own path"
            assert httpx.get(url + ref).status_code == 200, f"{page} links {ref}, which is not served"

    icon = httpx.get(url + "/favicon.ico")
    assert icon.status_code == 200 and icon.headers["content-type"].startswith("image/svg+xml")
    assert "<svg" in icon.text
