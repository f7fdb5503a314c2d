"""Signed operator requests (DESIGN §6): signing, verification, replay protection.

A :class:`schemas.SafetyRequest` carries ``signature`` = HMAC-SHA256 (hex) over
``f"{mode}|{operator}|{nonce}|{header.stamp}"`` keyed by the operator token, where
``mode`` is the integer value of :class:`schemas.Mode` or ``None`` (a cleared request)
and ``stamp`` the simulated time [s] the request was made. :func:`request_payload` writes
that string; the dashboard signs with :func:`sign_request`, the monitor's host checks with
:func:`verify_request` (or a :class:`RequestVerifier`, which also remembers nonces).

A request is accepted only if a token is configured, the signature matches (constant-time
compare), the stamp is within ``max_age_s`` of now (either side: an old request is stale,
one from the future comes from a wrong clock) and its nonce has not been accepted before.
"""

from __future__ import annotations

import hashlib
import hmac
import math
from collections import deque
from collections.abc import Container
from dataclasses import dataclass
from typing import Literal

from schemas import Mode, SafetyRequest

__all__ = [
    "RequestCheck",
    "RequestVerifier",
    "request_payload",
    "sign_request",
    "verify_request",
]

Verdict = Literal["ok", "no_token", "bad_signature", "stale", "future", "replayed"]


def request_payload(mode: Mode | None, operator: str, nonce: str, stamp: float) -> str:
    """The signed string ``f"{mode}|{operator}|{nonce}|{stamp}"`` (mode as its integer)."""
    m = "None" if mode is None else str(int(mode))
    return f"{m}|{operator}|{nonce}|{float(stamp)!r}"


def sign_request(mode: Mode | None, operator: str, nonce: str, stamp: float, token: str) -> str:
    """HMAC-SHA256 hex signature of :func:`request_payload` keyed by ``token``."""
    payload = request_payload(mode, operator, nonce, stamp).encode()
    return hmac.new(token.encode(), payload, hashlib.sha256).hexdigest()


@dataclass(frozen=True)
class RequestCheck:
    """Why a request was accepted or refused."""

    verdict: Verdict
    detail: str = ""

    @property
    def ok(self) -> bool:
        return self.verdict == "ok"


def verify_request(
    req: SafetyRequest,
    token: str,
    now: float,
    *,
    max_age_s: float,
    seen_nonces: Container[str],
) -> RequestCheck:
    """Check signature, freshness and nonce of ``req`` at time ``now`` [s].

    Pure: it does not record the nonce; the caller adds ``req.nonce`` to ``seen_nonces``
    when the result is ok (:class:`RequestVerifier` does).
    """
    if not token:
        return RequestCheck("no_token", "no operator token configured")
    stamp = req.header.stamp
    expected = sign_request(req.mode, req.operator, req.nonce, stamp, token).encode()
    given = req.signature.strip().lower().encode("utf-8", "replace")
    if not hmac.compare_digest(expected, given):
        return RequestCheck("bad_signature", f"signature does not match for {req.operator!r}")
    age = now - stamp
    if not math.isfinite(age) or age > max_age_s:
        return RequestCheck("stale", f"stamp {stamp:.3f} s is {age:.3f} s old (> {max_age_s})")
    if age < -max_age_s:
        return RequestCheck("future", f"stamp {stamp:.3f} s is {-age:.3f} s ahead of now")
    if req.nonce in seen_nonces:
        return RequestCheck("replayed", f"nonce {req.nonce!r} was used before")
    return RequestCheck("ok")


class RequestVerifier:
    """:func:`verify_request` with a nonce memory that stays bounded.

    A nonce need only be remembered while its request could still pass the freshness test,
    i.e. for 2 · ``max_age_s`` after its stamp; older ones are forgotten.
    """

    def __init__(self, token: str, *, max_age_s: float) -> None:
        self.token = token
        self.max_age_s = max_age_s  # [s]
        self._nonces: set[str] = set()
        self._order: deque[tuple[float, str]] = deque()  # (stamp [s], nonce)

    def verify(self, req: SafetyRequest, now: float) -> RequestCheck:
        """Check ``req`` at time ``now`` [s]; an accepted nonce is remembered."""
        while self._order and self._order[0][0] < now - 2.0 * self.max_age_s:
            self._nonces.discard(self._order.popleft()[1])
        check = verify_request(
            req, self.token, now, max_age_s=self.max_age_s, seen_nonces=self._nonces
        )
        if check.ok:
            self._nonces.add(req.nonce)
            self._order.append((req.header.stamp, req.nonce))
        return check
