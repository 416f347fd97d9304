"""Every failure the client reports, as one family of exceptions.

TediError                     catch it to handle anything this package raises
├── ApiError                  the server answered {"error", "message", ...} (docs/protocol.md 3)
│   ├── Unauthorized   401    no session token, or no X-API-Key where one is required
│   ├── Forbidden      403    wrong session token or API key
│   ├── NotFound       404    unknown session, guide or clip
│   ├── Conflict       409    too late or overlapping: `earliest_frame` is the first seq accepted
│   ├── TooLarge       413    body, primer, guide or trajectory over a server limit
│   ├── Invalid        422    malformed input: `problems` lists schema errors
│   └── AtCapacity     429    too many sessions or guides: `retry_after` seconds
├── ServerUnreachable         no HTTP answer at all (refused, timed out, reset)
└── StreamError               the frame stream cannot go on
    ├── StreamClosed          the server closed it with a code that reconnecting cannot fix
    └── StreamLost            reconnecting failed `max_retries` times in a row
"""

from __future__ import annotations

import json
from typing import Any, ClassVar


class TediError(Exception):
    """Base class of every error raised by tedi_client."""


class ApiError(TediError):
    """An error answer of the REST API: its status, short code, message and extra fields."""

    status_code: ClassVar[int | None] = None  # the status a subclass stands for

    def __init__(self, status: int, error: str, message: str, details: dict[str, Any]) -> None:
        super().__init__(f"{status} {error}: {message}")
        self.status = status
        self.error = error
        self.message = message
        self.details = details


class Unauthorized(ApiError):
    status_code = 401


class Forbidden(ApiError):
    status_code = 403


class NotFound(ApiError):
    status_code = 404


class Conflict(ApiError):
    """409: a guide or trajectory starts too early or overlaps, or a guide can no longer go."""

    status_code = 409

    @property
    def earliest_frame(self) -> int | None:
        """The first seq the server would accept now (None for a refused cancel)."""
        value = self.details.get("earliest_frame")
        return int(value) if value is not None else None


class TooLarge(ApiError):
    status_code = 413


class Invalid(ApiError):
    status_code = 422

    @property
    def problems(self) -> list[dict[str, str]]:
        """Schema errors as [{"where": "body.xz.0.1", "problem": "..."}], if the server gave any."""
        return list(self.details.get("problems", []))


class AtCapacity(ApiError):
    status_code = 429

    def __init__(
        self,
        status: int,
        error: str,
        message: str,
        details: dict[str, Any],
        retry_after: float | None = None,
    ) -> None:
        super().__init__(status, error, message, details)
        self.retry_after = retry_after


_BY_STATUS: dict[int, type[ApiError]] = {
    cls.status_code: cls
    for cls in (Unauthorized, Forbidden, NotFound, Conflict, TooLarge, Invalid, AtCapacity)
    if cls.status_code is not None
}


def api_error(status: int, text: str, retry_after: str | None = None) -> ApiError:
    """The exception for an error response (`text` its body, JSON or not)."""
    try:
        body = json.loads(text)
    except ValueError:
        body = None
    if not isinstance(body, dict):
        body = {"error": "error", "message": text.strip() or f"HTTP {status}"}
    error = str(body.pop("error", "error"))
    message = str(body.pop("message", ""))
    cls = _BY_STATUS.get(status, ApiError)
    if cls is AtCapacity:
        seconds = float(retry_after) if retry_after and retry_after.isdigit() else None
        return AtCapacity(status, error, message, body, retry_after=seconds)
    return cls(status, error, message, body)


class ServerUnreachable(TediError):
    """The request got no HTTP answer: the server is down, unreachable or too slow."""


class StreamError(TediError):
    """The frame stream stopped and cannot be resumed."""


class StreamClosed(StreamError):
    """The server closed the stream with `code` (docs/protocol.md, "Close codes")."""

    def __init__(self, code: int, reason: str) -> None:
        super().__init__(f"the server closed the stream: {code} {reason}".rstrip())
        self.code = code
        self.reason = reason


class StreamLost(StreamError):
    """The connection dropped and `attempts` reconnections in a row failed: `cause` says how
    the last one ended, `code` and `reason` are its close code and reason (None where it could
    not connect at all)."""

    def __init__(
        self,
        attempts: int,
        next_seq: int | None,
        cause: str,
        code: int | None = None,
        reason: str | None = None,
    ) -> None:
        where = f" (next frame {next_seq})" if next_seq is not None else ""
        super().__init__(
            f"the stream was lost{where} and {attempts} reconnection attempts failed: {cause}"
        )
        self.attempts = attempts
        self.next_seq = next_seq
        self.cause = cause
        self.code = code
        self.reason = reason
