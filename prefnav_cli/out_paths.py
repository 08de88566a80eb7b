"""Checks of ``--out`` paths, run while the options are parsed: a command that would fail to
write its results learns it before it trains, scores or renders anything."""
from __future__ import annotations

from pathlib import Path
from typing import Callable, Optional

import typer

#: What matplotlib writes without extra packages.
IMAGE_SUFFIXES = (".png", ".pdf", ".svg", ".jpg", ".jpeg")


def _nearest_existing(path: Path) -> Path | None:
    for p in (path, *path.parents):
        if p.exists():
            return p
    return None


def _creatable(path: Path, target: Path | None = None) -> None:
    """``path`` (a directory to be) can be made: what exists of it is directories. ``target``:
    the file to be written in it, for the message."""
    found = _nearest_existing(path)
    if found is not None and not found.is_dir():
        if target is not None:
            raise typer.BadParameter(f"{target} cannot be written: {found} is a file")
        raise typer.BadParameter(f"{path} is a file" if found == path else f"{path} cannot be made: {found} is a file")


def out_dir(path: Optional[Path]) -> Optional[Path]:
    """Typer callback for an output directory (made if missing)."""
    if path is not None:
        _creatable(path)
    return path


def out_file(suffixes: tuple[str, ...] | None = None) -> Callable[[Optional[Path]], Optional[Path]]:
    """Typer callback for an output file: not a directory, in a directory that can be made, with
    one of ``suffixes`` if given."""
    def check(path: Optional[Path]) -> Optional[Path]:
        if path is None:
            return path
        if path.is_dir():
            raise typer.BadParameter(f"{path} is a directory; give a file name")
        _creatable(path.parent, path)
        if suffixes and path.suffix.lower() not in suffixes:
            raise typer.BadParameter(f"{path}: the file name must end in {', '.join(suffixes)}")
        return path
    return check
