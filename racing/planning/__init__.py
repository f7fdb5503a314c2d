"""Planning (S5): the racing line, the per-cycle speed plan, candidates, scoring and the planner.

    from racing.planning import racing_line, make_planner

    line = racing_line(track, envelope)           # cached per track, settings and E0
    line.lap_time, line.at(s).v, line.to_array()  # (N, 7): s, x, y, psi, kappa, v, a_x

Public surface::

    racing_line, RacingLine, RacingLineSample, SpeedProfile, speed_profile,
    raceline_cache_dir, clear_memory_cache         the racing line and its lap speed (raceline)
    RacelineSettings, RacelineError, LineGeometry, MinCurvatureResult, min_curvature_offsets,
    line_from_offsets                              the minimum-curvature QP (min_curvature)
    PLANNERS, make_planner, PlanResult             the planner variants by name (planner)
    ReferenceLine                                  what the controller tracks (decision)
    PredictedFutures                               the world model's futures, scored (scoring)

Formulation, settings and the per-circuit table: ``docs/raceline.md``; the planner:
``docs/planner.md``.
"""

from __future__ import annotations

from racing.planning.decision import ReferenceLine
from racing.planning.min_curvature import (
    LineGeometry,
    MinCurvatureResult,
    RacelineError,
    RacelineSettings,
    line_from_offsets,
    min_curvature_offsets,
)
from racing.planning.planner import PLANNERS, PlannerSettings, PlanResult, make_planner
from racing.planning.raceline import (
    RacingLine,
    RacingLineSample,
    SpeedProfile,
    clear_memory_cache,
    raceline_cache_dir,
    racing_line,
    speed_profile,
)
from racing.planning.scoring import PredictedFutures

__all__ = [
    "PLANNERS",
    "LineGeometry",
    "MinCurvatureResult",
    "PlanResult",
    "PlannerSettings",
    "PredictedFutures",
    "RacelineError",
    "RacelineSettings",
    "RacingLine",
    "RacingLineSample",
    "ReferenceLine",
    "SpeedProfile",
    "clear_memory_cache",
    "line_from_offsets",
    "make_planner",
    "min_curvature_offsets",
    "raceline_cache_dir",
    "racing_line",
    "speed_profile",
]
