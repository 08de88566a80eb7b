"""The README and docs/: every relative link resolves (file, and heading for an anchor), the
README stays short, and docs/cli.md is what scripts/cli_reference.py writes from ``--help``."""
from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
FENCE = re.compile(r"^(```|~~~).*?^\1", re.S | re.M)


def _prose(text: str) -> str:
    """The text outside fenced code blocks and inline code (where brackets are not links)."""
    return re.sub(r"`[^`\n]*`", "", FENCE.sub("", text))


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[`*_]|\[([^\]]*)\]\([^)]*\)", lambda m: m.group(1) or "", heading.strip()).lower()
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def anchors(page: Path) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    for line in FENCE.sub("", page.read_text()).splitlines():
        m = re.match(r"^#{1,6}\s+(.+?)\s*#*\s*$", line)
        if not m:
            continue
        s = slug(m.group(1))
        n = seen.get(s, 0)
        seen[s] = n + 1
        out.add(s if n == 0 else f"{s}-{n}")
    return out


def links(page: Path) -> list[str]:
    return [t for t in LINK.findall(_prose(page.read_text()))
            if not re.match(r"^[a-z][a-z0-9+.-]*:", t, re.I)]  # http:, https:, mailto: ...


def test_the_docs_exist():
    names = {p.name for p in PAGES}
    for name in ("study.md", "api.md", "operations.md", "research.md", "results.md", "development.md", "cli.md"):
        assert name in names, f"docs/{name} is missing"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(page: Path):
    broken = []
    for target in links(page):
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists():
            broken.append(f"{target}: no file {dest.relative_to(ROOT) if dest.is_relative_to(ROOT) else dest}")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            broken.append(f"{target}: no heading #{anchor} in {dest.relative_to(ROOT)}")
    assert not broken, "\n".join(broken)


def test_readme_is_short():
    n = len((ROOT / "README.md").read_text().splitlines())
    assert n <= 150, f"README.md has {n} lines; the detail belongs in docs/"


def test_cli_reference_is_up_to_date():
    spec = importlib.util.spec_from_file_location("cli_reference", ROOT / "scripts" / "cli_reference.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert (ROOT / "docs" / "cli.md").read_text() == mod.render(), (
        "docs/cli.md differs from the commands' --help: run .venv/bin/python scripts/cli_reference.py")


def test_link_checker_sees_broken_links(tmp_path):
    """The checker itself: a missing file and a missing heading are both caught."""
    page = tmp_path / "p.md"
    page.write_text("# Title here\n\n[a](missing.md) [b](#title-here) [c](#nope) `[d](in-code.md)`\n"
                    "```\n[e](in-fence.md)\n```\n[f](https://example.org)\n")
    assert links(page) == ["missing.md", "#title-here", "#nope"]
    assert anchors(page) == {"title-here"}
    assert slug("`prefnav sim show` and more: (x)") == "prefnav-sim-show-and-more-x"


def test_the_readmes_deployment_defaults_are_the_servers():
    """Issue 30: the README names what a deployment sets and its defaults; they must be true."""
    import re

    from server.config import Settings

    readme = (ROOT / "README.md").read_text()
    paragraph = readme[readme.index("A deployment sets"):readme.index("All settings: [docs/operations.md]")]
    named = dict(re.findall(r"`PREFNAV_([A-Z_]+)=([^`]+)`", paragraph))
    assert {"MAX_BODY_BYTES", "REQUEST_TIMEOUT_S", "KEEP_ALIVE_S", "MAX_CONNECTIONS"} <= named.keys(), named
    fields = Settings.model_fields
    for name, value in named.items():
        default = fields[name.lower()].default
        assert float(value) == float(default), f"README says PREFNAV_{name}={value}; server/config.py's default is {default}"
