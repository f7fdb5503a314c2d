"""The operator desk (dashboard/operator.py): the token check and signed requests."""

from __future__ import annotations

import threading

import pytest

from dashboard.operator import OperatorDesk, mode_of
from racing.safety import RequestVerifier
from schemas import Mode, SafetyRequest

TOKEN = "desk-token"


def _desk(now: float = 5.0) -> tuple[OperatorDesk, list[tuple[SafetyRequest, float]]]:
    out: list[tuple[SafetyRequest, float]] = []
    return OperatorDesk(
        TOKEN, "alice", now=lambda: now, publish=lambda r, t: out.append((r, t))
    ), out


def test_an_empty_token_is_refused_at_construction() -> None:
    with pytest.raises(ValueError, match="must not be empty"):
        OperatorDesk("", "alice", now=lambda: 0.0, publish=lambda r, t: None)


def test_only_the_exact_token_is_authorized() -> None:
    desk, _ = _desk()
    assert desk.authorized(TOKEN)
    for bad in (None, "", "desk-toke", TOKEN + "x", TOKEN.upper(), "désk-token"):
        assert not desk.authorized(bad), bad


def test_each_request_is_signed_stamped_published_and_accepted_once() -> None:
    desk, out = _desk(now=12.5)
    req = desk.request("degradation", "tyres")
    assert out == [(req, 12.5)] and req.header.stamp == 12.5
    assert req.mode == Mode.degradation and req.operator == "alice" and req.reason == "tyres"
    verifier = RequestVerifier(TOKEN, max_age_s=2.0)
    assert verifier.verify(req, 13.0).ok
    assert verifier.verify(req, 13.0).verdict == "replayed"
    assert RequestVerifier("other", max_age_s=2.0).verify(req, 13.0).verdict == "bad_signature"
    cleared = desk.request("clear")
    assert cleared.mode is None and cleared.nonce != req.nonce
    assert verifier.verify(cleared, 13.0).ok


def test_mode_of_every_request() -> None:
    assert mode_of("normal") == Mode.normal and mode_of("emergency_stop") == Mode.emergency_stop
    assert mode_of("clear") is None


def test_concurrent_requests_keep_a_bounded_history_with_distinct_nonces() -> None:
    desk, out = _desk()

    def press() -> None:
        for _ in range(20):
            desk.request("emergency_stop")

    threads = [threading.Thread(target=press) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(out) == 80 and len({r.nonce for r, _ in out}) == 80
    assert len(desk.sent) == 50  # the newest 50
