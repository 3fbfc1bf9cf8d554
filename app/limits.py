"""A cap on request bodies, applied before anything reads or parses them.

Every body the dashboard accepts is a small JSON object (the largest, a review annotation with its
2000-character note, is under 10 kB), so one cap serves every route: :data:`MAX_BODY`. A declared
``Content-Length`` over it is refused with 413 before a byte of the body is read; a body without
one (chunked) is counted as it arrives and refused once it passes the cap.
"""

from __future__ import annotations

import json
from typing import Any

MAX_BODY = 64 * 1024  # [bytes]

Message = dict[str, Any]


class BodyLimit:
    """ASGI middleware: 413 for an HTTP request whose body exceeds ``limit`` bytes.

    The body is read here, at most ``limit`` bytes of it, and handed on whole: FastAPI would turn
    an error raised while it reads into a 400.
    """

    def __init__(self, app: Any, limit: int = MAX_BODY) -> None:
        self.app, self.limit = app, limit

    async def __call__(self, scope: Message, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = dict(scope["headers"]).get(b"content-length")
        if declared is not None and (not declared.isdigit() or int(declared) > self.limit):
            await self._refuse(send)
            return
        body, more = b"", True
        while more:
            message = await receive()
            if message["type"] != "http.request":  # the client went away
                return
            body += message.get("body", b"")
            more = message.get("more_body", False)
            if len(body) > self.limit:
                await self._refuse(send)
                return
        replayed = False

        async def replay() -> Message:
            nonlocal replayed
            if replayed:
                return await receive()
            replayed = True
            return {"type": "http.request", "body": body, "more_body": False}

        await self.app(scope, replay, send)

    async def _refuse(self, send: Any) -> None:
        body = json.dumps({"detail": f"request body over {self.limit} bytes"}).encode()
        headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
        await send({"type": "http.response.start", "status": 413, "headers": headers})
        await send({"type": "http.response.body", "body": body})
