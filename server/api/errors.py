"""One error shape for the whole API (DESIGN §5): ``{"detail": "...", "code": "..."}``.

``detail`` is one human sentence naming what was wrong; ``code`` is a stable, machine-readable
snake_case word (``not_found``, ``invalid_body``, ``conflict``, ``unauthorized``, ...). Routes
raise :class:`ApiError` or let a service's refusal through; :func:`install_error_handlers` turns
it, the services' errors (:mod:`server.services.errors`, by :data:`SERVICE_ERRORS`: the ONE
place where a refusal gets its status and code), FastAPI's request validation errors,
Starlette's HTTP errors (404 for an unknown path, 405; FastAPI's 400 for a body it could not decode
becomes 422 ``invalid_body``, as any other body that is not JSON) and — as a last resort — any unexpected
exception (500, ``internal``; logged with its traceback, never shown) into that shape. Extra
keys (e.g. ``results`` of a failed start) may follow the two.
"""

from __future__ import annotations

import logging
from collections.abc import Awaitable, Callable, Mapping, Sequence
from typing import Any, TypeAlias

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

from protocol.errors import one_line
from server.services import errors as se

__all__ = [
    "ERROR_RESPONSES",
    "SERVICE_ERRORS",
    "ApiError",
    "ErrorBody",
    "allowed_methods",
    "from_service_error",
    "install_error_handlers",
    "validation_detail",
]

log = logging.getLogger("skyring.server.api")

_METHODS = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS")
_BODY_PARSE_FAILED = "There was an error parsing the body"
"""FastAPI's 400 detail for a body it could not decode (e.g. not UTF-8); answered 422 ``invalid_body``."""
_CODES = {
    400: "bad_request",
    401: "unauthorized",
    403: "forbidden",
    404: "not_found",
    405: "method_not_allowed",
    409: "conflict",
    413: "too_large",
    415: "unsupported_media_type",
    422: "invalid_body",
    429: "too_many_requests",
    503: "unavailable",
    504: "no_reply",
}


class ErrorBody(BaseModel):
    """The body of every error response."""

    detail: str
    code: str

    model_config = {"json_schema_extra": {"examples": [{"detail": "no mission 'm-1'", "code": "not_found"}]}}


class ApiError(Exception):
    """An error response: HTTP ``status``, a stable ``code``, a one-line ``detail`` and optional ``extra`` keys."""

    def __init__(
        self,
        status: int,
        detail: str,
        code: str | None = None,
        *,
        extra: Mapping[str, Any] | None = None,
        headers: Mapping[str, str] | None = None,
    ) -> None:
        super().__init__(detail)
        self.status = status
        self.detail = detail
        self.code = code or _CODES.get(status, "error")
        self.extra = dict(extra or {})
        self.headers = dict(headers or {})

    def response(self) -> JSONResponse:
        return JSONResponse(
            {"detail": self.detail, "code": self.code, **self.extra}, status_code=self.status, headers=self.headers
        )


Refusal: TypeAlias = se.ServiceError | se.MissionNotFound
"""What a service refuses with: its own errors and the store's ``MissionNotFound``, which it shares."""

SERVICE_ERRORS: dict[type[Refusal], tuple[int, str]] = {
    se.MissionNotFound: (404, "not_found"),
    se.UavNotFound: (404, "not_found"),
    se.TokenNotFound: (404, "not_found"),
    se.PresetNotFound: (404, "not_found"),
    se.InvalidState: (409, "invalid_state"),
    se.JoinRefused: (409, "join_refused"),
    se.StartFailed: (409, "start_failed"),
    se.JoinFailed: (409, "join_failed"),
    se.CommandRefused: (409, "command_refused"),
    se.LastAdminToken: (409, "last_admin"),
    se.CommandNoReply: (504, "no_reply"),
    se.InvalidParameter: (422, "invalid_parameter"),
    se.InvalidValue: (422, "invalid_value"),
    se.Unavailable: (503, "unavailable"),
}
"""HTTP status and ``code`` of each service refusal; the detail is the refusal's message."""


def from_service_error(exc: Refusal) -> ApiError:
    """The API error of a service's refusal (:data:`SERVICE_ERRORS`; the nearest listed base class,
    else a 500 ``internal``). Refusals that carry per-UAV results add them as ``results``."""
    status, code = next((SERVICE_ERRORS[c] for c in type(exc).__mro__ if c in SERVICE_ERRORS), (500, "internal"))
    extra: dict[str, Any] = {}
    if isinstance(exc, se.StartFailed | se.JoinFailed):
        extra["results"] = {u: r.as_detail() for u, r in exc.results.items()}
    return ApiError(status, str(exc), code, extra=extra)


def validation_detail(errors: Sequence[Mapping[str, Any]]) -> str:
    """pydantic/FastAPI errors as one line: ``body.uavs.0.id: String should match ... (+2 more)``."""
    return one_line(errors, empty="invalid request")


ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    status: {"model": ErrorBody, "description": code.replace("_", " ")}
    for status, code in _CODES.items()
    if status in (401, 403, 404, 409, 422)
}
"""``responses=`` for routes: the error statuses they may answer, with the shared body model."""


def allowed_methods(app: FastAPI, scope: Mapping[str, Any]) -> list[str]:
    """Every method the app serves at ``scope``'s path: the ``Allow`` of a 405, complete over all the
    routes of the path (Starlette's names only the first route's). Asks the app's own routes."""
    base = {k: scope[k] for k in ("type", "path", "root_path", "headers", "app") if k in scope}
    return [m for m in _METHODS if any(r.matches({**base, "method": m})[0] is Match.FULL for r in app.router.routes)]


def install_error_handlers(
    app: FastAPI, *, refusal: Callable[[Request], Awaitable[ApiError | None]] | None = None
) -> None:
    """Route every error through the one shape (module docstring).

    ``refusal``, when given, is asked first about a request whose parameters or body did not
    validate: FastAPI parses the body before any dependency runs, so without it a caller with no
    token or too low a role would be told about its body (422) instead of being refused (401/403).
    """

    @app.exception_handler(ApiError)
    async def _api_error(request: Request, exc: ApiError) -> JSONResponse:
        return exc.response()

    @app.exception_handler(se.ServiceError)
    @app.exception_handler(se.MissionNotFound)
    async def _refused(request: Request, exc: Refusal) -> JSONResponse:
        error = from_service_error(exc)
        if error.status >= 500 and error.code == "internal":
            log.error("unmapped service error on %s %s: %r", request.method, request.url.path, exc)
            error = ApiError(500, "internal error (logged on the server)", "internal")
        return error.response()

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
        refused = await refusal(request) if refusal is not None else None
        if refused is not None:
            return refused.response()
        errors = list(exc.errors())
        body_problem = any(tuple(e.get("loc", ()))[:1] == ("body",) for e in errors)
        code = "invalid_body" if body_problem else "invalid_parameter"
        return JSONResponse({"detail": validation_detail(errors), "code": code}, status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
        if exc.status_code == 400 and exc.__cause__ is not None and detail == _BODY_PARSE_FAILED:
            why = "not UTF-8" if isinstance(exc.__cause__, UnicodeDecodeError) else type(exc.__cause__).__name__
            return JSONResponse({"detail": f"body: not valid JSON ({why})", "code": "invalid_body"}, status_code=422)
        if exc.status_code == 404 and detail == "Not Found":
            detail = f"no route {request.url.path}"
        headers = dict(getattr(exc, "headers", None) or {})
        if exc.status_code == 405:
            allow = allowed_methods(request.app, request.scope)
            headers["Allow"] = ", ".join(allow)
            detail = f"method {request.method} not allowed on {request.url.path}; allowed: {headers['Allow']}"
        return JSONResponse(
            {"detail": detail, "code": _CODES.get(exc.status_code, "error")},
            status_code=exc.status_code,
            headers=headers or None,
        )

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return JSONResponse({"detail": "internal error (logged on the server)", "code": "internal"}, status_code=500)
