"""Safety monitoring and intervention logic (S9; DESIGN §6), over plain values.

:class:`SafetyMonitor` takes sensor, residual, fleet and operator events with explicit
times and returns a :class:`SafetyDecision` (Normal < Degradation < Emergency stop, with
reasons). The equations of S9 are pure functions in :mod:`.logic`; the windowed comparison
e >^{W,ρ} δ is :class:`WindowedExceedance`; the hysteresis is :class:`ModeArbiter`;
operator requests are signed and checked with :func:`sign_request` and
:func:`verify_request`. No transport here: the ``safety_monitor`` service binds it to the
bus.
"""

from racing.safety.arbiter import Arbitration, ModeArbiter
from racing.safety.fleet import ServiceSeen, fleet_check
from racing.safety.logic import (
    ChannelTest,
    CheckResult,
    ResidualIndicators,
    dropout_mode,
    e_ke,
    e_kw,
    merge,
    residual_indicators,
    residual_magnitude,
    residual_mode,
    s_pos,
    v_est,
    v_whl,
    velocity_mode,
)
from racing.safety.monitor import Availability, SafetyDecision, SafetyMonitor
from racing.safety.request import (
    NonceMemory,
    RequestCheck,
    RequestVerifier,
    check_signed,
    hmac_hex,
    request_payload,
    sign_request,
    verify_request,
)
from racing.safety.settings import ResidualThreshold, SafetySettings
from racing.safety.window import WindowedExceedance

__all__ = [
    "Arbitration",
    "Availability",
    "ChannelTest",
    "CheckResult",
    "ModeArbiter",
    "NonceMemory",
    "RequestCheck",
    "RequestVerifier",
    "ResidualIndicators",
    "ResidualThreshold",
    "SafetyDecision",
    "SafetyMonitor",
    "SafetySettings",
    "ServiceSeen",
    "WindowedExceedance",
    "check_signed",
    "dropout_mode",
    "e_ke",
    "e_kw",
    "fleet_check",
    "hmac_hex",
    "merge",
    "request_payload",
    "residual_indicators",
    "residual_magnitude",
    "residual_mode",
    "s_pos",
    "sign_request",
    "v_est",
    "v_whl",
    "velocity_mode",
    "verify_request",
]
