"""The equations of S9 as pure functions over plain values.

- S9.1, eq. supp_safety_dropout_logic: :func:`dropout_mode` from the availability flags
  s_IMU, s_GNSS, s_LiDAR, s_whl, s_Kis, with s_pos = s_GNSS ∨ s_LiDAR.
- S9.2, eq. supp_speed_consistency_emergency: the mismatches :func:`e_kw`, :func:`e_ke`
  and :func:`velocity_mode` from their windowed comparisons (:mod:`.window`).
- S9.3, eq. supp_residual_indicators: :func:`residual_magnitude` |r_i| and
  :func:`residual_indicators` D_res, C_Kis, C_GNSS, C_LiDAR; eq. supp_residual_based_mode:
  :func:`residual_mode`.
- S9.4: :func:`merge`, the most conservative mode.

|r_i| of a channel with several components (a position x, y; a velocity vx, vy) is the
Euclidean norm of its innovation: a position error of 1 m then reads 1 m whatever the
direction, where the largest absolute component would read 0.71 m at 45° to the world
axes, so one threshold in metres would mean different things at different headings.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from racing import geometry
from schemas import Mode

__all__ = [
    "ChannelTest",
    "CheckResult",
    "ResidualIndicators",
    "dropout_mode",
    "e_ke",
    "e_kw",
    "merge",
    "residual_indicators",
    "residual_magnitude",
    "residual_mode",
    "s_pos",
    "v_est",
    "v_whl",
    "velocity_mode",
]


@dataclass(frozen=True)
class CheckResult:
    """What one check says: its mode and why (human-readable, e.g. "dropout: wheels")."""

    mode: Mode = Mode.normal
    reasons: tuple[str, ...] = ()


def merge(*modes: Mode) -> Mode:
    """Mode_final = max_priority(Mode_dropout, Mode_velocity, Mode_residual, …) (S9.4).

    Priority Emergency stop > Degradation > Normal is the order of :class:`schemas.Mode`;
    with no modes the result is Normal.
    """
    return Mode(max(modes, default=Mode.normal))


def s_pos(s_gnss: bool, s_lidar: bool) -> bool:
    """s_pos = s_GNSS ∨ s_LiDAR: at least one absolute-position source is available (S9.1)."""
    return s_gnss or s_lidar


def dropout_mode(s_imu: bool, s_gnss: bool, s_lidar: bool, s_whl: bool, s_kis: bool) -> Mode:
    """The dropout-based mode of eq. supp_safety_dropout_logic (S9.1).

    Emergency stop if ¬s_IMU ∨ ¬s_pos ∨ ¬s_whl; otherwise (IMU, a position source and the
    wheel speeds present) Degradation if ¬s_Kis and Normal if s_Kis. The rows of the
    equation overlap where wheels are missing; the Emergency-stop row comes first.
    """
    if not (s_imu and s_pos(s_gnss, s_lidar) and s_whl):
        return Mode.emergency_stop
    return Mode.normal if s_kis else Mode.degradation


def v_whl(omega: npt.ArrayLike, radius: float) -> float:
    """v^whl [m/s]: the average front-wheel longitudinal speed (S9.2).

    ``omega`` (4,) wheel angular speeds [rad/s] ordered fl, fr, rl, rr; ``radius`` [m]
    the effective rolling radius. v^whl = (ω_fl + ω_fr) / 2 · R.
    """
    w = np.asarray(omega, dtype=np.float64)
    return float(0.5 * (w[0] + w[1]) * radius)


def v_est(vx: float, vy: float) -> float:
    """v^est = sqrt((v_x^est)² + (v_y^est)²) [m/s], the estimator's speed magnitude (S9.2)."""
    return math.hypot(vx, vy)


def e_kw(v_x_kis: float, v_whl: float) -> float:
    """e_kw = |v_x^Kis − v^whl| [m/s] (S9.2)."""
    return abs(v_x_kis - v_whl)


def e_ke(v_x_kis: float, v_est: float) -> float:
    """e_ke = |v_x^Kis − v^est| [m/s] (S9.2)."""
    return abs(v_x_kis - v_est)


def velocity_mode(kw_exceeded: bool, ke_exceeded: bool) -> Mode:
    """The velocity-consistency mode of eq. supp_speed_consistency_emergency (S9.2).

    ``kw_exceeded`` is e_kw >^{W,ρ} δ_kw and ``ke_exceeded`` is e_ke >^{W,ρ} δ_ke
    (:class:`racing.safety.WindowedExceedance`). Emergency stop if either holds, else
    Normal.
    """
    return Mode.emergency_stop if kw_exceeded or ke_exceeded else Mode.normal


def residual_magnitude(
    innovation: npt.ArrayLike,
    *,
    wrap_angle: bool = False,
    axes: tuple[int, ...] | None = None,
) -> float:
    """|r_i| of eq. supp_residual_indicators: the Euclidean norm of the (m,) innovation.

    In the channel's unit. ``axes`` keeps only those components (those the innovation
    has; e.g. x, y of a 3-D position); ``wrap_angle`` wraps each component to (−π, π]
    first (heading residuals). A non-finite innovation gives NaN, which the window counts
    as exceeding.
    """
    r = np.asarray(innovation, dtype=np.float64).reshape(-1)
    if axes is not None:
        r = r[[a for a in axes if a < r.size]]
    if wrap_angle:
        r = geometry.wrap_angle(r)
    return float(np.sqrt(np.sum(r * r))) if np.all(np.isfinite(r)) else math.nan


@dataclass(frozen=True)
class ChannelTest:
    """The two windowed comparisons of one residual channel i (eq. supp_residual_indicators).

    ``over_d`` is |r_i| >^{W,ρ} δ_d,i and ``over_c`` is |r_i| >^{W,ρ} δ_c,i; ``group`` the
    modality ("gnss" | "lidar" | "kis" | "wheels" | "imu") that puts i in I_GNSS, I_LiDAR
    or I_Kis.
    """

    name: str
    group: str
    over_d: bool
    over_c: bool


@dataclass(frozen=True)
class ResidualIndicators:
    """D_res, C_Kis, C_GNSS, C_LiDAR of eq. supp_residual_indicators."""

    D_res: bool = False
    C_kis: bool = False
    C_gnss: bool = False
    C_lidar: bool = False


def residual_indicators(tests: Iterable[ChannelTest]) -> ResidualIndicators:
    """Eq. supp_residual_indicators: D_res = ∃ i ∈ I: |r_i| >^{W,ρ} δ_d,i and
    C_m = ∃ i ∈ I_m: |r_i| >^{W,ρ} δ_c,i for m ∈ {Kis, GNSS, LiDAR}, I_m being the channels
    of group m."""
    C = {"kis": False, "gnss": False, "lidar": False}
    D_res = False
    for test in tests:
        D_res = D_res or test.over_d
        if test.over_c and test.group in C:
            C[test.group] = True
    return ResidualIndicators(D_res, C["kis"], C["gnss"], C["lidar"])


def residual_mode(D_res: bool, C_kis: bool, C_gnss: bool, C_lidar: bool) -> Mode:
    """The residual-based mode of eq. supp_residual_based_mode (S9.3).

    Emergency stop if C_Kis ∨ (C_GNSS ∧ C_LiDAR); else Degradation if D_res; else Normal.
    A single absolute-position source going critical alone is no Emergency stop: GNSS
    and LiDAR back each other up.
    """
    if C_kis or (C_gnss and C_lidar):
        return Mode.emergency_stop
    return Mode.degradation if D_res else Mode.normal
