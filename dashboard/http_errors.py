"""422 answers that can always be encoded, for the dashboard's and the world model's APIs.

FastAPI's own answer to a body that fails validation echoes each bad value back. Python's JSON
parser accepts ``NaN``, ``Infinity`` and ``1e400`` (→ inf), which JSON cannot carry, so
echoing one fails in the encoder and the client got a 500 instead of the 422 (issue 23: found
on ``POST /api/fleet/swap`` and ``POST /api/safety/mode``, with or without a token, since the
body is validated first). This answer keeps where and what is wrong and leaves the input out.
"""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

__all__ = ["answer_validation_errors"]


def answer_validation_errors(app: FastAPI) -> None:
    """Answer ``app``'s request-validation errors with 422 ``{"detail": [{"loc", "msg",
    "type"}, ...]}``: no ``input`` or ``ctx``, which may hold values JSON cannot encode."""

    @app.exception_handler(RequestValidationError)
    async def invalid(_: Request, exc: RequestValidationError) -> JSONResponse:
        detail = [
            {"loc": list(e.get("loc", ())), "msg": str(e.get("msg", "")), "type": e.get("type")}
            for e in exc.errors()
        ]
        return JSONResponse(status_code=422, content={"detail": detail})
