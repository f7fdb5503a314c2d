"""Synthetic inputs in the planner's shapes, for tests and benchmarks that need candidates
without running the planner: a fixed set of 36 Frenet candidates (the world model's
``wm/rollout`` input) and a fan of 36 scored candidates as ``plan/candidates`` (the
dashboard's input).
"""

from __future__ import annotations

import numpy as np

from racing.track import Track
from schemas import Candidates

__all__ = ["N_CAND_L", "N_CAND_V", "H", "K", "candidate_set", "fan_candidates"]

K, H = 36, 30  # the planner's candidates × steps
N_CAND_L, N_CAND_V = 6, 6  # 36 candidates: lateral targets × speed factors


def candidate_set(s0: float, l0: float, v0: float, H: int = 30, dt: float = 0.1) -> np.ndarray:
    """A fixed set of 36 candidates (K, H, 3): smooth lane changes to six lateral targets
    (−3 … +2 m from l0 in the first 2 s) × six speed factors (0.85 … 1.1 × v0)."""
    t = np.arange(1, H + 1) * dt
    blend = np.clip(t / 2.0, 0.0, 1.0)
    blend = blend * blend * (3.0 - 2.0 * blend)  # smoothstep
    out = []
    for dl in np.linspace(-3.0, 2.0, N_CAND_L):
        for f in np.linspace(0.85, 1.1, N_CAND_V):
            v = v0 + (f * v0 - v0) * blend
            s = s0 + np.cumsum(v) * dt
            out.append(np.stack((s, l0 + dl * blend, v), axis=-1))
    return np.asarray(out)


def fan_candidates(
    track: Track,
    s0: float,
    l0: float,
    v: float,
    t: float,
    *,
    score: np.ndarray,
    rejected: np.ndarray,
    futures: np.ndarray,
    planner: str,
) -> Candidates:
    """K × H candidates fanned ±4 m across the track from (s0, l0) [m] at speed v [m/s], the
    planner's shape; the best kept one is selected; ``futures`` (J, H+1, 2) [s, l]."""
    tt = 0.1 * np.arange(1, H + 1)
    s = s0 + v * tt
    pts = np.zeros((K, H, 9))
    for k in range(K):
        lk = l0 + (k / (K - 1) - 0.5) * 8.0 * tt / tt[-1]
        p = track.to_cartesian(s, lk)
        pts[k] = np.column_stack(
            [tt, p.x, p.y, p.psi, np.full(H, v), np.zeros(H), np.zeros(H), s, lk]
        )
    m = Candidates(
        points=pts, score=score, s_safety=score, s_speed=score, s_violation=np.zeros(K),
        rho_track=np.zeros(K), rho_opponent=np.zeros(K), eta_lim_max=np.full(K, 0.8),
        rejected=rejected, reasons=["track" if r else "" for r in rejected],
        selected=int(np.argmax(np.where(rejected, -np.inf, score))),
        opponent_futures=futures, planner=planner,
    )  # fmt: skip
    m.header.stamp = t
    return m
