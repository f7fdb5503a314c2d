"""The outcome metrics of a set of trial rows (``services.harness.trial.FIELDS``): rates with
Wilson intervals, safe mileage, speed, overtakes, racing success and collision per
interaction, as ``limitrace bench scenarios`` tables them and ``limitrace refine`` tracks
them (their definitions are in ``benchmarks/scenarios.py``'s docstring).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["INTERACTION_GAP_M", "OUTCOMES", "RACING_PACE", "summarize", "wilson"]

OUTCOMES = ("success", "collision", "boundary", "instability")
RACING_PACE = 0.75  # [-] a racing success keeps this fraction of the free run's average speed
INTERACTION_GAP_M = 30.0  # [m] a trial with an opponent this close (body to body) interacted


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a proportion k / n (95 % for z = 1.96)."""
    if n == 0:
        return (math.nan, math.nan)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def summarize(rows: list[dict[str, Any]]) -> dict[str, float]:
    """Rates (with 95 % intervals), safe mileage, speed and overtakes of finished trials."""
    n = len(rows)
    out: dict[str, float] = {"trials": n}
    for o in OUTCOMES:
        k = sum(r["status"] == o for r in rows)
        lo, hi = wilson(k, n)
        key = "success_rate" if o == "success" else f"{o}_rate"
        out.update({key: k / n if n else math.nan, f"{key}_ci_lo": lo, f"{key}_ci_hi": hi})
    dist_km = sum(float(r["distance_m"]) for r in rows) / 1000.0
    incidents = sum(r["status"] in OUTCOMES[1:] for r in rows)
    out["distance_km"] = dist_km
    out["safe_mileage_km"] = dist_km / max(1, incidents)
    t = sum(float(r["t_s"]) for r in rows)
    out["v_avg_mps"] = (
        sum(float(r["v_avg_mps"]) * float(r["t_s"]) for r in rows) / t if t else math.nan
    )
    out["overtakes_per_km"] = sum(int(r["overtakes"]) for r in rows) / dist_km if dist_km else 0.0
    # racing success: a success at ≥ RACING_PACE of the free run's average over the same track
    racing = sum(
        r["status"] == "success"
        and float(r["v_avg_mps"]) >= RACING_PACE * float(r["free_v_avg_mps"])
        for r in rows
    )
    lo, hi = wilson(racing, n)
    out.update(
        racing_success_rate=racing / n if n else math.nan,
        racing_success_rate_ci_lo=lo,
        racing_success_rate_ci_hi=hi,
    )
    reachable = sum(int(r["reachable"]) for r in rows)
    out["reachable_overtakes"] = reachable
    out["overtake_conversion"] = (
        sum(int(r["overtakes"]) for r in rows) / reachable if reachable else math.nan
    )
    met = [r for r in rows if float(r["min_gap_m"]) < INTERACTION_GAP_M]
    out["interactions"] = len(met)
    out["collision_per_interaction"] = (
        sum(r["status"] == "collision" for r in met) / len(met) if met else math.nan
    )
    out["wm_errors"] = sum(int(r.get("wm_errors") or 0) for r in rows)
    out["planner_cycle_p95_ms"] = float(np.median([float(r["cycle_p95_ms"]) for r in rows]))
    out["trial_wall_s_median"] = float(np.median([float(r["wall_s"]) for r in rows]))
    return out
