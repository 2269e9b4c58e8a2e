"""HTTP statuses from the errors' types, in one table; the handlers that answer with a ``detail``.

As the CLI's exit codes (:data:`service.cli.main.EXIT_CODES`), a status is that
of the first class of the error's MRO found in :data:`STATUSES`, so an error
defined anywhere gets its category's status:

===  =========================================================================
400  the body is not JSON, or a header cannot be read
401  no token, or an unknown or revoked one (``WWW-Authenticate: Bearer``)
403  the token's role may not do this
404  no such robot, version or run
409  the registry's state refuses the move (a version already active, a
     rejected one, nothing to roll back to), a forced calibration already
     waits, the robot is held by a run, or a concurrent write won
413  the body is over the limit (``Content-Length`` or the bytes streamed)
422  a value is wrong (the field and the problem are named)
503  the database cannot be reached
===  =========================================================================

Anything else is a bug of ours: 500 with the error's type, logged with its
traceback, never the traceback in the reply.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import IntegrityError, InterfaceError, OperationalError
from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from calibration.errors import InputError, ZerocalError
from service.api.schemas import Problem, ValidationProblem
from service.commands.robot import CalibrationWaiting
from service.store.errors import RobotLockError, StoreError
from service.store.registry import UnknownRobot, UnknownRun, UnknownVersion, VersionMoveRefused

log = logging.getLogger("zerocal.api")

STATUSES: dict[type[ZerocalError], int] = {
    InputError: 422,
    UnknownRobot: 404,
    UnknownVersion: 404,
    UnknownRun: 404,
    VersionMoveRefused: 409,
    CalibrationWaiting: 409,
    RobotLockError: 409,
    StoreError: 503,
}


# The statuses the OpenAPI document gives every read and every write (beside its 2xx).
READ_ERRORS: dict[int | str, dict[str, Any]] = {
    401: {"model": Problem, "description": "no token, or an unknown or revoked one"},
    403: {"model": Problem, "description": "the token's role may not read"},
    404: {"model": Problem, "description": "no such robot, version or run"},
    422: {"model": ValidationProblem, "description": "a parameter is wrong (named)"},
    503: {"model": Problem, "description": "the database cannot be reached"},
}
WRITE_ERRORS: dict[int | str, dict[str, Any]] = {
    **READ_ERRORS,
    400: {"model": ValidationProblem, "description": "the body is not JSON"},
    403: {"model": Problem, "description": "the token's role may not do this"},
    409: {"model": Problem, "description": "the store's state refuses it (named)"},
    413: {"model": Problem, "description": "the body is over the size limit"},
}


def status_of(error: ZerocalError) -> int:
    """Return the HTTP status of ``error``: its most specific category in :data:`STATUSES`."""
    for cls in type(error).__mro__:
        if cls in STATUSES:
            return STATUSES[cls]
    return 500  # a ZerocalError outside every category is a slip of ours


def problem(status: int, detail: str, headers: dict[str, str] | None = None) -> JSONResponse:
    """Return the reply of a refused request: ``{"detail": ...}``."""
    return JSONResponse({"detail": printable(detail)}, status_code=status, headers=headers)


def printable(text: str) -> str:
    """Return ``text`` as UTF-8 can carry it: a lone surrogate a request sent is escaped."""
    return text.encode("utf-8", "backslashreplace").decode("utf-8")


async def _zerocal_error(_request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, ZerocalError)
    status = status_of(exc)
    if status >= 500:
        log.error("request failed", extra={"event": "error", "error": str(exc)})
    return problem(status, str(exc))


async def _http_error(_request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, HTTPException)
    return problem(exc.status_code, str(exc.detail), dict(exc.headers or {}))


def _where(loc: Sequence[Any]) -> str:
    return ".".join(str(part) for part in loc)


async def _invalid(_request: Request, exc: Exception) -> JSONResponse:
    """Answer 422 naming each field's problem (400 when the body is not JSON at all)."""
    assert isinstance(exc, RequestValidationError)
    issues = [
        {
            "loc": [p if isinstance(p, int) else printable(str(p)) for p in e["loc"]],
            "msg": printable(e["msg"]),
            "type": e["type"],
        }
        for e in exc.errors()
    ]
    summary = "; ".join(f"{_where(i['loc'])}: {i['msg']}" for i in issues)
    if any(i["type"] == "json_invalid" for i in issues):
        return JSONResponse(
            {"detail": f"the body is not JSON ({summary})", "errors": issues}, status_code=400
        )
    return JSONResponse({"detail": summary, "errors": issues}, status_code=422)


async def _database_unavailable(_request: Request, exc: Exception) -> JSONResponse:
    first = str(getattr(exc, "orig", exc)).strip().splitlines()
    log.error("database unavailable", extra={"event": "error", "error": first[:1]})
    return problem(503, f"the database is unavailable: {first[0] if first else type(exc).__name__}")


async def _conflict(_request: Request, exc: Exception) -> JSONResponse:
    # Two writers raced for one invariant (one active version per robot, say):
    # the database kept it and refused the second; nothing was written.
    log.warning("concurrent write refused", extra={"event": "conflict"})
    return problem(409, "a concurrent write changed the same record first; nothing was written")


async def _bug(_request: Request, exc: Exception) -> JSONResponse:
    log.exception("internal error", exc_info=exc, extra={"event": "bug"})
    return problem(500, f"internal error ({type(exc).__name__}); see the service log")


def install_handlers(app: FastAPI) -> None:
    """Register the handlers: every refusal a JSON ``{"detail": ...}``."""
    app.add_exception_handler(ZerocalError, _zerocal_error)
    app.add_exception_handler(HTTPException, _http_error)
    app.add_exception_handler(RequestValidationError, _invalid)
    app.add_exception_handler(OperationalError, _database_unavailable)
    app.add_exception_handler(InterfaceError, _database_unavailable)
    app.add_exception_handler(IntegrityError, _conflict)
    app.add_exception_handler(Exception, _bug)


class BodyTooLarge(HTTPException):
    """The request body is over the limit (raised while it is read: FastAPI passes it on)."""

    def __init__(self, limit: int) -> None:
        super().__init__(413, f"the request body is over the limit of {limit} bytes")


class BodyLimit:
    """ASGI middleware: refuse a body over ``max_bytes``, declared or streamed.

    A ``Content-Length`` over the limit is refused before the body is read;
    a body streamed (chunked) past it is refused when its bytes cross the
    limit, before the route sees any of it.
    """

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app, self.max_bytes = app, max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Pass the request on with its body counted; answer 413 or 400 instead if it must."""
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = _content_length(scope)
        if declared == -1:
            await problem(400, "Content-Length is not a whole number of bytes")(
                scope, receive, send
            )
            return
        if declared is not None and declared > self.max_bytes:
            await _too_large(self.max_bytes)(scope, receive, send)
            return
        received = 0

        async def counted() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_bytes:
                    raise BodyTooLarge(self.max_bytes)
            return message

        await self.app(scope, counted, send)


def _too_large(limit: int) -> JSONResponse:
    return problem(413, f"the request body is over the limit of {limit} bytes")


def _content_length(scope: Scope) -> int | None:
    """Return the declared length, None if none, -1 if it is not a number."""
    for key, value in scope.get("headers", ()):
        if key == b"content-length":
            text = value.decode("latin-1").strip()
            return int(text) if text.isdigit() else -1
    return None
