"""The safety monitor node with the real stack on LocalBus: arming, faults, the operator."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from racing.control import ControlLoopSettings
from racing.estimation import LocalizerSettings
from racing.safety import SafetySettings, sign_request
from schemas import (
    ControlCommand,
    ControlStatus,
    GroundTruth,
    Mode,
    SafetyMode,
    SafetyRequest,
    SensorFault,
    SimCommand,
    SimControlRequest,
)
from services.nodes.controller import ControllerNode, ControllerSettings
from services.nodes.echo import Echo
from services.nodes.localizer import LocalizerNode, LocalizerServiceSettings
from services.nodes.safety_monitor import SafetyMonitorNode, SafetyServiceSettings, parser
from services.nodes.sim_bridge import SimBridge, SimBridgeSettings
from services.runtime import LocalBus

TOKEN = "test-token"


class Fleet:
    def __init__(self) -> None:
        self.bus = LocalBus()
        self.bus.add(SimBridge(SimBridgeSettings(mode="idle", point_clouds=False, truth_hz=50.0)))
        self.bus.add(LocalizerNode(LocalizerServiceSettings(), LocalizerSettings()))
        self.bus.add(
            ControllerNode(ControllerSettings(reference="raceline"), ControlLoopSettings())
        )
        self.monitor = self.bus.add(
            SafetyMonitorNode(SafetyServiceSettings(), SafetySettings(), token=TOKEN)
        )
        self.modes: list[SafetyMode] = []
        self.cmds: list[ControlCommand] = []
        self.truth: list[GroundTruth] = []
        self.io = Echo([])
        self.io.subscribe("safety/mode", self.modes.append)
        self.io.subscribe("control/command", self.cmds.append)
        self.io.subscribe("sim/ground_truth", self.truth.append)
        self.requests = self.io.publisher("safety/request")
        self.bus.add(self.io)
        assert self.io.query("sim/control", SimControlRequest(command=SimCommand.practice)).ok

    def inject(self, fault: SensorFault) -> None:
        reply = self.io.query(
            "sim/control", SimControlRequest(command=SimCommand.inject_fault, fault=fault)
        )
        assert reply is not None and reply.ok

    def request(self, mode: Mode | None, *, token: str = TOKEN, nonce: str = "n1") -> None:
        stamp = self.bus.now()
        sig = sign_request(mode, "alice", nonce, stamp, token)
        self.requests.put(
            SafetyRequest(mode=mode, operator="alice", nonce=nonce, signature=sig, reason="test"),
            stamp=stamp,
        )

    def mode_at(self, t: float) -> SafetyMode:
        return [m for m in self.modes if m.header.stamp <= t][-1]

    def standstill(self, after: float) -> float:
        """When the car first stood still after ``after`` (the practice then starts anew)."""
        return next(
            g.header.stamp for g in self.truth if g.header.stamp > after and abs(g.ego.vx) < 0.5
        )

    def first(self, mode: Mode, after: float) -> SafetyMode:
        return next(m for m in self.modes if m.header.stamp >= after and m.mode == mode)


@pytest.fixture(scope="module")
def armed() -> Fleet:
    fleet = Fleet()
    fleet.bus.run_until(3.0)
    return fleet


def test_starts_in_emergency_stop_then_arms(armed: Fleet) -> None:
    first = armed.modes[0]
    assert first.mode == Mode.emergency_stop and "waiting for sensors" in first.reasons
    assert armed.mode_at(3.0).mode == Mode.normal
    assert armed.first(Mode.normal, 0.0).header.stamp < 1.0
    # a changed decision at once, an unchanged one at the 10 Hz heartbeat
    gaps = np.diff([m.header.stamp for m in armed.modes])
    assert 28 <= len(armed.modes) <= 150 and gaps.max() <= 0.1 + 1e-6


def test_imu_dropout_stops_the_car_within_100_ms() -> None:
    fleet = Fleet()
    fleet.bus.run_until(3.0)
    fleet.inject(SensorFault(sensor="imu", kind="dropout", start=3.0, duration=60.0))
    fleet.bus.run_until(12.0)
    stop = fleet.first(Mode.emergency_stop, 3.0)
    assert stop.header.stamp - 3.0 <= 0.1 + 0.005
    assert any("imu" in r for r in stop.reasons) and stop.source == "automatic"
    t_still = fleet.standstill(after=stop.header.stamp)
    braking = (ControlStatus.emergency_stop, ControlStatus.stale_inputs)  # no state: stale
    assert all(
        c.status in braking and c.a_x < 0
        for c in fleet.cmds
        if stop.header.stamp + 0.03 < c.header.stamp < t_still
    )


def test_a_signed_operator_request_stops_the_car_an_unsigned_one_is_refused() -> None:
    fleet = Fleet()
    fleet.bus.run_until(3.0)
    fleet.request(Mode.emergency_stop, token="wrong", nonce="bad")
    fleet.bus.run_until(3.5)
    assert fleet.mode_at(3.5).mode == Mode.normal
    assert fleet.monitor.monitor.requests_refused == 1
    fleet.request(Mode.emergency_stop)
    t_req = fleet.bus.now()
    fleet.bus.run_until(4.0)
    stop = fleet.first(Mode.emergency_stop, t_req)
    assert stop.header.stamp - t_req <= 0.05 and stop.source == "operator"
    assert stop.operator == Mode.emergency_stop
    fleet.request(None, nonce="n2")  # cleared: but an E-stop ends only at standstill
    fleet.bus.run_until(5.0)
    assert fleet.mode_at(5.0).mode == Mode.emergency_stop
    fleet.bus.run_until(14.0)
    t_still = fleet.standstill(after=stop.header.stamp)
    assert fleet.mode_at(t_still).mode == Mode.emergency_stop
    assert fleet.mode_at(14.0).mode == Mode.normal  # standstill, clear, hysteresis passed


def test_replayed_request_is_refused(armed: Fleet) -> None:
    before = armed.monitor.monitor.requests_refused
    armed.request(Mode.degradation, nonce="once")
    armed.bus.run_until(armed.bus.now() + 0.1)
    armed.request(Mode.degradation, nonce="once")
    armed.bus.run_until(armed.bus.now() + 0.1)
    assert armed.monitor.monitor.requests_refused == before + 1


def test_cli_options(monkeypatch: Any) -> None:
    args = parser().parse_args(["--rate-hz", "100", "--timeout-imu-s", "0.05", "--expect-planner"])
    assert args.rate_hz == 100 and args.timeout_imu_s == 0.05 and args.expect_planner
