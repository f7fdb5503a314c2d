"""Fleet operations: health and the active instance of a service (DESIGN §5)."""

from __future__ import annotations

from pydantic import Field

from .base import Message, NDArray, Struct

__all__ = ["ActiveInstance", "Health", "SwapReply", "SwapRequest", "TopicStats"]


class TopicStats(Struct):
    received: int = 0
    dropped: int = 0  # undecodable, invalid, wrong type or newer major version
    published: int = 0
    inactive: int = 0  # valid, but from a standby instance of its service (hot swap)
    last_drop_reason: str = ""


class Health(Message):
    """Published by every node at 1–2 Hz on ``fleet/health/{service}``.

    ``loops`` holds the durations [ms] of the node's named loops (``imu_update``, ``solve``,
    ``cycle``, ``frame``, ``rollout`` …) measured since the previous report, at most
    ``services.runtime.stats.LOOP_SAMPLES`` of them each: a benchmark concatenates the reports
    for exact percentiles. ``cpu_s`` is the process's CPU time (user + system) so far.
    """

    SCHEMA_VERSION = (1, 1)

    service: str
    version: str
    instance: str
    uptime_s: float  # [s] wall time since start
    loop_hz: float  # [Hz] measured rate of the node's main timer (0 if none)
    handler_p50_ms: float  # [ms] over the last window
    handler_p99_ms: float  # [ms]
    topics: dict[str, TopicStats] = Field(default_factory=dict)
    ready: bool = True  # producing its outputs
    role: str = "active"  # active | standby: whether consumers take this instance's outputs
    status: str = "ok"  # ok | degraded | error
    detail: str = ""
    loops: dict[str, NDArray] = Field(default_factory=dict)  # [ms] (n,) float32 per loop
    cpu_s: float = 0.0  # [s] process CPU time, user + system


class ActiveInstance(Message):
    """Which instance of a service consumers listen to (hot swap, DESIGN §5).

    The newest ``epoch`` wins: a swap announces the new instance with a later epoch, the
    active instance repeats its own announcement at 2 Hz for consumers that join later.
    """

    service: str
    version: str
    instance: str
    epoch: float = 0.0  # [s] wall time (Unix) the instance became active


class SwapRequest(Message):
    """Swap ``service`` to ``to`` (a variant such as ``osqp_mpc``, or a full version
    ``0.1.0+osqp_mpc``), make-before-break (DESIGN §5).

    ``signature`` is HMAC-SHA256, hex, over ``f"swap|{service}|{to}|{operator}|{nonce}|
    {wall_stamp}"`` keyed by the operator token; the launcher refuses unsigned, stale or
    replayed requests.
    """

    service: str
    to: str
    operator: str
    nonce: str
    wall_stamp: float  # [s] Unix time the request was signed
    signature: str
    timeout_s: float = 30.0  # [s] the new instance must be healthy by then, in (0, 300]


class SwapReply(Message):
    """What a swap did; on failure the old instance is still active and ``reason`` says why."""

    ok: bool
    service: str
    reason: str = ""
    old_instance: str = ""
    old_version: str = ""
    new_instance: str = ""
    new_version: str = ""
    healthy_s: float = 0.0  # [s] from start to healthy and producing
    total_s: float = 0.0  # [s] from start to the old instance gone
