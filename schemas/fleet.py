"""Fleet operations: health and the active instance of a service (DESIGN §5)."""

from __future__ import annotations

from pydantic import Field

from .base import Message, Struct

__all__ = ["ActiveInstance", "Health", "TopicStats"]


class TopicStats(Struct):
    received: int = 0
    dropped: int = 0  # undecodable, invalid, wrong type or newer major version
    published: int = 0
    last_drop_reason: str = ""


class Health(Message):
    """Published by every node at 1–2 Hz on ``fleet/health/{service}``."""

    service: str
    version: str
    instance: str
    uptime_s: float  # [s] wall time since start
    loop_hz: float  # [Hz] measured rate of the node's main timer (0 if none)
    handler_p50_ms: float  # [ms] over the last window
    handler_p99_ms: float  # [ms]
    topics: dict[str, TopicStats] = Field(default_factory=dict)
    ready: bool = True  # producing its outputs
    status: str = "ok"  # ok | degraded | error
    detail: str = ""


class ActiveInstance(Message):
    """Which instance of a service consumers listen to (hot swap, DESIGN §5)."""

    service: str
    version: str
    instance: str
