"""controller: tracks the selected trajectory under the envelope (S6; DESIGN §1).

Reads ``plan/trajectory`` (or follows the racing line when ``--reference raceline``), the
ego state (``state/ego``, or ``sim/ground_truth`` with ``--state-source ground_truth``),
``wm/envelope`` (E0 from the car's parameters until one arrives) and ``safety/mode``;
publishes ``control/command`` and ``control/diagnostics`` at ``--rate-hz``. The track comes
from the ``sim/track`` queryable.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

from racing.control import ControlLoop, ControlLoopSettings, EgoSample, line_points
from racing.planning import RacelineSettings, racing_line
from racing.vehicle import Envelope
from racing.world_model.bundle import agent_envelope
from schemas import EgoState, GroundTruth, SafetyMode, Trajectory
from schemas import Envelope as EnvelopeMsg
from services.runtime import Node, add_fleet_args, run_node, setup_logging
from services.runtime.settings import add_settings_args, settings_from_args
from services.runtime.tracks import query_track

__all__ = ["ControllerNode", "ControllerSettings", "main", "parser"]


@dataclass(frozen=True)
class ControllerSettings:
    rate_hz: float = 50.0  # [Hz] control/command rate (50–100)
    diagnostics_every: int = 1  # [-] control/diagnostics every N cycles (and at a change)
    reference: Literal["trajectory", "raceline"] = "trajectory"  # what to track
    state_source: Literal["estimate", "ground_truth"] = "estimate"  # state/ego or sim truth
    track_timeout_s: float = 0.5  # [s] wait per sim/track query
    jump_reset_m: float = 5.0  # [m] a state that jumps this far resets the warm start
    # the racing line is planned under ρ_line ⊙ E0, inside the controller's envelope E_t,
    # so that tracking errors have room before the car is at its limit (S7.1: start
    # conservative and let exploration widen it)
    line_rho_dec: float = 0.85  # [-] braking limits scale for the racing line's speed profile
    line_rho_acc: float = 0.85  # [-] acceleration limits scale
    line_rho_y: float = 0.85  # [-] lateral limits scale
    line_margin: float = 0.5  # [m] the racing line keeps this much beyond half the car's width
    models: str = ""  # bundle whose ρ_e ⊙ E0 the controller starts with ("": models/world_model)

    def __post_init__(self) -> None:
        if not 1.0 <= self.rate_hz <= 500.0:
            raise ValueError(f"rate_hz must be in [1, 500], got {self.rate_hz}")
        if self.diagnostics_every < 1:
            raise ValueError(f"diagnostics_every must be >= 1, got {self.diagnostics_every}")


class ControllerNode(Node):
    name = "controller"

    def __init__(self, settings: ControllerSettings, loop: ControlLoopSettings, **kw: Any) -> None:
        super().__init__(variant=loop.controller, **kw)
        self.settings, self.loop_settings = settings, loop
        self.loop: ControlLoop | None = None
        self.ready = False
        self._last_xy: tuple[float, float] | None = None
        self.cmd_out = self.publisher("control/command")
        self.diag_out = self.publisher("control/diagnostics")
        self._cycle = 0
        self._last_diag: tuple[str, str, tuple[str, ...]] | None = None
        if settings.state_source == "ground_truth":
            self.subscribe("sim/ground_truth", self.on_truth)
        else:
            self.subscribe("state/ego", self.on_ego)
        if settings.reference == "trajectory":
            self.subscribe("plan/trajectory", self.on_trajectory)
        self.subscribe("wm/envelope", self.on_envelope)
        self.subscribe("safety/mode", self.on_mode)
        self.timer(settings.rate_hz, self.tick, main=True)

    # ---- set-up -------------------------------------------------------------------------------
    def _ensure_loop(self) -> ControlLoop | None:
        if self.loop is not None:
            return self.loop
        track = query_track(self, timeout=self.settings.track_timeout_s)
        if track is None:
            self.log.warning("no answer on sim/track yet; braking until the track is known")
            return None
        st = self.settings
        E_t = agent_envelope(st.models)
        line = None
        if st.reference == "raceline":
            d, a, y = E_t.rho_e
            E_line = E_t.scaled(rho_e=(d * st.line_rho_dec, a * st.line_rho_acc, y * st.line_rho_y))
            plan = RacelineSettings(use_nominal=False, margin=st.line_margin)
            line = line_points(racing_line(track, E_line, plan))
        self.loop = ControlLoop(track, E_t, settings=self.loop_settings, racing_line=line)
        self.log.info(
            "tracking on %s with %s (%s reference)",
            track.name,
            self.loop_settings.controller,
            self.settings.reference,
        )
        self.ready = True
        return self.loop

    # ---- inputs -------------------------------------------------------------------------------
    def _state(self, ego: EgoSample) -> None:
        if self.loop is None:
            return
        if self._last_xy is not None:
            jump = math.hypot(ego.x - self._last_xy[0], ego.y - self._last_xy[1])
            if jump > self.settings.jump_reset_m:
                self.log.info("state jumped %.0f m: resetting the controller", jump)
                self.loop.reset()
        self._last_xy = (ego.x, ego.y)
        self.loop.on_state(ego)

    def on_truth(self, msg: GroundTruth) -> None:
        e = msg.ego
        self._state(EgoSample(msg.header.stamp, e.x, e.y, e.psi, e.vx, e.vy, e.r, e.a_x, e.a_y))

    def on_ego(self, msg: EgoState) -> None:
        if msg.valid:
            self._state(
                EgoSample(
                    msg.header.stamp, msg.x, msg.y, msg.psi, msg.vx, msg.vy, msg.r, msg.a_x, msg.a_y
                )
            )

    def on_trajectory(self, msg: Trajectory) -> None:
        if self.loop is not None:
            self.loop.on_trajectory(msg, self.now())

    def on_envelope(self, msg: EnvelopeMsg) -> None:
        if self.loop is None:
            return
        try:
            self.loop.on_envelope(Envelope.from_message(msg))
        except ValueError as exc:
            self.log.warning("ignored an invalid envelope: %s", exc)

    def on_mode(self, msg: SafetyMode) -> None:
        if self.loop is not None:
            self.loop.on_mode(msg.mode)

    # ---- the cycle -----------------------------------------------------------------------------
    def tick(self) -> None:
        loop = self._ensure_loop()
        if loop is None:
            return
        t = self.now()  # the cycle's time: u_t is computed for the state at t
        cmd, diag = loop.step(t)
        self.record_loop("solve", diag.solve_ms)
        self.cmd_out.put(cmd, stamp=t)
        # every N-th cycle's figures, and any cycle whose status or stale inputs changed
        what = (diag.controller, diag.status.value, tuple(diag.stale))
        due = self._cycle % self.settings.diagnostics_every == 0 or what != self._last_diag
        if due and self.diag_out.observed:
            self.diag_out.put(diag, stamp=t)
        self._cycle += 1
        self._last_diag = what


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="limitrace run controller", description=__doc__)
    add_settings_args(p, ControllerSettings, title="service")
    add_settings_args(p, ControlLoopSettings, title="control loop")
    add_fleet_args(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    setup_logging(args.log_level)
    node = ControllerNode(
        settings_from_args(ControllerSettings, args),
        settings_from_args(ControlLoopSettings, args),
        car=args.car,
        instance=args.instance,
        seed=args.seed,
    )
    return run_node(node, args)
