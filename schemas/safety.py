"""Safety messages (S9): the mode and the operator's request."""

from __future__ import annotations

from enum import IntEnum
from typing import Literal

from pydantic import Field

from .base import Message

__all__ = ["Mode", "SafetyMode", "SafetyRequest"]


class Mode(IntEnum):
    """Safety modes, ordered by priority (S9.4): a larger value is more conservative."""

    normal = 0
    degradation = 1
    emergency_stop = 2


class SafetyMode(Message):
    """The merged mode Mode_final of S9.4, with what caused it."""

    mode: Mode
    reasons: list[str] = Field(default_factory=list)  # e.g. "dropout: wheels", "operator: ..."
    source: Literal["automatic", "operator", "both", "none"] = "none"
    since: float = 0.0  # [s] simulated time the current mode began
    automatic: Mode = Mode.normal  # what the automatic checks alone say
    operator: Mode | None = None  # the operator's standing request, if any


class SafetyRequest(Message):
    """An operator's request (DESIGN §6), signed by the dashboard.

    ``mode = None`` clears the operator's request. ``signature`` is
    HMAC-SHA256, hex, over ``f"{mode}|{operator}|{nonce}|{header.stamp}"`` with
    the operator token as key; the safety monitor drops unsigned or replayed
    requests.
    """

    mode: Mode | None
    operator: str
    reason: str = ""
    nonce: str
    signature: str
