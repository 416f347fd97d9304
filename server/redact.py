"""Session tokens kept out of log lines.

Browsers pass the token in the WebSocket URL (`?token=...`), and uvicorn logs every WebSocket
handshake with its query string on `uvicorn.error` at INFO, access log or not ('"WebSocket
/sessions/ID/stream?token=..." [accepted]'); its access log, when on, does the same for REST.
`install()` puts a filter on both loggers that rewrites `token=<anything>` as `token=***`.
"""

from __future__ import annotations

import logging
import re

TOKEN = re.compile(r"(token=)[^&\s\"']*", re.IGNORECASE)
LOGGERS = ("uvicorn.error", "uvicorn.access")


class RedactTokens(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        if "token=" in message.lower():
            record.msg, record.args = TOKEN.sub(r"\1***", message), None
        return True


def install() -> None:
    """Add the filter to uvicorn's loggers, once however many apps are built."""
    for name in LOGGERS:
        logger = logging.getLogger(name)
        if not any(isinstance(f, RedactTokens) for f in logger.filters):
            logger.addFilter(RedactTokens())
