"""Emergency stop (S9, S9.4): brake at the limit of the envelope while keeping the heading.

"In Emergency stop mode, the ego vehicle applies immediate braking while maintaining the
current heading as far as possible." The longitudinal command is the largest deceleration
E_t leaves at the current lateral acceleration, ``a_x = −a_x_available(a_y, v)`` (eq.
supp_envelope_limit solved for a_x), times a margin. Steering holds a heading reference
with yaw-rate damping, ``δ = k_ψ (ψ_ref − ψ) − k_r (r − r_ref)`` plus the curvature
feed-forward ``atan(L κ)``, bounded by what the grip can use at this speed
(``atan(L a_y,max / v²)`` with a margin; a larger angle only slides the front axle).
"As far as possible" is read as: when the last trajectory is
known, the heading reference is the path's heading at the car's projection (so a stop in a
corner stays on the road); without one it is the heading held when the stop began.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from racing.geometry import wrap_angle
from racing.vehicle.envelope import Envelope

__all__ = ["EmergencySettings", "EmergencyStop"]


@dataclass(frozen=True)
class EmergencySettings:
    margin: float = 0.9  # [-] fraction of the envelope's braking used
    k_psi: float = 1.2  # [rad/rad] heading gain
    k_r: float = 0.12  # [rad/(rad/s)] yaw-rate damping
    k_e: float = 0.8  # [1/s] lateral-error gain when following a path: atan(k_e e_y / v)
    e_heading_max: float = 0.15  # [rad] largest heading correction for a lateral error
    delta_max: float = 0.35  # [rad] at low speed; above, the grip sets the limit:
    steer_margin: float = 1.5  # [-] |δ| ≤ margin · atan(L a_y,max(v) / v²) (+ feed-forward)
    wheelbase: float = 3.0  # [m] L, for the curvature feed-forward
    v_stopped: float = 0.3  # [m/s] below this the car holds the brake and the wheel straight
    a_hold: float = 3.0  # [m/s²] braking command that holds the car at standstill


class EmergencyStop:
    """Stateful: remembers the heading held since the stop began (``reset`` to forget)."""

    def __init__(self, settings: EmergencySettings | None = None) -> None:
        self.settings = settings or EmergencySettings()
        self.psi_hold: float | None = None

    def reset(self) -> None:
        self.psi_hold = None

    def command(
        self,
        *,
        psi: float,
        vx: float,
        r: float,
        a_y: float,
        envelope: Envelope,
        psi_path: float | None = None,
        kappa_path: float = 0.0,
        e_y: float = 0.0,
    ) -> tuple[float, float]:
        """u = [a_x, δ] for this instant (heading ψ [rad], speed v_x [m/s], yaw rate r
        [rad/s], lateral acceleration a_y [m/s²]; the path's heading, curvature and the
        lateral error to it [m, left positive] if known)."""
        st = self.settings
        if self.psi_hold is None:
            self.psi_hold = psi
        if vx < st.v_stopped:
            return -st.a_hold, 0.0
        a_dec = float(envelope.a_x_available(a_y, vx, braking=True))
        a_x = -st.margin * a_dec
        if psi_path is not None:
            # back towards the path without turning harder than the grip allows (Stanley)
            correction = math.atan(st.k_e * e_y / max(vx, 5.0))
            correction = max(-st.e_heading_max, min(st.e_heading_max, correction))
            psi_ref, r_ref = psi_path - correction, vx * kappa_path
            ff = math.atan(st.wheelbase * kappa_path)
        else:
            psi_ref, r_ref, ff = self.psi_hold, 0.0, 0.0
        err = wrap_angle(psi_ref - psi)
        delta = ff + st.k_psi * err - st.k_r * (r - r_ref)
        # a steering angle beyond what the tires can turn into lateral force only slides
        a_y_max = float(envelope.limits(vx).a_y)
        grip = st.steer_margin * math.atan(st.wheelbase * a_y_max / max(vx * vx, 1.0))
        lim = min(st.delta_max, abs(ff) + grip)
        return a_x, max(-lim, min(lim, delta))
