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

The same three checks guard every signed request of the fleet: :func:`hmac_hex`,
:func:`check_signed` and :class:`NonceMemory` are shared with the hot swap's
``fleet/swap`` requests (:mod:`services.fleet.swap`, stamped in wall time).
"""

from __future__ import annotations

import hashlib
import hmac
import math
from collections import deque
from collections.abc import Container, Iterator
from dataclasses import dataclass
from typing import Literal

from schemas import Mode, SafetyRequest

__all__ = [
    "NonceMemory",
    "RequestCheck",
    "RequestVerifier",
    "check_signed",
    "hmac_hex",
    "request_payload",
    "sign_request",
    "verify_request",
]

Verdict = Literal["ok", "no_token", "bad_signature", "stale", "future", "replayed"]


def request_payload(mode: Mode | None, operator: str, nonce: str, stamp: float) -> str:
    """The signed string ``f"{mode}|{operator}|{nonce}|{stamp}"`` (mode as its integer)."""
    m = "None" if mode is None else str(int(mode))
    return f"{m}|{operator}|{nonce}|{float(stamp)!r}"


def hmac_hex(payload: str, token: str) -> str:
    """HMAC-SHA256 (hex) of ``payload`` keyed by ``token``."""
    return hmac.new(token.encode(), payload.encode(), hashlib.sha256).hexdigest()


def sign_request(mode: Mode | None, operator: str, nonce: str, stamp: float, token: str) -> str:
    """HMAC-SHA256 hex signature of :func:`request_payload` keyed by ``token``."""
    return hmac_hex(request_payload(mode, operator, nonce, stamp), token)


@dataclass(frozen=True)
class RequestCheck:
    """Why a request was accepted or refused."""

    verdict: Verdict
    detail: str = ""

    @property
    def ok(self) -> bool:
        return self.verdict == "ok"


def check_signed(
    payload: str,
    signature: str,
    token: str,
    *,
    stamp: float,
    now: float,
    max_age_s: float,
    nonce: str,
    seen_nonces: Container[str],
    who: str = "",
) -> RequestCheck:
    """Check a request signed as ``hmac_hex(payload, token)``, stamped ``stamp`` and carrying
    ``nonce``, at time ``now`` (stamp and now on one clock, [s]).

    Pure: it does not record the nonce; the caller remembers it when the result is ok.
    ``who`` (the operator) goes into the refusal's detail.
    """
    if not token:
        return RequestCheck("no_token", "no operator token configured")
    expected = hmac_hex(payload, token).encode()
    given = signature.strip().lower().encode("utf-8", "replace")
    if not hmac.compare_digest(expected, given):
        return RequestCheck("bad_signature", f"signature does not match for {who!r}")
    age = now - stamp
    if not math.isfinite(age) or age > max_age_s:
        return RequestCheck("stale", f"stamp {stamp:.3f} s is {age:.3f} s old (> {max_age_s})")
    if age < -max_age_s:
        return RequestCheck("future", f"stamp {stamp:.3f} s is {-age:.3f} s ahead of now")
    if nonce in seen_nonces:
        return RequestCheck("replayed", f"nonce {nonce!r} was used before")
    return RequestCheck("ok")


def verify_request(
    req: SafetyRequest,
    token: str,
    now: float,
    *,
    max_age_s: float,
    seen_nonces: Container[str],
) -> RequestCheck:
    """Check signature, freshness and nonce of ``req`` at time ``now`` [s] (:func:`check_signed`).

    Pure: it does not record the nonce; the caller adds ``req.nonce`` to ``seen_nonces``
    when the result is ok (:class:`RequestVerifier` does).
    """
    stamp = req.header.stamp
    return check_signed(
        request_payload(req.mode, req.operator, req.nonce, stamp),
        req.signature,
        token,
        stamp=stamp,
        now=now,
        max_age_s=max_age_s,
        nonce=req.nonce,
        seen_nonces=seen_nonces,
        who=req.operator,
    )


class NonceMemory:
    """The nonces of accepted requests, each remembered while a request with it could still
    pass the freshness test: 2 · ``max_age_s`` after its stamp. Bounded by the request rate.
    """

    def __init__(self, max_age_s: float) -> None:
        self.max_age_s = max_age_s  # [s]
        self._nonces: set[str] = set()
        self._order: deque[tuple[float, str]] = deque()  # (stamp [s], nonce)

    def __contains__(self, nonce: object) -> bool:
        return nonce in self._nonces

    def __len__(self) -> int:
        return len(self._nonces)

    def __iter__(self) -> Iterator[str]:
        return iter(set(self._nonces))

    def forget_before(self, now: float) -> None:
        """Forget the nonces that no request fresh at ``now`` can carry."""
        while self._order and self._order[0][0] < now - 2.0 * self.max_age_s:
            self._nonces.discard(self._order.popleft()[1])

    def remember(self, nonce: str, stamp: float) -> None:
        self._nonces.add(nonce)
        self._order.append((stamp, nonce))


class RequestVerifier:
    """:func:`verify_request` with a :class:`NonceMemory`, which stays bounded."""

    def __init__(self, token: str, *, max_age_s: float) -> None:
        self.token = token
        self.max_age_s = max_age_s  # [s]
        self.nonces = NonceMemory(max_age_s)

    def verify(self, req: SafetyRequest, now: float) -> RequestCheck:
        """Check ``req`` at time ``now`` [s]; an accepted nonce is remembered."""
        self.nonces.forget_before(now)
        check = verify_request(
            req, self.token, now, max_age_s=self.max_age_s, seen_nonces=self.nonces
        )
        if check.ok:
            self.nonces.remember(req.nonce, req.header.stamp)
        return check
