"""Guards in front of the HTTP APIs (issue 23, "Nobody on the network drives the car").

One copy for the dashboard's API and the world model's: pure ASGI middleware, applied by
:func:`protect` (``services.nodes.world_model.http.HttpServer`` applies it to whatever it
serves), in this order from the outside in:

1. **CORS, closed unless named.** No ``Access-Control-Allow-*`` header is ever sent unless
   :attr:`HttpGuardSettings.cors_origins` lists origins; then only those (never ``*``) get
   them, for GET and POST with the ``Authorization`` and ``Content-Type`` headers.
2. **A rate limit on mutating requests** (POST, PUT, PATCH, DELETE): a token bucket per client
   address, :attr:`~HttpGuardSettings.post_hz` tokens a second up to
   :attr:`~HttpGuardSettings.post_burst`; an empty bucket answers 429 with ``Retry-After``
   [s]. Reads (GET, HEAD, OPTIONS) are not limited. The address is the TCP peer's: the server
   does not read ``X-Forwarded-For``, which any client could forge.
3. **A body-size limit**: a ``Content-Length`` over :attr:`~HttpGuardSettings.max_body_bytes`
   answers 413 before the body is read; a body without one (chunked) is counted as it
   streams in, and the request answers 413 the moment the count passes the limit.

Every refusal is JSON ``{"detail": "..."}``, the shape FastAPI's own errors have.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections import OrderedDict
from collections.abc import Awaitable, Callable, MutableMapping
from dataclasses import dataclass
from typing import Any
from urllib.parse import urlsplit

__all__ = [
    "BodyLimit",
    "HttpGuardSettings",
    "RateLimit",
    "TokenBuckets",
    "check_origins",
    "guard_of",
    "protect",
]

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

#: the methods the rate limit counts: those that may change something
LIMITED_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})


def check_origins(origins: tuple[str, ...]) -> None:
    """ValueError unless every entry is one exact ``scheme://host[:port]`` origin (no ``*``,
    no path): the allow-list of :attr:`HttpGuardSettings.cors_origins`."""
    for o in origins:
        u = urlsplit(o)
        if (
            "*" in o
            or u.scheme not in ("http", "https")
            or not u.netloc
            or o != f"{u.scheme}://{u.netloc}"
        ):
            raise ValueError(
                f"cors origin {o!r} must be an exact origin such as 'https://pit.example:8443' "
                "(scheme and host, no path, no trailing slash, no '*')"
            )


@dataclass(frozen=True)
class HttpGuardSettings:
    max_body_bytes: int = 1 << 20  # [B] largest request body (413 above)
    post_hz: float = 20.0  # [1/s] mutating requests per client address, sustained
    post_burst: int = 40  # [-] mutating requests per client address at once (bucket size)
    max_clients: int = 4096  # [-] client addresses tracked at once (the least recent go first)
    cors_origins: tuple[str, ...] = ()  # origins allowed to call from a browser page; (): none

    def __post_init__(self) -> None:
        if self.max_body_bytes < 1:
            raise ValueError(f"max_body_bytes must be >= 1, got {self.max_body_bytes}")
        if not (math.isfinite(self.post_hz) and self.post_hz > 0.0):
            raise ValueError(f"post_hz must be a positive number, got {self.post_hz}")
        if self.post_burst < 1:
            raise ValueError(f"post_burst must be >= 1, got {self.post_burst}")
        if self.max_clients < 1:
            raise ValueError(f"max_clients must be >= 1, got {self.max_clients}")
        check_origins(self.cors_origins)


class TokenBuckets:
    """One token bucket per key (a client address): capacity ``burst``, refilled at ``rate``
    tokens per second; each request takes one token.

    Memory is bounded: a bucket that has been idle long enough to be full again
    (``burst / rate`` seconds) is forgotten, which changes nothing, since a new bucket starts
    full; beyond ``max_keys`` live buckets the least recently used is forgotten too (that
    client starts over with a full bucket). ``clock`` [s] is monotonic; tests pass their own.
    """

    def __init__(
        self,
        rate: float,
        burst: int,
        *,
        max_keys: int = 4096,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.rate = float(rate)
        self.burst = float(burst)
        self.max_keys = int(max_keys)
        self.clock = clock
        self._refill_s = self.burst / self.rate  # [s] from empty to full
        self._buckets: OrderedDict[str, tuple[float, float]] = OrderedDict()  # key → tokens, t
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._buckets)

    def take(self, key: str) -> float:
        """Take one token for ``key``: 0.0 if there was one, else the seconds [s] until one
        will be there (nothing is taken then)."""
        with self._lock:
            now = self.clock()
            b = self._buckets
            while b:  # least recently used first: forget the ones that are full again
                oldest, (_, t_old) = next(iter(b.items()))
                if now - t_old < self._refill_s:
                    break
                del b[oldest]
            tokens, t = b.pop(key, (self.burst, now))
            tokens = min(self.burst, tokens + max(0.0, now - t) * self.rate)
            wait = 0.0
            if tokens >= 1.0:
                tokens -= 1.0
            else:
                wait = (1.0 - tokens) / self.rate
            b[key] = (tokens, now)  # to the most recent end
            while len(b) > self.max_keys:
                b.popitem(last=False)
            return wait


async def _refuse(
    send: Send, status: int, detail: str, headers: tuple[tuple[bytes, bytes], ...] = ()
) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
                (b"connection", b"close"),
                *headers,
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})


class BodyLimit:
    """413 for a request body over ``max_bytes``: by its ``Content-Length`` before reading it,
    or, without one, as soon as the bytes streamed in pass the limit (the app then sees the
    client gone, and whatever it answers is dropped). A ``Content-Length`` that is not a
    number is a 400."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = int(max_bytes)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        too_big = f"the request body is larger than the limit of {self.max_bytes} bytes"
        for name, value in scope.get("headers", ()):
            if name.lower() == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = -1
                if declared < 0:
                    await _refuse(send, 400, "Content-Length must be a non-negative integer")
                    return
                if declared > self.max_bytes:
                    await _refuse(send, 413, too_big)
                    return
        seen = 0
        refused = False
        started = False

        async def counted() -> Message:
            nonlocal seen, refused
            if refused:
                return {"type": "http.disconnect"}
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    refused = True
                    if not started:
                        await _refuse(send, 413, too_big)
                    return {"type": "http.disconnect"}
            return message

        async def guarded_send(message: Message) -> None:
            nonlocal started
            if refused:
                return  # the 413 went out; the app's own answer to a "disconnect" does not
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, counted, guarded_send)
        except Exception:
            if not refused:
                raise


class RateLimit:
    """429 with ``Retry-After`` [s, whole] for a mutating request (:data:`LIMITED_METHODS`)
    from a client address whose bucket in ``buckets`` is empty."""

    def __init__(self, app: ASGIApp, buckets: TokenBuckets) -> None:
        self.app = app
        self.buckets = buckets

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and scope.get("method", "GET").upper() in LIMITED_METHODS:
            client = scope.get("client")
            wait = self.buckets.take(str(client[0]) if client else "unknown")
            if wait > 0.0:
                retry = max(1, math.ceil(wait))
                await _refuse(
                    send,
                    429,
                    f"too many requests from this address: at most {self.buckets.rate:g}/s "
                    f"(bursts of {self.buckets.burst:g}); retry after {retry} s",
                    ((b"retry-after", str(retry).encode()),),
                )
                return
        await self.app(scope, receive, send)


def guard_of(settings: Any) -> HttpGuardSettings:
    """The guards of a service's settings: its ``http_max_body_kib``, ``http_post_hz``,
    ``http_post_burst`` and ``cors_origins`` fields (the dashboard's and the world model's)."""
    return HttpGuardSettings(
        max_body_bytes=settings.http_max_body_kib * 1024,
        post_hz=settings.http_post_hz,
        post_burst=settings.http_post_burst,
        cors_origins=settings.cors_origins,
    )


def protect(
    app: Any, settings: HttpGuardSettings, *, clock: Callable[[], float] | None = None
) -> Any:
    """Put the guards of this module in front of the Starlette/FastAPI ``app`` (before it
    starts) and return it. ``clock`` [s] drives the rate limit (default ``time.monotonic``)."""
    from starlette.middleware.cors import CORSMiddleware

    if getattr(app.state, "http_guard", None) is not None:
        raise RuntimeError("this app is already guarded")
    buckets = TokenBuckets(
        settings.post_hz,
        settings.post_burst,
        max_keys=settings.max_clients,
        clock=clock or time.monotonic,
    )
    # add_middleware puts each new one outside the ones before it
    app.add_middleware(BodyLimit, max_bytes=settings.max_body_bytes)
    app.add_middleware(RateLimit, buckets=buckets)
    if settings.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=list(settings.cors_origins),
            allow_methods=["GET", "POST"],
            allow_headers=["Authorization", "Content-Type"],
            allow_credentials=False,
            max_age=600,
        )
    app.state.http_guard = settings
    app.state.rate_buckets = buckets
    return app
