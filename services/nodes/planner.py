"""planner: future-aware trajectory selection (S5; DESIGN §1).

Reads ``state/ego``, ``state/objects``, ``wm/envelope`` and ``safety/mode``; every cycle
(10 Hz) it builds the 36 candidates around the decision's reference, asks the world model for
their parallel futures with one ``wm/rollout`` query (the world-model variants), scores
them (S5.5) and publishes ``plan/candidates`` (all of them, with score parts, rejection
reasons and the selected index) and ``plan/trajectory`` (the selected one) for the
controller. ``--planner`` picks the variant (``racing.planning.PLANNERS``: ``world_model``,
``world_model_rule``, ``no_world_model`` (the S10.1 ablation), ``rule``, ``bc``, ``sac``).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from racing.planning import (
    PLANNERS,
    PlannerSettings,
    PlanResult,
    PredictedFutures,
    ReferenceLine,
    make_planner,
    racing_line,
)
from racing.track import Track
from racing.vehicle import Envelope
from racing.world_model import WorldState, opponents_from_objects, steady_history
from racing.world_model.bundle import agent_envelope
from schemas import (
    Candidates,
    EgoState,
    Mode,
    RolloutRequest,
    SafetyMode,
    TrackedObjects,
    Trajectory,
)
from schemas import Envelope as EnvelopeMsg
from services.runtime import Node, add_fleet_args, run_node, setup_logging
from services.runtime.settings import add_settings_args, settings_from_args
from services.runtime.tracks import query_track

__all__ = ["PlannerNode", "PlannerServiceSettings", "main", "parser"]


@dataclass(frozen=True)
class PlannerServiceSettings:
    planner: str = "world_model_rule"  # variant (racing.planning.PLANNERS), as compose
    candidates: str = "geometric"  # delta planner (S5.2): geometric manifold | learned φ
    rate_hz: float = 10.0  # [Hz] planning cycle
    rollout_timeout_s: float = 0.2  # [s] wait for the world model's futures
    stale_s: float = 0.3  # [s] an ego state older than this is not planned from
    track_timeout_s: float = 0.5  # [s] wait per sim/track query
    models: str = ""  # bundle whose ρ_e ⊙ E0 plans the reference line ("": models/world_model)

    def __post_init__(self) -> None:
        if self.planner not in PLANNERS:
            raise ValueError(f"unknown planner {self.planner!r}; known: {', '.join(PLANNERS)}")
        if self.candidates not in ("geometric", "learned"):
            raise ValueError(f"candidates must be geometric or learned, not {self.candidates!r}")
        if not 1.0 <= self.rate_hz <= 50.0:
            raise ValueError(f"rate_hz must be in [1, 50], got {self.rate_hz}")


class PlannerNode(Node):
    name = "planner"

    def __init__(
        self, settings: PlannerServiceSettings, *, track: Track | None = None, **kw: Any
    ) -> None:
        super().__init__(variant=settings.planner, **kw)
        self.settings = settings
        self._track = track
        self.planner: Any = None
        self.envelope: Envelope = agent_envelope(settings.models)
        self.mode = Mode.emergency_stop  # until the safety monitor says otherwise
        self.ego: EgoState | None = None
        self.objects: TrackedObjects | None = None
        self.cycle_ms: list[float] = []
        self.fallbacks = 0  # cycles in which every candidate was rejected
        self.wm_errors = 0  # cycles whose wm/rollout query got no reply (an error or late)
        self.ready = False
        # in-process hooks (the recording harness): the planner once built, every cycle
        self.on_planner: Callable[[Any], None] | None = None
        self.on_cycle: Callable[[WorldState, Envelope, PlanResult], None] | None = None
        self.traj_out = self.publisher("plan/trajectory")
        self.cand_out = self.publisher("plan/candidates")
        self.subscribe("state/ego", self.on_ego)
        self.subscribe("state/objects", self.on_objects)
        self.subscribe("wm/envelope", self.on_envelope)
        self.subscribe("safety/mode", self.on_mode)
        self.timer(settings.rate_hz, self.tick, main=True)
        self._no_safety = True

    # ---- set-up -----------------------------------------------------------------------------
    def _ensure(self) -> Any:
        if self.planner is not None:
            return self.planner
        track = self._track or query_track(self, timeout=self.settings.track_timeout_s)
        if track is None:
            self.log.warning("no answer on sim/track yet")
            return None
        self.track = track
        reference = ReferenceLine(racing_line(track, agent_envelope(self.settings.models)), track)
        fn = self._futures if PLANNERS[self.settings.planner].world_model else None
        self.planner = make_planner(
            self.settings.planner,
            track,
            reference,
            futures_fn=fn,
            settings=PlannerSettings(delta=self.settings.candidates),
        )
        if self.on_planner is not None:
            self.on_planner(self.planner)
        self.log.info(
            "planning on %s with the %s planner, %s candidates",
            track.name,
            self.settings.planner,
            self.settings.candidates,
        )
        return self.planner

    # ---- inputs -----------------------------------------------------------------------------
    def on_ego(self, msg: EgoState) -> None:
        if msg.valid:
            self.ego = msg

    def on_objects(self, msg: TrackedObjects) -> None:
        self.objects = msg

    def on_envelope(self, msg: EnvelopeMsg) -> None:
        try:
            self.envelope = Envelope.from_message(msg)
        except ValueError as exc:
            self.log.warning("ignored an invalid envelope: %s", exc)

    def on_mode(self, msg: SafetyMode) -> None:
        self._no_safety = False
        if self.mode != msg.mode and self.planner is not None and msg.mode == Mode.normal:
            self.planner.reset()
        self.mode = msg.mode

    # ---- the cycle ----------------------------------------------------------------------------
    def _world(self, ego: EgoState) -> WorldState:
        xh, uh = steady_history(ego, 2, 0.1)
        if self.objects is not None:
            opp, ids = opponents_from_objects(self.objects, ego.psi, self.track)
        else:
            opp, ids = np.zeros((0, 4)), np.zeros(0, dtype=np.int64)
        return WorldState(xh, uh, (ego.s, ego.l), opp, ids)

    def _futures(self, w: WorldState, candidates: np.ndarray, dt: float) -> PredictedFutures:
        assert self.ego is not None
        req = RolloutRequest(
            ego=self.ego,
            objects=self.objects or TrackedObjects(),
            dt=dt,
            candidates=np.asarray(candidates, dtype=np.float64),
        )
        reply = self.query("wm/rollout", req, timeout=self.settings.rollout_timeout_s)
        if reply is None:
            raise TimeoutError("no wm/rollout reply")
        return PredictedFutures.from_reply(reply)

    def tick(self) -> None:
        planner = self._ensure()
        ego = self.ego
        if planner is None or ego is None or self.now() - ego.header.stamp > self.settings.stale_s:
            return
        t0 = time.perf_counter()
        w = self._world(ego)
        mode = Mode.normal if self._no_safety else self.mode
        try:
            result = planner.plan(w, self.envelope, mode=mode)
        except TimeoutError as exc:
            self.wm_errors += 1
            self.log.warning("%s: braking along the hold path this cycle", exc)
            result = planner.plan(w, self.envelope, mode=Mode.emergency_stop)
        ms = (time.perf_counter() - t0) * 1e3
        if self.on_cycle is not None:
            self.on_cycle(w, self.envelope, result)
        self.cycle_ms.append(ms)
        self.record_loop("cycle", ms)
        self.fallbacks += int(result.fallback)
        self._publish(result, ego.header.stamp, ms)
        self.ready = True

    def _publish(self, r: PlanResult, stamp: float, ms: float) -> None:
        sc = r.scores
        if self.cand_out.observed:  # 82 kB a cycle, for the dashboard
            self.cand_out.put(
                Candidates(
                    points=r.candidates,
                    score=sc.score,
                    s_safety=sc.s_safety,
                    s_speed=sc.s_speed,
                    s_violation=sc.s_violation,
                    rho_track=sc.rho_track,
                    rho_opponent=sc.rho_opponent,
                    eta_lim_max=sc.eta_lim_max,
                    rejected=sc.rejected,
                    reasons=list(sc.reasons),
                    selected=sc.selected,
                    fallback=sc.fallback,
                    decision=r.decision.xi,
                    opponent_futures=r.opponent_futures,
                    cycle_ms=ms,
                    planner=r.planner,
                ),
                stamp=stamp,
            )
        self.traj_out.put(
            Trajectory(
                points=r.trajectory,
                candidate=sc.selected,
                planner=r.planner + (f" (fallback: {sc.fallback_reason})" if sc.fallback else ""),
                fallback=sc.fallback,
                speed_limit=r.speed_limit,
            ),
            stamp=stamp,
        )


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="limitrace run planner", description=__doc__)
    add_settings_args(p, PlannerServiceSettings, title="service")
    add_fleet_args(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    setup_logging(args.log_level)
    node = PlannerNode(
        settings_from_args(PlannerServiceSettings, args),
        instance=args.instance,
        car=args.car,
        seed=args.seed,
    )
    return run_node(node, args)
