"""Which browser origins may use the server: CORS for REST, the Origin check of WebSockets.

`TEDI_ORIGINS` is a comma-separated list of origins (`scheme://host[:port]`), with two words:
`localhost` (any port of localhost, 127.0.0.1 and [::1], the default) and `*` (any origin).
A page served by the server itself (the viewer at /viewer/) is same-origin and always allowed:
its Origin names the Host it was loaded from. A client that sends no Origin is not a browser
(a game, the Python client, curl) and is not checked here; its token is what protects it.
Browsers enforce CORS on REST themselves; WebSocket handshakes are not covered by CORS, so the
stream route refuses a foreign Origin itself (HTTP 403).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

LOCALHOST = r"https?://(localhost|127\.0\.0\.1|\[::1\])(:\d{1,5})?"


@dataclass(frozen=True)
class OriginPolicy:
    any: bool
    localhost: bool
    exact: frozenset[str]

    @classmethod
    def parse(cls, setting: str) -> OriginPolicy:
        words = [w.strip().rstrip("/").lower() for w in setting.split(",") if w.strip()]
        return cls("*" in words, "localhost" in words, frozenset(set(words) - {"*", "localhost"}))

    def allows(self, origin: str | None, host: str | None) -> bool:
        """May a request with this Origin header, sent to this Host, go on?"""
        if origin is None or self.any:
            return True
        origin = origin.rstrip("/").lower()
        if host is not None and origin.split("://", 1)[-1] == host.lower():
            return True  # same origin: a page this server served
        if self.localhost and re.fullmatch(LOCALHOST, origin):
            return True
        return origin in self.exact

    def cors(self) -> dict[str, Any]:
        """Keyword arguments of starlette's CORSMiddleware for this policy."""
        if self.any:
            return {"allow_origins": ["*"]}
        regex = "|".join(
            ([LOCALHOST] if self.localhost else []) + [re.escape(o) for o in sorted(self.exact)]
        )
        return {"allow_origin_regex": f"^({regex})$" if regex else None}
