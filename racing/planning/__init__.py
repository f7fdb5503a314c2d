"""Planning: the minimum-curvature racing line and its minimum-time speed profile.

    from racing.planning import racing_line

    line = racing_line(track, envelope)           # cached per track, settings and E0
    line.lap_time, line.at(s).v, line.to_array()  # (N, 7): s, x, y, psi, kappa, v, a_x

Formulation, settings and the per-circuit table: ``docs/raceline.md``. The names are
loaded from ``racing.planning.raceline`` on first use, so that
``python -m racing.planning.raceline`` runs the module only once.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from racing.planning.raceline import (
        LineGeometry,
        MinCurvatureResult,
        RacelineError,
        RacelineSettings,
        RacingLine,
        RacingLineSample,
        SpeedProfile,
        clear_memory_cache,
        line_from_offsets,
        min_curvature_offsets,
        raceline_cache_dir,
        racing_line,
        speed_profile,
    )

__all__ = [
    "LineGeometry",
    "MinCurvatureResult",
    "RacelineError",
    "RacelineSettings",
    "RacingLine",
    "RacingLineSample",
    "SpeedProfile",
    "clear_memory_cache",
    "line_from_offsets",
    "min_curvature_offsets",
    "raceline_cache_dir",
    "racing_line",
    "speed_profile",
]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from racing.planning import raceline

        return getattr(raceline, name)
    raise AttributeError(f"module 'racing.planning' has no attribute {name!r}")
