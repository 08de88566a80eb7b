"""Every refusal the application answers, in one shape (:class:`server.schemas.ErrorOut`):
``{"detail": "<what is wrong, naming the field, id or state>", ...}``, with ``errors`` (each
refused field: ``loc``, ``msg``, ``type``, ``input``) on a 422 and the current state on a 409.

The handlers cover the domain errors of the service layer (:mod:`server.errors`), FastAPI's
request validation, and Starlette's own answers (401 and 403 of the token checks, 404 of an
unknown path, 405 of a method a path does not have, 413 of the body limit). The middleware and
the HTTP protocol (:mod:`server.limits`) write the same shape themselves."""
from __future__ import annotations

import json
import math

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import compile_path

from server.errors import InvalidInput, ServiceError

#: The longest input a 422 answer repeats back (a 5,000-character name was echoed whole).
MAX_ECHOED_INPUT = 200


def json_safe(value):
    """``value`` with what JSON cannot carry made printable: a body may hold NaN, Infinity (or
    1e400, read as infinity) and lone surrogates ("\\ud800"), which Python's JSON reader accepts
    but the answer that echoes them cannot encode (a 500 instead of the 422)."""
    if isinstance(value, float) and not math.isfinite(value):
        return "NaN" if value != value else ("Infinity" if value > 0 else "-Infinity")
    if isinstance(value, str):
        # Only a string with a surrogate changes: UTF-8 refuses it, and the escape shows which.
        try:
            value.encode("utf-8")
        except UnicodeEncodeError:
            return value.encode("utf-8", "backslashreplace").decode("utf-8")
        return value
    if isinstance(value, dict):
        return {json_safe(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def readable_errors(errors) -> list:
    """FastAPI's list of validation errors, for people: pydantic's "Value error, " prefix on our
    own validators' messages is dropped and a long input is cut (``loc``, ``type`` stay as they
    are): a string to its first characters, anything else (a whole body, a list) to a note of its
    size."""
    out = []
    for e in json_safe(jsonable_encoder(errors)):
        e = dict(e)
        e["msg"] = e.get("msg", "").removeprefix("Value error, ")
        value = e.get("input")
        if isinstance(value, str):
            if len(value) > MAX_ECHOED_INPUT:
                e["input"] = value[:MAX_ECHOED_INPUT] + f"... ({len(value)} characters)"
        elif value is not None and len(size := json.dumps(value)) > MAX_ECHOED_INPUT:
            e["input"] = f"({type(value).__name__} of {len(size)} characters as JSON, not repeated)"
        out.append(e)
    return out


def _field(loc: list) -> str:
    """``participants[0]``, ``optimizer.n_top``, ``format``: where, without "body", "query" or "path"."""
    out = ""
    for part in loc[1:]:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or (str(loc[0]) if loc else "request")


def summary(errors: list) -> str:
    """The ``detail`` of a 422: each error as ``field: message``, as the dashboard showed them."""
    parts = []
    for e in errors:
        loc, msg = list(e.get("loc", [])), e.get("msg", "")
        if e.get("type") == "json_invalid":  # loc is ["body", the character it stopped at]
            why = (e.get("ctx") or {}).get("error")
            at = f", at character {loc[1]}" if len(loc) > 1 else ""
            parts.append(f"body: {msg}" + (f" ({why}{at})" if why else ""))
        else:
            parts.append(f"{_field(loc)}: {msg}")
    return "; ".join(parts) or "invalid request"


def _where(request: Request, field: str) -> str:
    if field in request.path_params:
        return "path"
    return "query" if field in request.query_params else "body"


def allowed_methods(request: Request, named: str) -> str:
    """The ``Allow`` of a 405: every method the OpenAPI gives this path, with those Starlette
    ``named`` (only the first route's: ``POST`` for ``OPTIONS /api/studies``, which has ``GET`` too)."""
    methods = {m.strip() for m in named.split(",") if m.strip()}
    path = request.url.path
    for template, operations in request.app.openapi().get("paths", {}).items():
        if compile_path(template)[0].match(path):
            methods |= {m.upper() for m in operations}
    if "GET" in methods:
        methods.add("HEAD")
    return ", ".join(sorted(methods))


def error_body(detail: str, **extra) -> dict:
    """The JSON of a refusal (:class:`server.schemas.ErrorOut`)."""
    return {"detail": detail, **extra}


def install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(ServiceError)
    async def _service_error(request: Request, exc: ServiceError):
        extra = json_safe(jsonable_encoder(exc.extra))
        if isinstance(exc, InvalidInput) and "errors" not in extra:
            field = extra.get("field")
            loc = [_where(request, field), field] if field else ["body"]
            extra["errors"] = [{"loc": loc, "msg": exc.message, "type": "value_error"}]
        return JSONResponse(error_body(exc.message, **extra), status_code=exc.status_code)

    @app.exception_handler(RequestValidationError)
    async def _invalid_request(request: Request, exc: RequestValidationError):
        errors = readable_errors(exc.errors())
        return JSONResponse(error_body(summary(errors), errors=errors), status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException):
        headers = dict(getattr(exc, "headers", None) or {})
        if exc.status_code in (204, 304) or exc.status_code < 200:
            return Response(status_code=exc.status_code, headers=headers)
        if exc.status_code == 400 and isinstance(exc.__cause__, UnicodeError):
            # FastAPI's 400 for a body that is not UTF-8: an invalid body like any other (422).
            errors = [{"loc": ["body"], "msg": "the body is not JSON text: it is not UTF-8", "type": "json_invalid"}]
            return JSONResponse(error_body(summary(errors), errors=errors), status_code=422)
        if exc.status_code == 405:
            headers["Allow"] = allowed_methods(request, headers.get("Allow", ""))
        detail = exc.detail if isinstance(exc.detail, str) else json.dumps(json_safe(jsonable_encoder(exc.detail)))
        return JSONResponse(error_body(detail), status_code=exc.status_code, headers=headers)
