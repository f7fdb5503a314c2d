"""The REST API over a filled store: shapes, the bearer token, signed requests, schemathesis,
and 4xx (never 5xx) for bodies that fail validation."""

from __future__ import annotations

from typing import Any

import pytest

from racing.safety import RequestVerifier
from schemas import Mode, SafetyRequest, decode, encode

from ..openapi import assert_no_server_error
from .conftest import TOKEN, Sent, filled_store

BEARER = {"Authorization": f"Bearer {TOKEN}"}


def test_state_has_the_ego_the_mode_and_the_versions(client: Any) -> None:
    s = client.get("/api/state").json()
    assert s["ego"]["speed"] == pytest.approx(40.0) and s["ego"]["valid"]
    assert s["mode"]["mode"] == "normal" and s["mode"]["since"] == 1.5
    assert s["control"]["eta_env"] == pytest.approx(0.7)
    assert s["versions"] == {"controller": "1.2.3", "localizer": "1.2.3"}
    assert s["rtf"] == pytest.approx(0.8)  # the real-time factor the page shows


def test_services_list_health_and_dropped_counts(client: Any) -> None:
    rows = {r["service"]: r for r in client.get("/api/services").json()}
    assert set(rows) == {"controller", "localizer"}
    loc = rows["localizer"]
    assert loc["alive"] and loc["dropped"] == 2 and loc["dropped_by_topic"] == {"sensors/imu": 2}
    assert loc["version"] == "1.2.3" and loc["loop_hz"] == 50.0


def test_safety_shows_the_mode_and_what_changed_it(client: Any) -> None:
    s = client.get("/api/safety").json()
    assert s["mode"]["mode"] == "normal"
    assert [(c["previous"], c["mode"]) for c in s["changes"]] == [
        (None, "emergency_stop"),
        ("emergency_stop", "normal"),
    ]
    assert s["changes"][0]["reasons"] == ["waiting for sensors"]


def test_episode_envelope_traces_and_scene(client: Any) -> None:
    e = client.get("/api/episode").json()["episode"]
    assert e["episode_id"] == 3 and e["status"] == "running" and e["track"] == "yas_north"
    env = client.get("/api/envelope").json()
    assert env["v"] == pytest.approx(40.0) and env["a"] == [-5.0, 12.0]
    assert env["rho_a"] == pytest.approx(0.9)
    Et, E0 = env["E_t"], env["E0"]
    assert Et["a_y"] == pytest.approx(0.9 * E0["a_y"]) and len(Et["boundary"]) == 97
    assert 0.0 < env["eta_env"] < 1.0 and 2 <= len(env["trail"]) <= 60
    tr = client.get("/api/traces").json()
    assert len(tr["t"]) == len(tr["v"]) == len(tr["eta_env"]) >= 15
    sc = client.get("/api/scene").json()
    assert sc["viser_port"] == 8081
    c = sc["candidates"]
    assert (c["count"], c["rejected"], c["selected"], c["received"]) == (36, 6, 3, 1)


def test_the_page_and_openapi_are_served(client: Any) -> None:
    page = client.get("/")
    assert page.status_code == 200 and 'id="btn-estop"' in page.text
    doc = client.get("/openapi.json").json()
    assert "/api/safety/mode" in doc["paths"] and client.get("/docs").status_code == 200


@pytest.mark.parametrize(
    "headers", [{}, {"Authorization": "Bearer wrong"}, {"Authorization": f"Basic {TOKEN}"}]
)
def test_no_or_wrong_token_is_refused_and_nothing_is_published(
    client: Any, sent: Sent, headers: dict[str, str]
) -> None:
    r = client.post("/api/safety/mode", json={"mode": "emergency_stop"}, headers=headers)
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
    assert sent.requests == []


def test_with_the_token_a_signed_request_is_published(client: Any, sent: Sent) -> None:
    r = client.post(
        "/api/safety/mode", json={"mode": "degradation", "reason": "rain"}, headers=BEARER
    )
    assert r.status_code == 202, r.text
    body = r.json()
    assert body["published"] and body["mode"] == "degradation" and body["stamp"] == 12.5
    (req,) = sent.requests
    wire = decode(encode(req), SafetyRequest)  # what the monitor receives
    assert wire.mode == Mode.degradation and wire.operator == "alice" and wire.reason == "rain"
    verifier = RequestVerifier(TOKEN, max_age_s=2.0)  # as services.nodes.safety_monitor verifies
    assert verifier.verify(wire, now=13.0).ok
    assert verifier.verify(wire, now=13.0).verdict == "replayed"
    assert RequestVerifier("other", max_age_s=2.0).verify(wire, now=13.0).verdict == (
        "bad_signature"
    )


def test_clear_sends_no_mode_and_every_request_has_a_new_nonce(client: Any, sent: Sent) -> None:
    for m in ("emergency_stop", "clear"):
        assert client.post("/api/safety/mode", json={"mode": m}, headers=BEARER).status_code == 202
    a, b = sent.requests
    assert a.mode == Mode.emergency_stop and b.mode is None and a.nonce != b.nonce
    v = RequestVerifier(TOKEN, max_age_s=2.0)
    assert v.verify(a, 12.5).ok and v.verify(b, 12.5).ok


def test_bad_bodies_are_422(client: Any, sent: Sent) -> None:
    for body in ({"mode": "fast"}, {}, {"mode": "normal", "reason": "x" * 201}, []):
        assert client.post("/api/safety/mode", json=body, headers=BEARER).status_code == 422
    assert sent.requests == []


def test_an_empty_store_answers_with_nulls(desk: Any) -> None:
    from fastapi.testclient import TestClient

    from dashboard import Store, create_app

    with TestClient(create_app(Store(), desk)) as c:
        assert c.get("/api/state").json()["ego"] is None
        assert c.get("/api/state").json()["rtf"] is None
        assert c.get("/api/envelope").json()["E_t"] is None
        assert c.get("/api/episode").json() == {"episode": None}
        assert c.get("/api/scene").json()["viser_port"] is None
        assert c.get("/api/services").json() == []


@pytest.mark.parametrize("headers", [{}, BEARER], ids=["no token", "token"])
def test_schemathesis_finds_no_server_error(desk: Any, sent: Sent, headers: dict[str, str]) -> None:
    """Property-based requests generated from the OpenAPI document, with and without the
    token: never a 5xx, and never a request published without the token."""
    from dashboard import SceneInfo, create_app
    from schemas import SwapReply

    def nothing_went_out_for_a_401(response: Any) -> None:
        if response.status_code == 401:
            assert not any(r.nonce in response.text for r in sent.requests)

    def swapper(service: str, to: str, timeout_s: float) -> SwapReply:
        return SwapReply(ok=True, service=service, reason="swapped")

    assert_no_server_error(
        create_app(filled_store(), desk, SceneInfo(port=1), swapper=swapper),
        {
            "GET /api/state",
            "GET /api/services",
            "GET /api/safety",
            "POST /api/safety/mode",
            "POST /api/fleet/swap",
            "GET /api/episode",
            "GET /api/envelope",
        },
        max_examples=25,
        headers=headers,
        also=nothing_went_out_for_a_401,
    )
    assert all(r.operator == "alice" for r in sent.requests)
    assert bool(sent.requests) == bool(headers)


@pytest.mark.parametrize(
    ("path", "raw"),
    [
        ("/api/safety/mode", b'{"mode": NaN}'),
        ("/api/safety/mode", b'{"mode": "normal", "reason": Infinity}'),
        ("/api/fleet/swap", b'{"service": "planner", "to": "rule", "timeout_s": NaN}'),
        ("/api/fleet/swap", b'{"service": "planner", "to": "rule", "timeout_s": 1e400}'),
    ],
)
def test_a_non_finite_number_is_a_422_not_a_500(client: Any, path: str, raw: bytes) -> None:
    """Python's JSON parser takes NaN and Infinity; FastAPI's own 422 echoed them and failed
    to encode its answer (a 500). Now the answer says where and what, without the value."""
    json_ct = {"content-type": "application/json"}
    r = client.post(path, content=raw, headers={**json_ct, **BEARER})
    assert r.status_code == 422, r.text
    (err,) = r.json()["detail"]
    assert err["loc"][0] == "body" and err["msg"] and "input" not in err
    assert client.post(path, content=raw, headers=json_ct).status_code == 401


def test_the_token_is_checked_before_the_body(client: Any, sent: Sent) -> None:
    """A caller without the token gets 401 whatever it sends: no validation detail."""
    for path, body in (
        ("/api/safety/mode", {"mode": "fast"}),
        ("/api/fleet/swap", {"service": "Ctrl; rm", "to": ""}),
        ("/api/fleet/swap", []),
    ):
        for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": f"Basic {TOKEN}"}):
            r = client.post(path, json=body, headers=headers)
            assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer", r.text
    assert sent.requests == []


def test_the_swap_endpoint_needs_the_token_and_relays_the_outcome(desk: Any) -> None:
    from fastapi.testclient import TestClient

    from dashboard import create_app
    from schemas import SwapReply

    asked: list[tuple[str, str, float]] = []

    def swapper(service: str, to: str, timeout_s: float) -> SwapReply:
        asked.append((service, to, timeout_s))
        return SwapReply(ok=to != "bad", service=service, reason="swapped" if to != "bad" else "x")

    with TestClient(create_app(filled_store(), desk, swapper=swapper)) as c:
        body = {"service": "controller", "to": "osqp_mpc"}
        for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": "Bearer"}):
            assert c.post("/api/fleet/swap", json=body, headers=headers).status_code == 401
        assert asked == []
        r = c.post("/api/fleet/swap", json=body, headers=BEARER)
        assert r.status_code == 200 and r.json()["ok"] is True and r.json()["reason"] == "swapped"
        assert asked == [("controller", "osqp_mpc", 30.0)]
        r = c.post("/api/fleet/swap", json={**body, "to": "bad"}, headers=BEARER)
        assert r.status_code == 200 and r.json()["ok"] is False
        bad = c.post("/api/fleet/swap", json={"service": "Ctrl; rm", "to": "x"}, headers=BEARER)
        assert bad.status_code == 422
    with TestClient(create_app(filled_store(), desk, swapper=lambda *a: None)) as c:
        r = c.post("/api/fleet/swap", json={"service": "planner", "to": "rule"}, headers=BEARER)
        assert r.status_code == 503 and "launcher" in r.json()["detail"]
