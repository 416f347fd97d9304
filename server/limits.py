"""Request bodies: a size limit enforced while the body streams in (413 before it is all read)
and a deadline for the whole body (408), so that a slow upload holds a connection for a bounded
time. Both answer with the API's JSON error body and close the connection (the rest of the
body is never read)."""

from __future__ import annotations

import asyncio

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from tedi_server.errors import BodyRefused, error_response


class BodyLimit:
    """ASGI middleware: a body over `max_bytes` gets 413, one not in after `timeout_s` 408."""

    def __init__(self, app: ASGIApp, max_bytes: int, timeout_s: float = 30.0) -> None:
        self.app = app
        self.max_bytes = max_bytes
        self.timeout_s = timeout_s

    def too_large(self) -> BodyRefused:
        message = f"request body over the limit of {self.max_bytes} bytes"
        return BodyRefused(413, message, limit_bytes=self.max_bytes)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = dict(scope.get("headers", [])).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.max_bytes:
            await _reject(self.too_large(), send)
            return
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.timeout_s
        seen = 0
        body_done = False
        started = False

        async def counting_receive() -> Message:
            nonlocal seen, body_done
            if body_done:  # later calls wait for a disconnect: no deadline for those
                return await receive()
            try:
                message = await asyncio.wait_for(receive(), max(0.0, deadline - loop.time()))
            except TimeoutError:
                why = f"the request body did not arrive within {self.timeout_s:g} s"
                raise BodyRefused(408, why) from None
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    raise self.too_large()
                body_done = not message.get("more_body", False)
            return message

        async def tracking_send(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, counting_receive, tracking_send)
        except BodyRefused as err:  # raised where no exception handler renders it
            if not started:
                await _reject(err, send)


async def _reject(err: BodyRefused, send: Send) -> None:
    body = bytes(error_response(err.status_code, str(err.detail), **err.details).body)
    await send(
        {
            "type": "http.response.start",
            "status": err.status_code,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
                (b"connection", b"close"),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})
