"""Operator requests: signature, freshness and replay (DESIGN §6)."""

from __future__ import annotations

import hashlib
import hmac

import pytest

from racing.safety import (
    NonceMemory,
    RequestVerifier,
    check_signed,
    hmac_hex,
    request_payload,
    sign_request,
    verify_request,
)
from schemas import Header, Mode, SafetyRequest

TOKEN = "s3cret-operator-token"


def request(
    mode: Mode | None = Mode.emergency_stop,
    *,
    stamp: float = 10.0,
    nonce: str = "n-1",
    operator: str = "alice",
    token: str = TOKEN,
) -> SafetyRequest:
    return SafetyRequest(
        header=Header(stamp=stamp),
        mode=mode,
        operator=operator,
        reason="debris at turn 3",
        nonce=nonce,
        signature=sign_request(mode, operator, nonce, stamp, token),
    )


def check(req: SafetyRequest, now: float = 10.5, seen: frozenset[str] = frozenset()) -> str:
    return verify_request(req, TOKEN, now, max_age_s=2.0, seen_nonces=seen).verdict


def test_payload_is_the_schema_f_string() -> None:
    """schemas.SafetyRequest: HMAC-SHA256 over f"{mode}|{operator}|{nonce}|{header.stamp}"."""
    req = request(Mode.degradation, stamp=12.0)
    literal = f"{req.mode}|{req.operator}|{req.nonce}|{req.header.stamp}"
    assert request_payload(req.mode, req.operator, req.nonce, req.header.stamp) == literal
    assert literal == "1|alice|n-1|12.0"
    assert request_payload(None, "bob", "x", 3.25) == "None|bob|x|3.25"
    expected = hmac.new(TOKEN.encode(), literal.encode(), hashlib.sha256).hexdigest()
    assert req.signature == expected


@pytest.mark.parametrize("mode", [*Mode, None])
def test_a_good_signature_is_accepted(mode: Mode | None) -> None:
    assert check(request(mode)) == "ok"


def test_bad_signatures_are_refused() -> None:
    assert check(request(token="wrong-token")) == "bad_signature"
    tampered = request(Mode.degradation).model_copy(update={"mode": Mode.normal})
    assert check(tampered) == "bad_signature"
    forged = request().model_copy(update={"operator": "mallory"})
    assert check(forged) == "bad_signature"
    assert check(request().model_copy(update={"signature": "zz€"})) == "bad_signature"
    assert check(request().model_copy(update={"signature": ""})) == "bad_signature"


def test_no_token_accepts_nothing() -> None:
    req = request(token="")
    assert verify_request(req, "", 10.0, max_age_s=2.0, seen_nonces=set()).verdict == "no_token"


def test_stale_and_future_stamps_are_refused() -> None:
    assert check(request(stamp=10.0), now=12.5) == "stale"
    assert check(request(stamp=10.0), now=12.0) == "ok"  # exactly max_age_s old
    assert check(request(stamp=15.0), now=10.0) == "future"


def test_replayed_nonce_is_refused() -> None:
    assert check(request(nonce="a"), seen=frozenset({"a"})) == "replayed"


def test_verifier_remembers_nonces_and_forgets_them_when_harmless() -> None:
    v = RequestVerifier(TOKEN, max_age_s=2.0)
    req = request(nonce="once", stamp=10.0)
    assert v.verify(req, 10.1).ok
    assert v.verify(req, 10.2).verdict == "replayed"
    assert v.verify(request(nonce="other", stamp=10.2), 10.3).ok
    assert v.verify(request(nonce="bad", token="x"), 10.3).verdict == "bad_signature"
    assert v.verify(request(nonce="bad", stamp=10.3), 10.4).ok  # a refused nonce is not burnt
    v.verify(request(nonce="late", stamp=20.0), 20.0)
    assert set(v.nonces) == {"late"}  # older nonces could only come back stale
    assert v.verify(req, 20.0).verdict == "stale"


def test_nonce_memory_forgets_only_what_cannot_come_back_fresh() -> None:
    m = NonceMemory(max_age_s=2.0)
    m.remember("a", 10.0)
    m.remember("b", 13.0)
    m.forget_before(14.0)  # a request stamped 10.0 is still fresh-able until 14.0
    assert set(m) == {"a", "b"}
    m.forget_before(14.5)
    assert "a" not in m and "b" in m and len(m) == 1


def test_check_signed_is_the_one_check_for_any_payload() -> None:
    sig = hmac_hex("swap|planner|rule", TOKEN)
    kw = {"stamp": 5.0, "max_age_s": 2.0, "nonce": "n", "seen_nonces": set()}
    assert check_signed("swap|planner|rule", sig.upper(), TOKEN, now=5.5, **kw).ok
    assert check_signed("swap|planner|bogus", sig, TOKEN, now=5.5, **kw).verdict == (
        "bad_signature"
    )
    assert check_signed("swap|planner|rule", sig, TOKEN, now=8.0, **kw).verdict == "stale"
    assert check_signed("swap|planner|rule", sig, TOKEN, now=2.0, **kw).verdict == "future"
    assert check_signed("swap|planner|rule", sig, "", now=5.5, **kw).verdict == "no_token"
