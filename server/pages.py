"""Pages served from ``frontend/``: the participant landing ``/p/<token>``, the experimenter
dashboard ``/dashboard`` and its trajectory replay, and the static files they load.

The pages are static files; the server fills in one JSON object (where the viewer listens)
in place of ``/*PREFNAV_CONFIG*/{}``. Tokens never reach a log: :class:`MaskTokens` rewrites
``/p/<token>`` in uvicorn's access log, and every page is sent with ``Referrer-Policy:
no-referrer`` and ``Cache-Control: no-store``.
"""
from __future__ import annotations

import json
import logging
import re
from functools import lru_cache
from pathlib import Path

from fastapi import APIRouter, FastAPI, Request
from fastapi.responses import FileResponse, HTMLResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles

from server import services as svc
from server.api import SessionDep
from server.errors import Conflict, InvalidInput, NotFound, ServiceError

FRONTEND = Path(__file__).resolve().parent.parent / "frontend"
PLACEHOLDER = "/*PREFNAV_CONFIG*/{}"
HEADERS = {"Cache-Control": "no-store", "Referrer-Policy": "no-referrer", "X-Content-Type-Options": "nosniff",
           "X-Frame-Options": "SAMEORIGIN"}

router = APIRouter(include_in_schema=False)


@lru_cache(maxsize=16)
def _template(name: str) -> str:
    return (FRONTEND / name).read_text(encoding="utf-8")


def viewer_config(request: Request) -> dict:
    """Where browsers find the viewer: its port (the page's host is used) or a public URL."""
    viewer = getattr(request.app.state, "viewer", None)
    settings = request.app.state.settings
    return {"viserPort": None if viewer is None else viewer.port,
            "viserUrl": settings.viser_public_url.rstrip("/") if settings.viser_public_url else None}


def _html(name: str, config: dict) -> str:
    cfg = json.dumps(config).replace("</", "<\\/")
    return _template(name).replace(PLACEHOLDER, cfg)


def _page(name: str, config: dict, status_code: int = 200) -> HTMLResponse:
    return HTMLResponse(_html(name, config), status_code=status_code, headers=HEADERS)


@router.get("/p/{token}")
def participant_page(token: str, request: Request, session: SessionDep) -> HTMLResponse:
    participant = svc.participant_by_token(session, token)
    if participant is None:
        return _page("participant.html", {"valid": False, **viewer_config(request)}, status_code=404)
    study = participant.study
    return _page("participant.html", {"valid": True, "study": study.name,
                                      "iterations": study.settings.get("iterations"),
                                      "pairs": study.settings.get("pairs_per_participant"),
                                      "watchToVote": bool(study.settings.get("watch_to_vote", True)),
                                      **viewer_config(request)})


#: What a person sees when a recruitment link is refused (status, heading, text): the page of a
#: bad participant link with its own words. Never the pid: a refused one is not echoed.
_JOIN_REFUSALS = {
    NotFound.status_code: (
        "This link does not work",
        "This recruitment link is not open. Please go back to the recruitment site and open the study "
        "from there; if it still does not work, contact the study team through that site."),
    Conflict.status_code: (
        "This study is full",
        "Thank you for your interest. Every place in this study is taken, so no one else can take part now; "
        "nothing about you was stored here. Please go back to the recruitment site."),
    InvalidInput.status_code: (
        "This link is incomplete",
        "The link lacks a valid participant id (its <code>pid</code> part). Please go back to the recruitment "
        "site and open the study from there, exactly as it is given."),
}
_INVALID_SECTION = re.compile(r'(<section[^>]*\bid="invalid"[^>]*>).*?(</section>)', re.DOTALL)


def _refusal_page(request: Request, exc: ServiceError) -> HTMLResponse:
    heading, text = _JOIN_REFUSALS.get(exc.status_code, _JOIN_REFUSALS[NotFound.status_code])
    html = _html("participant.html", {"valid": False, **viewer_config(request)})
    html = _INVALID_SECTION.sub(lambda m: f"{m.group(1)}\n    <h1>{heading}</h1>\n    <p>{text}</p>\n  {m.group(2)}",
                                html, count=1)
    return HTMLResponse(html, status_code=exc.status_code, headers=HEADERS)


@router.get("/join/{join_token}", response_model=None)
def join_page(join_token: str, request: Request, session: SessionDep,
              pid: str | None = None) -> RedirectResponse | HTMLResponse:
    """A study's public recruitment link: ``?pid=`` (the recruitment platform's participant id)
    gets its participant slot, the same on a reload, and is sent on to that slot's page. A
    refusal (404 no such link, 409 every slot taken, 422 a bad pid) is a page a person reads,
    with the same status, like the page of a bad ``/p/`` link."""
    try:
        token = svc.join(session, join_token, pid)
    except (NotFound, Conflict, InvalidInput) as exc:
        session.rollback()
        return _refusal_page(request, exc)
    session.commit()
    return RedirectResponse(f"/p/{token}", status_code=303, headers=HEADERS)


@router.get("/dashboard")
def dashboard_page(request: Request) -> HTMLResponse:
    return _page("dashboard.html", viewer_config(request))


@router.get("/dashboard/replay")
def replay_page(request: Request) -> HTMLResponse:
    return _page("replay.html", viewer_config(request))


@router.get("/")
def root() -> RedirectResponse:
    return RedirectResponse("/dashboard")


@router.get("/favicon.ico")
def favicon() -> FileResponse:
    # Pages link the SVG; this is for what asks the conventional path (the API docs, bookmarks).
    return FileResponse(FRONTEND / "static" / "favicon.svg", media_type="image/svg+xml")


def mount_static(app: FastAPI) -> None:
    app.mount("/static", StaticFiles(directory=FRONTEND / "static"), name="static")


# ---------------------------------------------------------------- logs

_TOKEN_IN_PATH = re.compile(r"(/p/)[^/?#\s\"]+")
#: A recruitment link's token and its query (the external participant id) go as a whole.
_JOIN_IN_PATH = re.compile(r"(/join/)[^\s\"]+")


def mask(text: str) -> str:
    return _JOIN_IN_PATH.sub(r"\1***", _TOKEN_IN_PATH.sub(r"\1***", text))


class MaskTokens(logging.Filter):
    """Replaces the token of ``/p/<token>`` in access-log records (uvicorn passes the path in args)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.args, tuple) and record.args:
            record.args = tuple(mask(a) if isinstance(a, str) else a for a in record.args)
        elif isinstance(record.msg, str) and ("/p/" in record.msg or "/join/" in record.msg):
            record.msg = mask(record.msg)
        return True


def install_log_masking() -> None:
    for name in ("uvicorn.access", "uvicorn.error"):
        logger = logging.getLogger(name)
        if not any(isinstance(f, MaskTokens) for f in logger.filters):
            logger.addFilter(MaskTokens())
