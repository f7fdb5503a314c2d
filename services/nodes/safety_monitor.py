"""safety_monitor: the S9 safety logic as a service (DESIGN §1, §6).

Watches the localization sensors (``sensors/imu``, ``gnss``, ``gnss_heading``,
``lidar_pose``, ``wheels``, ``optical_speed``), the localizer's ``state/residuals``, the
outputs and health of the localizer, controller and planner, and the operator's signed
``safety/request``; publishes ``safety/mode`` (mode, reasons, source, since) at
``--rate-hz``. The logic is :class:`racing.safety.SafetyMonitor`; this module only feeds
it. Operator requests are accepted only when signed with ``LIMITRACE_TOKEN``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from racing.safety import RequestVerifier, SafetyMonitor, SafetySettings
from schemas import Episode, Health, Message, Residuals, SafetyRequest
from services.runtime import Node, add_fleet_args, env, run_node, setup_logging
from services.runtime.settings import add_settings_args, settings_from_args

__all__ = ["SafetyMonitorNode", "SafetyServiceSettings", "main", "parser"]

SENSORS = ("imu", "gnss", "gnss_heading", "lidar_pose", "wheels", "optical_speed")
#: a service is seen alive when it publishes its output (fast) or its health (1 Hz)
OUTPUTS = {"localizer": "state/ego", "controller": "control/command", "planner": "plan/trajectory"}


@dataclass(frozen=True)
class SafetyServiceSettings:
    rate_hz: float = 50.0  # [Hz] the monitor's cycle (S9); a changed decision goes out at once
    heartbeat_hz: float = 10.0  # [Hz] an unchanged decision is repeated on safety/mode this often
    expect_planner: bool = False  # the fleet runs a planner: its absence → Degradation

    def __post_init__(self) -> None:
        if not 1.0 <= self.rate_hz <= 500.0:
            raise ValueError(f"rate_hz must be in [1, 500], got {self.rate_hz}")
        if not 0.0 < self.heartbeat_hz <= self.rate_hz:
            raise ValueError(f"heartbeat_hz must be in (0, rate_hz], got {self.heartbeat_hz}")


class SafetyMonitorNode(Node):
    name = "safety_monitor"

    def __init__(
        self,
        settings: SafetyServiceSettings,
        safety: SafetySettings,
        *,
        token: str | None = None,
        **kw: Any,
    ) -> None:
        super().__init__(**kw)
        if not settings.expect_planner:
            safety = dataclasses.replace(safety, fleet_degrading=())
        self.settings = settings
        self.monitor = SafetyMonitor(safety)
        token = token if token is not None else env.token()
        self.verifier = RequestVerifier(token, max_age_s=safety.request_max_age_s)
        if not token:
            self.log.warning("no LIMITRACE_TOKEN: operator requests will be refused")
        self.out = self.publisher("safety/mode")
        for name in SENSORS:
            # every sample, uncapped: a rate cap passes what comes first, and a flood of
            # garbage on a sensor's key would then starve its real samples (bench faults)
            self.subscribe(f"sensors/{name}", self._sensor(name))
        self.subscribe("state/residuals", self.on_residuals)
        watched = (*safety.fleet_critical, *safety.fleet_degrading)
        for service in watched:
            if service in OUTPUTS:
                # every sample: during a hot swap two instances share the key, and a rate cap
                # (before the active-instance filter) could pass only the standby's
                self.subscribe(OUTPUTS[service], self._output(service))
            self.subscribe(f"fleet/health/{service}", self.on_health)
        self.subscribe("safety/request", self.on_request)
        self.subscribe("sim/episode", self.on_episode)
        self._episode: int | None = None
        self._last: tuple[Any, ...] | None = None  # the last decision published
        self._last_t = -math.inf
        self.timer(settings.rate_hz, self.tick, main=True)

    def _sensor(self, name: str) -> Any:
        def handler(msg: Message) -> None:
            self.monitor.on_sensor(name, self.now(), msg)

        return handler

    def _output(self, service: str) -> Any:
        def handler(_msg: Message) -> None:
            self.monitor.on_service(service, self.now(), True)

        return handler

    def on_episode(self, msg: Episode) -> None:
        """A new simulated episode places the car anew (a teleport no real car makes): the
        monitor starts again, armed once the stack has caught up with the new world."""
        if self._episode is not None and msg.episode_id != self._episode:
            self.log.info("episode %d: the monitor starts again", msg.episode_id)
            self.monitor = self.monitor.restarted()
        self._episode = msg.episode_id

    def on_residuals(self, msg: Residuals) -> None:
        self.monitor.on_residuals(self.now(), msg)

    def on_health(self, msg: Health) -> None:
        healthy = msg.ready and msg.status != "error"
        self.monitor.on_service(msg.service, self.now(), healthy)

    def on_request(self, req: SafetyRequest) -> None:
        check = self.verifier.verify(req, self.now())
        if not check.ok:
            self.log.warning("refused a safety request from %r: %s", req.operator, check.detail)
        self.monitor.on_request(self.now(), req, check.ok)

    def tick(self) -> None:
        t0, now = time.perf_counter(), self.now()
        msg = self.monitor.evaluate(now).to_message()
        what = (msg.mode, msg.automatic, msg.operator, msg.source, tuple(msg.reasons))
        if what != self._last or now - self._last_t >= 1.0 / self.settings.heartbeat_hz - 1e-6:
            self.out.put(msg)
            self._last, self._last_t = what, now
        self.record_loop("cycle", (time.perf_counter() - t0) * 1e3)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="limitrace run safety_monitor", description=__doc__)
    add_settings_args(p, SafetyServiceSettings, title="service")
    add_settings_args(p, SafetySettings, title="safety logic (S9)")
    add_fleet_args(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    setup_logging(args.log_level)
    node = SafetyMonitorNode(
        settings_from_args(SafetyServiceSettings, args),
        settings_from_args(SafetySettings, args),
        car=args.car,
        instance=args.instance,
        seed=args.seed,
    )
    return run_node(node, args)
