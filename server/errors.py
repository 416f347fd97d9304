"""JSON errors: every failure answers {"error": code, "message": text, ...details}.

Status codes (DESIGN.md section 6): 401 no token, 403 wrong token or API key, 404 unknown
session, guide or clip, 409 a guide or trajectory too late or overlapping (with the earliest
frame that can be honoured), 413 too large, 422 malformed input, 429 at capacity.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

CODES = {
    400: "bad_request",
    401: "unauthorized",
    403: "forbidden",
    404: "not_found",
    405: "method_not_allowed",
    409: "conflict",
    413: "too_large",
    415: "unsupported_media_type",
    422: "invalid",
    429: "at_capacity",
    500: "internal",
    503: "unavailable",
}


class ApiError(Exception):
    def __init__(self, status: int, message: str, **details: Any) -> None:
        super().__init__(message)
        self.status = status
        self.message = message
        self.details = details

    def body(self) -> dict[str, Any]:
        return {"error": CODES.get(self.status, "error"), "message": self.message, **self.details}


def error_response(status: int, message: str, **details: Any) -> JSONResponse:
    return JSONResponse(ApiError(status, message, **details).body(), status_code=status)


def install(app: FastAPI) -> None:
    @app.exception_handler(ApiError)
    async def _api_error(request: Request, err: ApiError) -> JSONResponse:
        headers = {"Retry-After": "5"} if err.status in (429, 503) else None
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
        return error_response(err.status_code, str(err.detail))
