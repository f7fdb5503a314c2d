"""The HTTP guards: token buckets against a fake clock, the body limit by Content-Length and by
counting a chunked stream (in process and through uvicorn), 429 with Retry-After, and CORS
closed unless an allow-list names the origin."""

from __future__ import annotations

import asyncio
import http.client
import json
from collections.abc import Iterator
from typing import Any

import pytest
from fastapi import FastAPI, Request
from fastapi.testclient import TestClient

from services.runtime.http_guard import (
    BodyLimit,
    HttpGuardSettings,
    TokenBuckets,
    protect,
)


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _app() -> FastAPI:
    app = FastAPI()

    @app.post("/echo")
    async def echo(request: Request) -> dict[str, int]:
        return {"bytes": len(await request.body())}

    @app.get("/read")
    def read() -> dict[str, bool]:
        return {"ok": True}

    return app


def _client(settings: HttpGuardSettings, clock: FakeClock | None = None, **kw: Any) -> TestClient:
    return TestClient(protect(_app(), settings, clock=clock), **kw)


# ---- token buckets ---------------------------------------------------------------------------
def test_a_bucket_gives_its_burst_then_refills_at_the_rate() -> None:
    clock = FakeClock()
    b = TokenBuckets(2.0, 3, clock=clock)
    assert [b.take("a") for _ in range(3)] == [0.0, 0.0, 0.0]
    assert b.take("a") == pytest.approx(0.5)  # one token at 2/s
    assert b.take("b") == 0.0  # another address has its own bucket
    clock.t += 0.5
    assert b.take("a") == 0.0 and b.take("a") == pytest.approx(0.5)
    clock.t += 60.0  # long idle: back to a full bucket, not more
    assert [b.take("a") for _ in range(4)][-1] == pytest.approx(0.5)


def test_the_table_forgets_idle_clients_and_never_passes_its_bound() -> None:
    clock = FakeClock()
    b = TokenBuckets(10.0, 20, max_keys=50, clock=clock)  # full again after 2 s idle
    for i in range(30):
        b.take(f"10.0.0.{i}")
    assert len(b) == 30
    clock.t += 2.0
    b.take("10.0.1.1")
    assert len(b) == 1  # the 30 idle ones were full again: forgetting them changed nothing
    for i in range(500):  # a flood of addresses within one refill time
        b.take(f"10.1.{i // 256}.{i % 256}")
    assert len(b) == 50


def test_settings_reject_bad_limits_and_open_cors() -> None:
    for bad in (
        {"max_body_bytes": 0},
        {"post_hz": 0.0},
        {"post_hz": float("inf")},
        {"post_burst": 0},
        {"max_clients": 0},
        {"cors_origins": ("*",)},
        {"cors_origins": ("https://pit.example/",)},
        {"cors_origins": ("pit.example",)},
        {"cors_origins": ("https://*.example",)},
    ):
        with pytest.raises(ValueError):
            HttpGuardSettings(**bad)  # type: ignore[arg-type]
    HttpGuardSettings(cors_origins=("https://pit.example:8443", "http://127.0.0.1:3000"))
    app = protect(_app(), HttpGuardSettings())
    with pytest.raises(RuntimeError, match="already"):
        protect(app, HttpGuardSettings())


# ---- rate limit ------------------------------------------------------------------------------
def test_posts_past_the_burst_get_429_with_retry_after_and_reads_do_not() -> None:
    clock = FakeClock()
    c = _client(HttpGuardSettings(post_hz=0.5, post_burst=3), clock)
    assert [c.post("/echo", content=b"x").status_code for _ in range(3)] == [200] * 3
    r = c.post("/echo", content=b"x")
    assert r.status_code == 429 and r.headers["retry-after"] == "2"  # 1 token at 0.5/s
    assert "retry after 2 s" in r.json()["detail"]
    assert all(c.get("/read").status_code == 200 for _ in range(10))
    other = TestClient(c.app, client=("192.0.2.7", 4000))  # same app, another address
    assert other.post("/echo", content=b"x").status_code == 200
    clock.t += 2.0
    assert c.post("/echo", content=b"x").status_code == 200


# ---- body limit ------------------------------------------------------------------------------
def test_a_declared_length_over_the_limit_is_413_before_the_app_reads_it() -> None:
    c = _client(HttpGuardSettings(max_body_bytes=1000))
    assert c.post("/echo", content=b"x" * 1000).json() == {"bytes": 1000}
    r = c.post("/echo", content=b"x" * 1001)
    assert r.status_code == 413 and "1000 bytes" in r.json()["detail"]
    bad = c.post("/echo", content=b"x", headers={"content-length": "-1"})
    assert bad.status_code == 400


def _asgi(app: Any, chunks: list[bytes], headers: list[tuple[bytes, bytes]]) -> list[dict]:
    """Run one POST through ``app`` with the body in ``chunks``; the messages it sent."""
    sent: list[dict] = []
    queue = [
        {"type": "http.request", "body": c, "more_body": i < len(chunks) - 1}
        for i, c in enumerate(chunks)
    ]

    async def receive() -> dict:
        return queue.pop(0) if queue else {"type": "http.disconnect"}

    async def send(message: dict) -> None:
        sent.append(message)

    scope = {
        "type": "http",
        "asgi": {"version": "3.0"},
        "http_version": "1.1",
        "method": "POST",
        "scheme": "http",
        "path": "/echo",
        "raw_path": b"/echo",
        "query_string": b"",
        "root_path": "",
        "headers": headers,
        "client": ("127.0.0.1", 5000),
        "server": ("127.0.0.1", 80),
    }
    asyncio.run(app(scope, receive, send))
    return sent


def test_a_chunked_body_is_counted_as_it_streams_and_cut_at_the_limit() -> None:
    guarded = BodyLimit(_app(), max_bytes=1000)
    chunked = [(b"transfer-encoding", b"chunked")]
    ok = _asgi(guarded, [b"x" * 400] * 2, chunked)
    assert ok[0]["status"] == 200 and json.loads(ok[1]["body"]) == {"bytes": 800}
    over = _asgi(guarded, [b"x" * 400] * 3, chunked)
    starts = [m for m in over if m["type"] == "http.response.start"]
    assert [m["status"] for m in starts] == [413]  # only the guard's answer went out
    assert "1000 bytes" in json.loads(over[-1]["body"])["detail"]


@pytest.fixture
def served() -> Iterator[int]:
    from services.nodes.world_model.http import HttpServer
    from tests.conftest import free_port

    port = free_port()
    server = HttpServer(_app(), "127.0.0.1", port, guard=HttpGuardSettings(max_body_bytes=1000))
    server.start()
    try:
        yield port
    finally:
        server.stop()


def test_through_uvicorn_both_kinds_of_large_body_are_413(served: int) -> None:
    def post(body: Any, headers: dict[str, str]) -> tuple[int, str]:
        conn = http.client.HTTPConnection("127.0.0.1", served, timeout=10)
        try:
            conn.request("POST", "/echo", body=body, headers=headers)
            r = conn.getresponse()
            return r.status, r.read().decode()
        finally:
            conn.close()

    assert post(b"x" * 1000, {}) == (200, '{"bytes":1000}')
    status, text = post(b"x" * 5000, {})
    assert status == 413 and "1000 bytes" in text
    assert post(iter([b"x" * 300, b"x" * 300]), {}) == (200, '{"bytes":600}')  # chunked
    status, text = post(iter([b"x" * 600, b"x" * 600]), {})
    assert status == 413 and "1000 bytes" in text


# ---- CORS ------------------------------------------------------------------------------------
PREFLIGHT = {
    "Origin": "https://evil.example",
    "Access-Control-Request-Method": "POST",
    "Access-Control-Request-Headers": "authorization, content-type",
}


def test_cors_is_closed_by_default() -> None:
    c = _client(HttpGuardSettings())
    r = c.options("/echo", headers=PREFLIGHT)
    assert "access-control-allow-origin" not in r.headers and r.status_code < 500
    simple = c.post("/echo", content=b"x", headers={"Origin": "https://evil.example"})
    assert "access-control-allow-origin" not in simple.headers


def test_an_allow_list_opens_cors_to_its_origins_only() -> None:
    c = _client(HttpGuardSettings(cors_origins=("https://pit.example",)))
    ok = c.options("/echo", headers={**PREFLIGHT, "Origin": "https://pit.example"})
    assert ok.status_code == 200
    assert ok.headers["access-control-allow-origin"] == "https://pit.example"
    other = c.options("/echo", headers=PREFLIGHT)
    assert "access-control-allow-origin" not in other.headers
