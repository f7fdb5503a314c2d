"""The controller node on LocalBus with the simulator: commands at its rate; stale → brake."""

from __future__ import annotations

from racing.control import ControlLoopSettings
from schemas import ControlCommand, ControlDiagnostics, ControlStatus, SimCommand, SimControlRequest
from services.nodes.controller import ControllerNode, ControllerSettings
from services.nodes.echo import Echo
from services.nodes.sim_bridge import SimBridge, SimBridgeSettings
from services.runtime import LocalBus


def fleet(state_source: str) -> tuple[LocalBus, list[ControlCommand], list[ControlDiagnostics]]:
    bus = LocalBus()
    bus.add(SimBridge(SimBridgeSettings(mode="idle", point_clouds=False, truth_hz=100.0)))
    bus.add(
        ControllerNode(
            ControllerSettings(reference="raceline", state_source=state_source),  # type: ignore[arg-type]
            ControlLoopSettings(),
        )
    )
    cmds: list[ControlCommand] = []
    diags: list[ControlDiagnostics] = []
    sink = Echo([])
    sink.subscribe("control/command", cmds.append)
    sink.subscribe("control/diagnostics", diags.append)
    bus.add(sink)
    assert sink.query("sim/control", SimControlRequest(command=SimCommand.practice)).ok
    return bus, cmds, diags


def test_tracks_the_racing_line_at_its_rate() -> None:
    bus, cmds, diags = fleet("ground_truth")
    bus.run_until(4.0)
    assert 190 <= len(cmds) <= 201  # 50 Hz
    late = [d for d in diags if d.header.stamp > 0.1]
    assert all(d.status == ControlStatus.tracking for d in late)
    # the car starts on the centerline, up to 2 m off the racing line, and closes the gap
    assert max(abs(d.e_y) for d in diags if d.header.stamp > 3.0) < 0.5
    assert cmds[-1].a_x > 0  # accelerating out of the rolling start


def test_without_a_state_it_brakes_and_says_why() -> None:
    bus, cmds, diags = fleet("estimate")  # no localizer publishes state/ego
    bus.run_until(1.0)
    assert cmds and all(c.status == ControlStatus.stale_inputs and c.a_x < 0 for c in cmds)
    assert "state" in diags[-1].stale
