"""Planner messages: candidates with score parts (S5.5) and the selected trajectory."""

from __future__ import annotations

from pydantic import Field

from .base import Message, NDArray

__all__ = ["TRAJECTORY_COLUMNS", "Candidates", "Trajectory"]

#: column layout of trajectory arrays (H, 9)
TRAJECTORY_COLUMNS = ("t", "x", "y", "psi", "v", "a_x", "kappa", "s", "l")


class Trajectory(Message):
    """The selected trajectory τ_t* (S5, S6): what the controller tracks.

    ``points`` columns are :data:`TRAJECTORY_COLUMNS`: time from ``header.stamp``
    [s], world x, y [m], heading [rad], speed [m/s], longitudinal acceleration
    [m/s²], path curvature [1/m], Frenet s, l [m].
    """

    points: NDArray = Field(description="(H, 9) t, x, y, psi, v, a_x, kappa, s, l")
    candidate: int = -1  # index in the candidates message, -1 if none (e.g. racing line)
    planner: str = ""  # variant that produced it
    fallback: bool = False  # True when every candidate was rejected (S5.5)
    speed_limit: float | None = None  # [m/s] limit applied (Degradation)


class Candidates(Message):
    """All K candidates of one cycle with their score parts (S5.5)."""

    points: NDArray = Field(description="(K, H, 9) as Trajectory.points")
    score: NDArray = Field(description="(K,) S = S_safety + S_speed − S_violation")
    s_safety: NDArray = Field(description="(K,) eq. supp_safety_score")
    s_speed: NDArray = Field(description="(K,) eq. supp_score_speed")
    s_violation: NDArray = Field(description="(K,) eq. supp_limit_violation_penalty")
    rho_track: NDArray = Field(description="(K,) eq. supp_track_risk [m]")
    rho_opponent: NDArray = Field(description="(K,) eq. supp_opponent_risk [m²]")
    eta_lim_max: NDArray = Field(description="(K,) eq. supp_future_limit_utilization")
    rejected: NDArray = Field(description="(K,) bool")
    reasons: list[str] = Field(default_factory=list)  # (K,) "" or why it was rejected
    selected: int
    fallback: bool = False
    decision: NDArray | None = Field(default=None, description="(2,) ξ_d = [v_d, l_d]")
    opponent_futures: NDArray | None = Field(
        default=None, description="(J, H+1, 2) predicted opponent s, l for the selected candidate"
    )
    cycle_ms: float = 0.0  # [ms]
    planner: str = ""
