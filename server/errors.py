"""JSON errors: every failure answers {"error": code, "message": text, ...details}.

Status codes (docs/protocol.md section 3): 401 no token, 403 wrong token or API key, 404 unknown
session, guide or clip, 409 a guide, trajectory or label change too late or overlapping (with
the earliest frame that can be honoured) or labels for a model without any, 413 too large, 422
malformed input, 429 at capacity or rate limited (ratelimit.py). `responses` declares them in
the OpenAPI schema, so that the schema names every status a route answers.
"""

from __future__ import annotations

import math
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from tedi_server.schemas import ErrorOut

CODES = {
    400: "bad_request",
    401: "unauthorized",
    403: "forbidden",
    404: "not_found",
    405: "method_not_allowed",
    408: "timeout",
    409: "conflict",
    413: "too_large",
    415: "unsupported_media_type",
    422: "invalid",
    429: "at_capacity",
    500: "internal",
    503: "unavailable",
}


WHEN = {
    401: "no session token, a malformed Authorization header, or no API key where one is needed",
    403: "wrong session token or key",
    408: "the request body did not arrive within TEDI_BODY_TIMEOUT_S",
    404: "unknown session, guide or clip",
    409: "too late or overlapping (earliest_frame says when), no longer cancellable, or labels "
    "for a model trained without any",
    413: "request body over TEDI_MAX_UPLOAD_BYTES, or a clip over its frame limit",
    422: "malformed input: body or parameters, BVH, skeleton, NaN, a refused snapshot",
    429: "at capacity: TEDI_MAX_SESSIONS sessions, TEDI_MAX_GUIDES pending guides, or 32 "
    "planned label changes; or rate_limited: more than TEDI_REST_RATE calls a second with "
    "this session's token",
    503: "the replica is draining, or the session is moving to another replica",
}


def responses(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """The OpenAPI `responses` of a route that may answer these error statuses."""
    return {s: {"model": ErrorOut, "description": WHEN[s]} for s in statuses}


class BodyRefused(StarletteHTTPException):
    """A request body refused while it streams in (limits.py). It is raised from `receive`,
    inside FastAPI's body reading, which re-raises HTTPExceptions and turns others into 400."""

    def __init__(self, status: int, message: str, **details: Any) -> None:
        super().__init__(status, message, headers={"Connection": "close"})
        self.details = details


class ApiError(Exception):
    """An error answer: `error` is the status's code (CODES) unless given."""

    def __init__(self, status: int, message: str, error: str | None = None, **details: Any) -> None:
        super().__init__(message)
        self.status = status
        self.message = message
        self.error = error or CODES.get(status, "error")
        self.details = details

    def body(self) -> dict[str, Any]:
        return {"error": self.error, "message": self.message, **self.details}

    def retry_after(self) -> str | None:
        """The Retry-After header, in whole seconds: from `retry_after_s` where the error
        knows when (a rate limit), else 5 s for a 429 or 503."""
        if "retry_after_s" in self.details:
            return str(max(1, math.ceil(self.details["retry_after_s"])))
        return "5" if self.status in (429, 503) else None


def error_response(status: int, message: str, **details: Any) -> JSONResponse:
    return JSONResponse(ApiError(status, message, **details).body(), status_code=status)


def install(app: FastAPI) -> None:
    @app.exception_handler(ApiError)
    async def _api_error(request: Request, err: ApiError) -> JSONResponse:
        retry = err.retry_after()
        headers = None if retry is None else {"Retry-After": retry}
        return JSONResponse(err.body(), status_code=err.status, headers=headers)

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, err: RequestValidationError) -> JSONResponse:
        problems = [
            {"where": ".".join(str(p) for p in e.get("loc", ())), "problem": e.get("msg", "")}
            for e in err.errors()
        ]
        first = problems[0] if problems else {"where": "", "problem": "invalid request"}
        return error_response(
            422, f"invalid request: {first['where']}: {first['problem']}", problems=problems
        )

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, err: StarletteHTTPException) -> JSONResponse:
        if err.status_code == 400:  # FastAPI could not read the body: not UTF-8, nested too deep
            return error_response(422, f"invalid request: the body is not JSON ({err.detail})")
        details = err.details if isinstance(err, BodyRefused) else {}
        response = error_response(err.status_code, str(err.detail), **details)
        response.headers.update(err.headers or {})
        return response
