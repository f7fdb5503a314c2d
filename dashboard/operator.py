"""The operator's desk: checks the bearer token and signs safety requests (DESIGN §6).

The dashboard is the only producer of ``safety/request``. A request is signed with the
operator token (:func:`racing.safety.sign_request`: HMAC-SHA256 over mode, operator, a
fresh nonce and the bus time), so the safety monitor accepts it only if it holds the same
``LIMITRACE_TOKEN``, the stamp is fresh and the nonce new. The HTTP API calls
:meth:`OperatorDesk.request` only after :meth:`OperatorDesk.authorized` passed.
"""

from __future__ import annotations

import hmac
import secrets
import threading
from collections.abc import Callable
from typing import Literal

from racing.safety import sign_request
from schemas import Mode, SafetyRequest

__all__ = ["OperatorDesk", "RequestedMode", "mode_of"]

#: what the operator may ask for: a mode, or "clear" to withdraw the standing request
RequestedMode = Literal["normal", "degradation", "emergency_stop", "clear"]


def mode_of(requested: RequestedMode) -> Mode | None:
    """The :class:`schemas.Mode` of a request; ``None`` for ``"clear"``."""
    return None if requested == "clear" else Mode[requested]


class OperatorDesk:
    """Token check and signed publication of operator requests.

    Args:
        token: the operator token (``LIMITRACE_TOKEN``); must not be empty.
        operator: the name written into every request.
        now: bus time [s] (the stamp the monitor checks for freshness).
        publish: sends a request with the given stamp on ``safety/request``.
    """

    def __init__(
        self,
        token: str,
        operator: str,
        *,
        now: Callable[[], float],
        publish: Callable[[SafetyRequest, float], None],
    ) -> None:
        if not token:
            raise ValueError("the operator token must not be empty")
        self.token = token
        self.operator = operator
        self._now = now
        self._publish = publish
        self._lock = threading.Lock()  # HTTP handlers run on several threads
        self.sent: list[SafetyRequest] = []

    def authorized(self, bearer: str | None) -> bool:
        """Constant-time comparison of a bearer token with the operator token."""
        if not bearer:
            return False
        return hmac.compare_digest(bearer.encode("utf-8", "replace"), self.token.encode())

    def request(self, requested: RequestedMode, reason: str = "") -> SafetyRequest:
        """Sign and publish one request; returns it as sent."""
        mode = mode_of(requested)
        with self._lock:
            stamp = float(self._now())
            nonce = secrets.token_hex(12)
            req = SafetyRequest(
                mode=mode,
                operator=self.operator,
                reason=reason,
                nonce=nonce,
                signature=sign_request(mode, self.operator, nonce, stamp, self.token),
            )
            req.header.stamp = stamp
            self._publish(req, stamp)
            self.sent.append(req)
            del self.sent[:-50]
        return req
