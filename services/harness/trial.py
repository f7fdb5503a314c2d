"""One seeded interaction scenario (S8.3) with the decision stack in the loop, on LocalBus:
the trial that ``limitrace bench scenarios`` runs hundreds of, and that the planner's tests
and the shared scenario fixture run once.

The planner variant under test, the world model (E_t for everyone, futures for the
``world_model`` planner) and the controller tracking the planner's trajectory.
``perception="ground_truth"`` gives the stack the true ego state and opponents (a
:class:`~services.harness.stack.TruthRelay`); ``"stack"`` runs the localizer and the
LiDAR/radar perception instead.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from racing.track import DEFAULT_TRACK
from services.harness.stack import Stack, TruthRelay

__all__ = ["FIELDS", "TrialSettings", "run_trial"]

#: the columns of a trial's row, in the order of the benchmark's CSV
FIELDS = (
    "seed", "planner", "track", "perception", "status", "reason", "t_s", "distance_m",
    "v_avg_mps", "v_max_mps", "overtakes", "overtaken", "reachable", "free_v_avg_mps",
    "min_gap_m", "fallbacks", "wm_errors", "cycle_p50_ms", "cycle_p95_ms", "wall_s",
)  # fmt: skip


def _truth_sensors() -> Any:
    from racing.sim import SensorSettings

    off = 1e-9  # [Hz] one sample at the start of an episode, then none
    return SensorSettings(
        imu_hz=off,
        gnss_hz=off,
        heading_hz=off,
        lidar_pose_hz=off,
        wheels_hz=off,
        optical_hz=off,
        point_clouds=False,
    )


def _free_run(sim: Any, track: Any) -> Any:
    """The free-run counterfactual of the simulator's scenario (racing.sim.free_run): the
    ego alone on the racing line's profile under E0, the opponents reacting to it."""
    from racing.planning import ReferenceLine, racing_line
    from racing.sim.free_run import free_run
    from racing.vehicle import car_envelope

    e0 = car_envelope()
    ref = ReferenceLine(racing_line(track, e0), track)
    return free_run(
        track,
        sim.scenario,
        ref.v,
        ref.l,
        e0,
        opponents=sim.settings.opponents,
        clear_m=sim.settings.ego_length + 1.0,
    )


@dataclass(frozen=True)
class TrialSettings:
    planner: str = "world_model_rule"
    candidates: str = "geometric"  # delta planner: geometric | learned
    track: str = DEFAULT_TRACK
    perception: str = "ground_truth"  # ground_truth | stack
    models: str = ""  # world-model bundle ("": the shipped one)
    max_sim_s: float = 25.0  # [s] a trial stops here even if the episode did not end


def run_trial(
    seed: int,
    st: TrialSettings,
    *,
    on_planner: Callable[[Any], None] | None = None,
    on_cycle: Callable[..., None] | None = None,
    extra: Sequence[Any] = (),
) -> dict[str, Any]:
    """One scenario ``seed`` with the stack in the loop; returns its CSV row.

    ``on_planner(planner)`` sees the planner once built, ``on_cycle(w, envelope, result)``
    every planning cycle (the policy recorder's hooks); ``extra`` are further nodes on the
    trial's bus (a tape of the truth, for the refinement loop's world-model data)."""
    from racing.control import ControlLoopSettings
    from racing.sim import SimSettings, Simulator
    from racing.track import load_track
    from schemas import EpisodeStatus
    from services.nodes.controller import ControllerNode, ControllerSettings
    from services.nodes.planner import PlannerNode, PlannerServiceSettings
    from services.nodes.sim_bridge import SimBridge, SimBridgeSettings
    from services.nodes.world_model.node import WorldModelNode, WorldModelServiceSettings
    from services.runtime import Node

    wall0 = time.perf_counter()
    track = load_track(st.track)
    stack = st.perception == "stack"
    sim = SimBridge(
        SimBridgeSettings(track=st.track, scenario_seed=seed, point_clouds=stack, truth_hz=100.0)
    )
    nodes: list[Node] = []
    if stack:
        from racing.estimation import LocalizerSettings
        from racing.perception import PerceptionSettings
        from services.nodes.localizer import LocalizerNode, LocalizerServiceSettings
        from services.nodes.perception import PerceptionNode, PerceptionServiceSettings

        nodes += [
            LocalizerNode(LocalizerServiceSettings(), LocalizerSettings()),
            PerceptionNode(PerceptionServiceSettings(), PerceptionSettings()),
        ]
    else:
        # the truth relay stands in for localizer and perception: of the sensor suite only
        # the tire temperatures are read (the world model's ψ(T̄)); the IMU, GNSS, heading,
        # LiDAR-pose, wheel and optical samples nobody subscribes to are not simulated
        sim.sim = Simulator(sim.track, SimSettings(sensors=_truth_sensors()))
        nodes.append(TruthRelay())
    planner = PlannerNode(
        PlannerServiceSettings(planner=st.planner, candidates=st.candidates, models=st.models),
        track=track,
    )
    planner.on_planner, planner.on_cycle = on_planner, on_cycle
    nodes += [
        WorldModelNode(WorldModelServiceSettings(models=st.models, http_port=0), track=track),
        planner,
        ControllerNode(
            ControllerSettings(
                reference="trajectory",
                state_source="estimate" if stack else "ground_truth",
                models=st.models,
            ),
            ControlLoopSettings(),
        ),
    ]
    run = Stack(sim, *nodes, *extra, seed=seed)
    first: int | None = None

    def ended() -> bool:
        nonlocal first
        ep = sim.sim
        if first is None and ep.status == EpisodeStatus.running:
            first = ep.episode_id
        return first is not None and (ep.episode_id != first or ep.status != EpisodeStatus.running)

    run.run(until=ended, max_s=st.max_sim_s, step_s=0.5)
    m = dict(sim.sim.metrics)
    status = sim.sim.status.value if first is not None else "idle"
    free = _free_run(sim.sim, track) if first is not None else None
    reachable = free.reachable if free is not None else 0
    free_v = free.v_avg(m.get("distance_m", 0.0)) if free is not None else math.nan
    cyc = np.asarray(planner.cycle_ms) if planner.cycle_ms else np.zeros(1)
    return {
        "seed": seed, "planner": st.planner, "track": st.track, "perception": st.perception,
        "status": status, "reason": sim.sim.reason, "t_s": round(sim.sim.episode_t, 3),
        "distance_m": round(m.get("distance_m", 0.0), 2),
        "v_avg_mps": round(m.get("v_avg_mps", 0.0), 3),
        "v_max_mps": round(m.get("v_max_mps", 0.0), 3),
        "overtakes": int(m.get("overtakes", 0)), "overtaken": int(m.get("overtaken", 0)),
        "reachable": reachable, "free_v_avg_mps": round(free_v, 3),
        "min_gap_m": round(m.get("min_gap_m", math.nan), 3),
        "fallbacks": planner.fallbacks, "wm_errors": planner.wm_errors,
        "cycle_p50_ms": round(float(np.percentile(cyc, 50)), 2),
        "cycle_p95_ms": round(float(np.percentile(cyc, 95)), 2),
        "wall_s": round(time.perf_counter() - wall0, 2),
    }  # fmt: skip
