"""Which simulator produced a result: a digest of this package's source.

Results made on one simulator must not be resumed or mixed with another's (the emergency stop
of 2026-12-16 changed every trajectory, yet an oracle folder's ``run.json`` could not tell). A
digest of the files needs no version number to remember to bump; the price is that any edit of
``sim/``, a comment included, counts as another simulator.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent


def source_digest(package: Path = _PACKAGE) -> str:
    """SHA-256 (first 16 hex digits) over the names and bytes of ``package/*.py`` (this
    package by default), sorted by name."""
    h = hashlib.sha256()
    for path in sorted(Path(package).glob("*.py")):
        h.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()[:16]
