"""The API's error contract, shared by the dashboard, teleop and review routes.

Every error answer, whatever its status, is one JSON object with a one-line reason,
``{"detail": "seed: Input should be greater than or equal to 0"}`` (:class:`ErrorOut`), and every
operation documents the statuses it answers with (:func:`errors`).

422 follows the same shape instead of FastAPI's ``HTTPValidationError`` (``detail`` an array of
``{loc, msg, type}``): a client then reads errors one way for every status (both pages show
``detail`` as it is; a script prints it), and the line names each field that failed and why, which
is all a caller can act on. FastAPI's array also echoes the input, which need not be JSON at all
(a NaN that the JSON parser let through turned the answer into a 500).
"""

from __future__ import annotations

from collections.abc import Callable, Coroutine
from typing import Annotated, Any

from fastapi import Request, Response
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.routing import APIRoute
from pydantic import BaseModel, BeforeValidator, Field, StrictInt
from starlette.applications import Starlette
from starlette.routing import Match
from starlette.types import Scope

from app.limits import MAX_BODY


def _json_integer(value: object) -> object:
    """JSON Schema's integer: 3 and 3.0 are one, true and "3" are none (pydantic's lax int takes both)."""
    return int(value) if isinstance(value, float) and value.is_integer() else value


def json_int(ge: int, le: int) -> type[int]:
    """An integer field in [ge, le]; the bounds sit on the int itself so that OpenAPI shows them."""
    return Annotated[StrictInt, Field(ge=ge, le=le), BeforeValidator(_json_integer)]  # type: ignore[return-value]


METHODS = ("DELETE", "GET", "HEAD", "OPTIONS", "PATCH", "POST", "PUT")
# what each status means in this API; a route lists the ones it can answer with
REASONS = {
    400: "a bad choice the schema cannot express (an unknown checkpoint, a dataset path out of its root),"
    " or a body that is not even text",
    403: "withheld by the blinded review",
    404: "no such recording, result, trial, view, dataset or episode",
    409: "the current state does not allow it (a step while running, a stale edit, teleop owned by another)",
    413: f"the request body is over {MAX_BODY} bytes (refused before it is read)",
    422: "the request does not match the schema: each field that failed, and why, in one line",
    503: "the recording cannot be read (yet), or rerun's web viewer did not start",
    504: "the simulation thread did not answer in time",
}


class ErrorOut(BaseModel):
    """The body of every error answer."""

    detail: str = Field(description="what was wrong, in one line")


def errors(*codes: int, body: bool = False) -> dict[int | str, dict[str, Any]]:
    """``responses=`` for a route that can answer ``codes``. 422 is added (every route validates),
    and for a route with a ``body`` 413 and 400 (FastAPI's answer to a body it cannot decode)."""
    codes = (*codes, 422, *((400, 413) if body else ()))
    return {c: {"model": ErrorOut, "description": REASONS[c]} for c in sorted(set(codes))}


def allowed(app: Starlette, scope: Scope) -> str:
    """The ``Allow`` header of a 405: every method some route of the app takes on this path.
    Starlette's names only the first route that matched, and FastAPI makes one route per method."""
    return ", ".join(
        method
        for method in METHODS
        if any(route.matches({**scope, "method": method})[0] is Match.FULL for route in app.router.routes)
    )


def reply(status: int, detail: str, headers: dict[str, str] | None = None) -> JSONResponse:
    return JSONResponse({"detail": detail}, status_code=status, headers=headers)


def describe(exc: RequestValidationError) -> str:
    """The validation errors of a request as one line: ``where: why; where: why``."""
    parts = []
    for err in exc.errors():
        if err["type"] == "json_invalid":
            parts.append(f"malformed JSON: {err.get('ctx', {}).get('error', err['msg'])}")
            continue
        where = ".".join(str(p) for p in err["loc"] if p != "body") or "body"
        parts.append(f"{where}: {err['msg']}")
    return "; ".join(parts)


class Route(APIRoute):
    """A route whose invalid requests answer 422 with :func:`describe`'s line, whichever app mounts it."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def route(request: Request) -> Response:
            try:
                return await handler(request)
            except RequestValidationError as exc:
                return reply(422, describe(exc))

        return route
