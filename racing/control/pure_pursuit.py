"""Pure-pursuit path following with a speed profile: the geometric baseline controller.

Steering aims the front axle at a point ``L_d = max(L_min, k_v · v_x)`` ahead on the path
(offset ``l_ref`` from the centerline): ``δ = atan(2 L sin(α) / L_d)`` with α the angle to
that point in the body frame and L the wheelbase. The longitudinal command is a
proportional speed loop on ``v_ref(s)``, clipped to the car's limits; it brakes early for a
slower point within the braking distance. Output u = [a_x, δ] as in S6.1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from racing.geometry import wrap_angle
from racing.track import Track

__all__ = ["PurePursuit", "PurePursuitSettings"]


@dataclass(frozen=True)
class PurePursuitSettings:
    wheelbase: float = 3.0  # [m] L
    lookahead_min: float = 8.0  # [m] L_min
    lookahead_gain: float = 0.45  # [s] k_v
    k_v: float = 1.5  # [1/s] speed-loop gain
    a_max: float = 9.0  # [m/s²] accelerating command limit
    a_min: float = -25.0  # [m/s²] braking command limit
    brake_decel: float = 20.0  # [m/s²] deceleration assumed when braking for a slower point
    preview_m: float = 250.0  # [m] how far the speed preview looks
    delta_max: float = 0.35  # [rad]


class PurePursuit:
    """Follows ``l_ref`` (N_s,) [m] at ``v_ref`` (N_s,) [m/s], both sampled on the track's s."""

    def __init__(
        self,
        track: Track,
        v_ref: NDArray[np.float64],
        l_ref: NDArray[np.float64] | None = None,
        settings: PurePursuitSettings | None = None,
    ) -> None:
        self.track = track
        self.settings = settings or PurePursuitSettings()
        self.v_ref = np.asarray(v_ref, dtype=float)
        self.l_ref = np.zeros_like(self.v_ref) if l_ref is None else np.asarray(l_ref, dtype=float)
        if self.v_ref.shape != (len(track.s),) or self.l_ref.shape != self.v_ref.shape:
            raise ValueError(f"v_ref and l_ref must have the track's {len(track.s)} samples")
        pose = track.to_cartesian(track.s, self.l_ref)
        self._px, self._py = np.asarray(pose.x), np.asarray(pose.y)
        self._n = len(track.s)

    def command(self, x: float, y: float, psi: float, vx: float, s: float) -> tuple[float, float]:
        """u = [a_x, δ] for the state (x, y [m], ψ [rad], v_x [m/s]) at track progress s [m]."""
        st, tr = self.settings, self.track
        ds = tr.ds
        lookahead = max(st.lookahead_min, st.lookahead_gain * vx)
        i = round((s + lookahead) / ds) % self._n
        dx, dy = self._px[i] - x, self._py[i] - y
        alpha = math.atan2(dy, dx) - psi
        alpha = wrap_angle(alpha)
        delta = math.atan2(2.0 * st.wheelbase * math.sin(alpha), math.hypot(dx, dy))
        delta = max(-st.delta_max, min(st.delta_max, delta))
        # speed: the lowest of v_ref here and what braking can reach for every point ahead
        i0 = int(s / ds) % self._n
        idx = (i0 + np.arange(0, int(st.preview_m / ds))) % self._n
        dist = np.arange(idx.size) * ds
        reachable = np.sqrt(self.v_ref[idx] ** 2 + 2.0 * st.brake_decel * dist)
        v_target = float(min(self.v_ref[i0], reachable.min()))
        a_x = max(st.a_min, min(st.a_max, st.k_v * (v_target - vx)))
        return a_x, delta
