"""Seeded interaction scenarios and free practice (S8.3, "Experimental Platform and Validation").

A scenario places 2–4 opponents around the ego car on a random track segment: relative
longitudinal distance in [−50, 80] m (negative: behind), lateral offset ~ N(0, 2.5²) m kept
on track, an initial speed difference, a behaviour condition and a pace per opponent, plus
the road friction μ and the initial tire temperature. The same seed always gives the same
scenario. Free practice has no opponents and no horizon.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from racing.track import Track
from schemas import SensorFault

from .opponents import BEHAVIOURS, OpponentSettings, speed_profile

__all__ = ["OpponentSpec", "Scenario", "ScenarioSettings", "generate_scenario", "practice"]


@dataclass(frozen=True)
class OpponentSpec:
    ds: float  # [m] initial progress relative to the ego (positive: ahead)
    l: float  # [m] initial lateral offset  # noqa: E741
    v: float  # [m/s] initial speed
    pace: float  # [-] fraction of the speed profile it drives at
    line_l: float  # [m] preferred offset of its line
    behaviour: str  # one of BEHAVIOURS


@dataclass(frozen=True)
class Scenario:
    seed: int
    track: str
    kind: Literal["scenario", "practice"]
    s0: float  # [m] ego start progress
    l0: float  # [m] ego start offset
    v0: float  # [m/s] ego start speed
    mu: float  # [-] road friction
    tire_temp_c: float  # [°C] initial tire temperature
    horizon_s: float  # [s] inf for practice
    opponents: tuple[OpponentSpec, ...] = ()
    faults: tuple[SensorFault, ...] = ()
    degraded: tuple[tuple[float, float], ...] = ()  # [m] LiDAR-matching degraded stretches


@dataclass(frozen=True)
class ScenarioSettings:
    n_opponents: tuple[int, int] = (2, 4)  # [-] inclusive range
    ds_range: tuple[float, float] = (-50.0, 80.0)  # [m] opponent start relative to the ego
    sigma_l: float = 2.5  # [m] lateral offset spread
    dv_range: tuple[float, float] = (-10.0, 3.0)  # [m/s] opponent minus ego initial speed
    ego_speed_frac: tuple[float, float] = (0.6, 0.9)  # [-] of the profile at the start
    pace_range: tuple[float, float] = (0.82, 0.97)  # [-]
    mu_range: tuple[float, float] = (0.9, 1.05)  # [-]
    tire_temp_range: tuple[float, float] = (55.0, 95.0)  # [°C]
    min_gap_s: float = 9.0  # [m] no two cars start closer than this along the track ...
    min_gap_l: float = 2.6  # [m] ... unless this far apart laterally
    edge_margin: float = 1.5  # [m] start positions stay this far inside the edges
    horizon_s: float = 20.0  # [s]
    degraded_stretches: int = 2  # [-] LiDAR-matching degraded stretches per lap
    degraded_length_m: float = 120.0  # [m]
    behaviours: tuple[str, ...] = BEHAVIOURS


def _degraded(
    track: Track, rng: np.random.Generator, st: ScenarioSettings
) -> tuple[tuple[float, float], ...]:
    # map matching degrades on featureless straights: pick low-curvature places
    straight = np.flatnonzero(np.abs(track.kappa) < 2e-3)
    out = []
    for _ in range(st.degraded_stretches if straight.size else 0):
        s = float(track.s[rng.choice(straight)])
        out.append((s, min(s + st.degraded_length_m, track.L)))
    return tuple(sorted(out))


def generate_scenario(
    seed: int,
    track: Track,
    settings: ScenarioSettings | None = None,
    *,
    n_opponents: int | None = None,
) -> Scenario:
    """The scenario of ``seed`` on ``track`` (deterministic)."""
    st = settings or ScenarioSettings()
    rng = np.random.default_rng([seed, 20260])
    profile = speed_profile(track, OpponentSettings())
    n = (
        n_opponents
        if n_opponents is not None
        else int(rng.integers(st.n_opponents[0], st.n_opponents[1] + 1))
    )
    if n < 0:
        raise ValueError("n_opponents must be >= 0")

    def v_at(s: float) -> float:
        return float(profile[int((s % track.L) / track.ds) % profile.size])

    def lateral(s: float, sigma: float) -> float:
        smp = track.interp(s)
        lo, hi = -float(smp.w_right) + st.edge_margin, float(smp.w_left) - st.edge_margin
        return float(np.clip(rng.normal(0.0, sigma), lo, hi))

    s0 = float(rng.uniform(0.0, track.L))
    l0 = lateral(s0, 1.0)
    # the slowest point within the first 150 m bounds the start speed, so it can be driven
    ahead = min(v_at(s0 + d) for d in np.arange(0.0, 150.0, track.ds))
    v0 = float(rng.uniform(*st.ego_speed_frac) * ahead)
    placed = [(0.0, l0)]
    opponents = []
    for _ in range(n):
        for _attempt in range(200):
            ds = float(rng.uniform(*st.ds_range))
            l = lateral(s0 + ds, st.sigma_l)  # noqa: E741
            if all(abs(ds - d) >= st.min_gap_s or abs(l - q) >= st.min_gap_l for d, q in placed):
                break
        else:
            raise RuntimeError(f"seed {seed}: could not place {n} opponents without overlap")
        placed.append((ds, l))
        v = float(np.clip(v0 + rng.uniform(*st.dv_range), 5.0, v_at(s0 + ds)))
        opponents.append(
            OpponentSpec(
                ds=ds,
                l=l,
                v=v,
                pace=float(rng.uniform(*st.pace_range)),
                line_l=float(np.clip(l * 0.5, -2.0, 2.0)),
                behaviour=str(rng.choice(st.behaviours)),
            )
        )
    return Scenario(
        seed=seed,
        track=track.name,
        kind="scenario",
        s0=s0,
        l0=l0,
        v0=v0,
        mu=float(rng.uniform(*st.mu_range)),
        tire_temp_c=float(rng.uniform(*st.tire_temp_range)),
        horizon_s=st.horizon_s,
        opponents=tuple(opponents),
        degraded=_degraded(track, rng, st),
    )


def practice(
    track: Track, *, seed: int = 0, mu: float = 1.0, tire_temp_c: float = 80.0, v0: float = 20.0
) -> Scenario:
    """Free practice: the ego alone from the start line, laps and lap times, no horizon."""
    rng = np.random.default_rng([seed, 20261])
    return Scenario(
        seed=seed,
        track=track.name,
        kind="practice",
        s0=0.0,
        l0=0.0,
        v0=v0,
        mu=mu,
        tire_temp_c=tire_temp_c,
        horizon_s=math.inf,
        degraded=_degraded(track, rng, ScenarioSettings()),
    )
