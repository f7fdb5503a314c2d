"""Flying laps on LocalBus: the sim_bridge in free practice and the controller node tracking
the racing line from ground-truth state, exactly the nodes of the fleet, with a record of
every controller cycle. ``limitrace bench lap`` measures them; ``limitrace refine`` deploys
the agent's envelope on them and checks its limit use.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from racing.track import DEFAULT_TRACK
from schemas import ControlCommand, ControlDiagnostics, Episode, SimCommand

if TYPE_CHECKING:  # the stack is imported when laps run
    from services.harness.stack import Tape
    from services.nodes.controller import ControllerNode
    from services.nodes.sim_bridge import SimBridge

__all__ = ["LapRecord", "lap_recorder", "run_laps"]


@dataclass
class LapRecord:
    """Everything the benchmark keeps from a run, one row per controller cycle."""

    t: list[float] = field(default_factory=list)
    s: list[float] = field(default_factory=list)
    vx: list[float] = field(default_factory=list)
    a_x: list[float] = field(default_factory=list)
    a_y: list[float] = field(default_factory=list)
    e_y: list[float] = field(default_factory=list)
    e_v: list[float] = field(default_factory=list)
    r_err: list[float] = field(default_factory=list)
    r: list[float] = field(default_factory=list)  # [rad/s] the plant's yaw rate
    delta: list[float] = field(default_factory=list)  # [rad] the plant's road-wheel angle
    eta_env: list[float] = field(default_factory=list)
    solve_ms: list[float] = field(default_factory=list)
    slip_ratio: list[tuple[float, ...]] = field(default_factory=list)  # (4,) fl fr rl rr [-]
    slip_angle: list[tuple[float, ...]] = field(default_factory=list)  # (4,) [rad]
    episodes: list[Episode] = field(default_factory=list)
    truth: list[Any] = field(default_factory=list)  # every sim/ground_truth (keep_truth)
    commands: list[tuple[float, float, float]] = field(default_factory=list)  # t, a_x, δ


def lap_recorder(
    rec: LapRecord, plant: Callable[[], Any] | None = None, *, keep_truth: bool = False
) -> Tape:
    """A tape that joins each diagnostics message with the newest truth before it and, where
    ``plant()`` gives the simulator's last step (``VehicleStepResult``), its tire slips; with
    ``keep_truth`` also every truth message and command (training data for the world model)."""
    from services.harness.stack import Tape

    def on_diag(d: ControlDiagnostics) -> None:
        tr = tape.last("sim/ground_truth")
        step = plant() if plant is not None else None
        if tr is None or (plant is not None and step is None):
            return
        if step is not None:
            rec.slip_ratio.append(tuple(step.s_x))
            rec.slip_angle.append(tuple(step.alpha))
        rec.t.append(d.header.stamp)
        rec.s.append(tr.ego.s)
        rec.vx.append(tr.ego.vx)
        rec.a_x.append(tr.ego.a_x)
        rec.a_y.append(tr.ego.a_y)
        rec.e_y.append(d.e_y)
        rec.e_v.append(d.e_v)
        rec.r_err.append(d.yaw_rate_err)
        rec.r.append(tr.ego.r)
        rec.delta.append(tr.ego.delta)
        rec.eta_env.append(d.eta_env)
        rec.solve_ms.append(d.solve_ms)

    def on_command(c: ControlCommand) -> None:
        rec.commands.append((c.header.stamp, c.a_x, c.delta))

    on: dict[str, Callable[[Any], None]] = {
        "control/diagnostics": on_diag,
        "sim/episode": rec.episodes.append,
    }
    if keep_truth:
        on |= {"sim/ground_truth": rec.truth.append, "control/command": on_command}
    tape = Tape(latest=("sim/ground_truth",), on=on)
    return tape


def run_laps(
    controller: str,
    laps: int,
    *,
    track: str = DEFAULT_TRACK,
    rate_hz: float = 50.0,
    max_s: float = 600.0,
    keep_truth: bool = False,
    **overrides: Any,
) -> tuple[LapRecord, list[float], SimBridge, ControllerNode]:
    """Run out-lap + ``laps`` on LocalBus; returns the record, lap times, and the nodes.
    ``overrides`` are ControllerSettings fields (e.g. the racing line's ρ_e, the bundle whose
    envelope the car drives under); ``keep_truth`` as :func:`lap_recorder`."""
    from racing.control import ControlLoopSettings
    from services.harness.stack import Stack
    from services.nodes.controller import ControllerNode, ControllerSettings
    from services.nodes.sim_bridge import SimBridge, SimBridgeSettings

    rec = LapRecord()
    sim = SimBridge(SimBridgeSettings(track=track, mode="idle", point_clouds=False, truth_hz=100.0))
    stack = Stack(
        sim,
        ControllerNode(
            ControllerSettings(
                rate_hz=rate_hz, reference="raceline", state_source="ground_truth", **overrides
            ),
            ControlLoopSettings(controller=controller),
        ),
        tape=lap_recorder(rec, lambda: sim.sim.last, keep_truth=keep_truth),
    )
    stack.control(SimCommand.practice, track=track)
    stack.run(until=lambda: sim.sim.done or len(sim.sim.laps) >= laps + 1, max_s=max_s, step_s=1.0)
    return rec, list(sim.sim.laps), sim, stack.node(ControllerNode)
