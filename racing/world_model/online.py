"""The world model's view of the present: w_t from the fleet's messages, the recent
ego-prediction error ε_ego^wm and the online envelope E_t (S4, eq. supp_adaptive_factor).

:class:`OnlineWorldState` is fed the estimated ego state, the control commands, the tracked
opponents, the tire temperatures and the road friction, and gives

* :meth:`~OnlineWorldState.world_state`: the :class:`~racing.world_model.rollout.WorldState`
  the rollout starts from (ego history resampled to the dynamics model's step);
* :meth:`~OnlineWorldState.eps_wm`: ε_ego^wm, the RMS over the last ``eps_window_s`` of the
  one-step prediction error of (vx, vy, r), each divided by its scale (the paper's
  Fig. 2b RMSE figures), so ε = 1 is an error the size of the paper's and ε = 0 a perfect
  model — dimensionless, as λ_wm expects;
* :meth:`~OnlineWorldState.envelope`: E_t = ρ_a(w_t) ρ_e ⊙ E0 with ρ_a from μ_t, the mean
  tire temperature and ε (eq. supp_adaptive_factor). ``OnlineSettings.degradation`` picks
  which of the two limit-degradation signals enter ρ_a (S10.3): ``synergistic`` (both, the
  equation as written; the default), ``thermal`` (ψ(T̄) alone), ``wm`` (the prediction
  deviation alone) or ``none`` (μ_t only).

No transport here: the world-model service feeds it from Zenoh, tests and benchmarks feed
it directly. Times are simulated seconds.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
import numpy.typing as npt

from racing.geometry import wrap_angle
from racing.track import Track
from racing.vehicle import adaptive_factor, online_envelope
from racing.vehicle.envelope import Envelope, EnvelopeGrid
from racing.world_model.dataset import HISTORY_S, observed_acceleration
from racing.world_model.rollout import DynamicsStepper, WorldState, frenet_velocity
from schemas import EgoState, TrackedObject, TrackedObjects

__all__ = [
    "DEGRADATIONS",
    "OnlineSettings",
    "OnlineWorldState",
    "OpponentHistory",
    "objects_from_opponents",
    "opponents_from_objects",
    "steady_history",
    "with_present",
]

FloatArray = npt.NDArray[np.float64]

#: the limit-degradation mechanisms of S10.3: which signals contract E_t through ρ_a
DEGRADATIONS = ("none", "thermal", "wm", "synergistic")
Degradation = Literal["none", "thermal", "wm", "synergistic"]


def _no_attenuation(_T_bar_c: float) -> float:
    return 1.0


@dataclass(frozen=True)
class OnlineSettings:
    """Settings of the online world state and envelope."""

    eps_window_s: float = 1.0  # [s] window of ε_ego^wm
    eps_scale: tuple[float, float, float] = (0.197, 0.099, 0.042)  # [m/s, m/s, rad/s] units
    eps_max: float = 5.0  # [-] ε is clipped here (a wild model must not zero the envelope)
    lambda_wm: float = 0.05  # [-] λ_wm of eq. supp_adaptive_factor: ε = 1 costs 5 % grip
    stale_s: float = 0.5  # [s] an ego state older than this is not a world state
    mu_ref: float = 1.0  # [-] friction E0 was made for
    degradation: Degradation = "synergistic"  # ρ_a's signals: none | thermal | wm | both

    def __post_init__(self) -> None:
        if self.degradation not in DEGRADATIONS:
            raise ValueError(
                f"degradation must be one of {', '.join(DEGRADATIONS)}, not {self.degradation!r}"
            )
        if not (self.eps_window_s > 0 and self.eps_max > 0 and self.lambda_wm >= 0):
            raise ValueError("eps_window_s and eps_max must be > 0, lambda_wm >= 0")
        if len(self.eps_scale) != 3 or not all(v > 0 for v in self.eps_scale):
            raise ValueError(f"eps_scale must be three positive values, got {self.eps_scale}")
        if not (self.stale_s > 0 and self.mu_ref > 0):
            raise ValueError("stale_s and mu_ref must be > 0")


def opponents_from_objects(
    objects: TrackedObjects, ego_psi: float, track: Track
) -> tuple[FloatArray, npt.NDArray[np.int64]]:
    """(J, 4) s, l, v_s, v_l and ids (J,) of the confirmed tracked opponents.

    The tracked velocity (vehicle frame of the ego, relative to the ground) is turned into
    the world frame by the ego heading ``ego_psi`` [rad] and then onto the track tangent at
    the opponent's s.
    """
    objs = [o for o in objects.objects if o.confirmed]
    if not objs:
        return np.zeros((0, 4)), np.zeros(0, dtype=np.int64)
    s = np.array([o.s for o in objs])
    psi_track = track.interp(s).psi
    vx = np.array([o.vx for o in objs])
    vy = np.array([o.vy for o in objs])
    v_s, v_l = frenet_velocity(vx, vy, ego_psi - psi_track)
    out = np.column_stack((s, [o.l for o in objs], v_s, v_l))
    return out, np.array([o.id for o in objs], dtype=np.int64)


def objects_from_opponents(
    opponents: npt.ArrayLike,
    ids: npt.ArrayLike,
    ego: EgoState,
    track: Track,
    *,
    size: tuple[float, float] = (5.0, 1.9),
) -> TrackedObjects:
    """The inverse of :func:`opponents_from_objects`: tracked objects (vehicle frame of the
    ego, Frenet s, l, Δs, Δl, Δv) for opponents (J, 4) s, l, v_s, v_l with ``ids`` (J,);
    ``size`` is the (length, width) [m] given to every box, the covariance is zero."""
    o = np.asarray(opponents, dtype=np.float64).reshape(-1, 4)
    idx = np.asarray(ids, dtype=np.int64).reshape(-1)
    L = track.L
    pose = track.to_cartesian(o[:, 0], o[:, 1])
    c, s = math.cos(ego.psi), math.sin(ego.psi)
    dx, dy = pose.x - ego.x, pose.y - ego.y
    v_x, v_y = frenet_velocity(o[:, 2], o[:, 3], pose.psi - ego.psi)
    ego_v_s = frenet_velocity(ego.vx, ego.vy, ego.psi - float(track.interp(ego.s).psi))[0]
    objs = [
        TrackedObject(
            id=int(idx[j]),
            x=float(c * dx[j] + s * dy[j]),
            y=float(-s * dx[j] + c * dy[j]),
            psi=wrap_angle(float(pose.psi[j]) - ego.psi),
            vx=float(v_x[j]),
            vy=float(v_y[j]),
            length=size[0],
            width=size[1],
            s=float(track.wrap_s(o[j, 0])),
            l=float(o[j, 1]),
            ds=float(math.remainder(o[j, 0] - ego.s, L)),
            dl=float(o[j, 1] - ego.l),
            dv=float(o[j, 2] - ego_v_s),
            cov=np.zeros((5, 5)),
        )
        for j in range(o.shape[0])
    ]
    return TrackedObjects(objects=objs, ego_s=ego.s)


def steady_history(
    ego: EgoState, h: int, dt: float, u: tuple[float, float] = (0.0, 0.0)
) -> tuple[FloatArray, FloatArray]:
    """An ego history (h, 6) / (h, 2) for a caller that gives only the present state: the car
    on its current velocity and yaw rate, back-propagated, with the inputs u = (a_x, δ) held
    (zeros unless the latest command is known: a cornering car started from δ = 0 would
    first run wide in the prediction)."""
    x = np.array([ego.x, ego.y, ego.psi, ego.vx, ego.vy, ego.r], dtype=np.float64)
    k = np.arange(h - 1, -1, -1, dtype=np.float64) * dt  # time before now, oldest first
    psi = ego.psi - ego.r * k
    c, s = np.cos(psi), np.sin(psi)
    vx_w, vy_w = ego.vx * c - ego.vy * s, ego.vx * s + ego.vy * c
    xh = np.tile(x, (h, 1))
    xh[:, 0] = ego.x - vx_w * k
    xh[:, 1] = ego.y - vy_w * k
    xh[:, 2] = psi
    return xh, np.tile(np.asarray(u, dtype=np.float64), (h, 1))


def with_present(w: WorldState, ego: EgoState) -> WorldState:
    """w_t with a newer ego state as its newest sample: the history's older samples and every
    input are kept (the model's dynamics and actuator state), the present is the caller's."""
    xh = np.array(w.x_hist, dtype=np.float64, copy=True)
    x = np.array([ego.x, ego.y, ego.psi, ego.vx, ego.vy, ego.r], dtype=np.float64)
    if xh.shape[0] > 1:  # ψ continuous along the history
        x[2] = xh[-2, 2] + wrap_angle(x[2] - xh[-2, 2])
    xh[-1] = x
    return replace(w, x_hist=xh, ego_frenet=(ego.s, ego.l))


class OpponentHistory:
    """The tracked opponents' recent speeds along the track, by track id, and from them each
    one's observed acceleration a_obs (S4.2's opponent history w_{t−h:t}): the slope of
    ``v_s`` over the last :data:`~racing.world_model.dataset.HISTORY_S`, computed as the
    recorded world rows compute it (``dataset.observed_acceleration``)."""

    def __init__(self, forget_s: float = 1.0) -> None:
        self.forget_s = forget_s  # [s] an id unseen this long is dropped
        self._hist: dict[int, deque[tuple[float, float]]] = {}

    def clear(self) -> None:
        self._hist.clear()

    def update(self, t: float, ids: npt.ArrayLike, v_s: npt.ArrayLike) -> None:
        """The opponents ``ids`` (J,) seen at time t [s] with speeds ``v_s`` (J,) [m/s]."""
        for i, v in zip(np.asarray(ids).reshape(-1), np.asarray(v_s).reshape(-1), strict=True):
            if not math.isfinite(float(v)):
                continue
            h = self._hist.setdefault(int(i), deque())
            if h and t <= h[-1][0]:  # a repeated or older message: no new sample
                continue
            h.append((float(t), float(v)))
            while h[0][0] < t - HISTORY_S - 1e-6:
                h.popleft()
        stale = [i for i, h in self._hist.items() if h[-1][0] < t - self.forget_s]
        for i in stale:
            del self._hist[i]

    def accel(self, ids: npt.ArrayLike) -> FloatArray:
        """(J,) a_obs [m/s²] of ``ids``, 0 for an id with too short a history."""
        out = np.zeros(np.asarray(ids).reshape(-1).shape[0])
        for j, i in enumerate(np.asarray(ids).reshape(-1)):
            h = self._hist.get(int(i))
            if h and len(h) >= 2:
                t, v = np.array(h).T
                out[j] = float(observed_acceleration(t, v, True))
        return out


class OnlineWorldState:
    """w_t, ε_ego^wm and E_t, updated from the fleet's messages (see the module docstring).

    Args:
        dynamics: the ego-dynamics kernel (its ``dt`` and ``h`` set the history).
        track: the circuit.
        E0: the nominal envelope grid.
        settings: :class:`OnlineSettings`.
        rho_e: the exploration factor ρ_e (dec, acc, lateral) of eq. supp_online_envelope.
    """

    def __init__(
        self,
        dynamics: DynamicsStepper,
        track: Track,
        E0: EnvelopeGrid,
        settings: OnlineSettings | None = None,
        rho_e: tuple[float, float, float] = (1.0, 1.0, 1.0),
    ) -> None:
        self.dynamics = dynamics
        self.track = track
        self.E0 = E0
        self.rho_e = rho_e
        self.settings = settings or OnlineSettings()
        self.mu = self.settings.mu_ref
        self.tire_temps_c = np.full(4, 80.0)
        self.objects: TrackedObjects | None = None
        self.history = OpponentHistory()
        self._u = (0.0, 0.0)  # latest command a_x, δ
        self._x: deque[FloatArray] = deque(maxlen=dynamics.h)
        self._uh: deque[tuple[float, float]] = deque(maxlen=dynamics.h)
        self._t_next = -math.inf  # next history sample time
        self._t_ego = -math.inf
        self._ego: EgoState | None = None
        self._pred: FloatArray | None = None  # one-step prediction of the next sample
        n_eps = max(1, round(self.settings.eps_window_s / dynamics.dt))
        self._err2: deque[float] = deque(maxlen=n_eps)

    # ---- inputs -----------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the history (a new episode placed the car anew)."""
        self._x.clear()
        self._uh.clear()
        self._err2.clear()
        self._t_next = -math.inf
        self._t_ego = -math.inf
        self._ego = None
        self._pred = None
        self.objects = None
        self.history.clear()

    def on_command(self, a_x: float, delta: float) -> None:
        """The latest control command u = [a_x, δ] [m/s², rad]."""
        if math.isfinite(a_x) and math.isfinite(delta):
            self._u = (float(a_x), float(delta))

    @property
    def command(self) -> tuple[float, float]:
        """The latest control command (a_x [m/s²], δ [rad]); zeros before the first."""
        return self._u

    def on_tires(self, temps_c: npt.ArrayLike) -> None:
        """Tire temperatures (4,) fl, fr, rl, rr [°C]."""
        T = np.asarray(temps_c, dtype=np.float64).reshape(-1)
        if T.shape == (4,) and np.all(np.isfinite(T)):
            self.tire_temps_c = T

    def on_mu(self, mu: float) -> None:
        """The road friction μ_t [-] (for now the simulator's road condition)."""
        if math.isfinite(mu) and mu > 0:
            self.mu = float(mu)

    def on_objects(self, objects: TrackedObjects) -> None:
        """The tracked opponents; their speeds along the track go into :attr:`history` (once
        an ego heading is known to turn the tracked velocities into track coordinates)."""
        self.objects = objects
        if self._ego is not None:
            opp, ids = opponents_from_objects(objects, self._ego.psi, self.track)
            self.history.update(objects.header.stamp, ids, opp[:, 2])

    def on_ego(self, ego: EgoState, t: float) -> None:
        """An ego state estimate at time t [s]; sampled into the history every model step."""
        if not ego.valid:
            return
        self._ego, self._t_ego = ego, t
        if t < self._t_next - 1e-9:
            return
        x = np.array([ego.x, ego.y, ego.psi, ego.vx, ego.vy, ego.r])
        if self._x:  # keep ψ continuous along the history
            x[2] = self._x[-1][2] + wrap_angle(x[2] - self._x[-1][2])
        if self._pred is not None:
            e = (self._pred[3:6] - x[3:6]) / np.asarray(self.settings.eps_scale)
            self._err2.append(float(np.mean(e * e)))
        dt = self.dynamics.dt
        gap = t - self._t_next
        if self._x and gap > 2 * dt:  # a hole in the stream: start the history again
            self._x.clear()
            self._uh.clear()
        self._x.append(x)
        self._uh.append(self._u)
        self._t_next = (self._t_next if 0 <= gap <= dt else t) + dt
        self._pred = None
        if len(self._x) == self.dynamics.h:
            xh, uh = self._histories()
            carry = self.dynamics.start(xh[None], uh[None])
            _, nxt = self.dynamics.step(carry, np.asarray([self._u]))
            self._pred = nxt[0]

    # ---- outputs ----------------------------------------------------------------------------
    def ready(self, t: float) -> bool:
        """A full, fresh history exists at time t [s]."""
        return len(self._x) == self.dynamics.h and t - self._t_ego <= self.settings.stale_s

    def _histories(self) -> tuple[FloatArray, FloatArray]:
        # u_hist[j] is the command held before sample j (it led to x_hist[j])
        return np.stack(self._x), np.asarray(self._uh, dtype=np.float64)

    def world_state(self, t: float) -> WorldState:
        """w_t for a rollout; ValueError if there is no fresh, full ego history yet."""
        if not self.ready(t):
            raise ValueError(
                f"no world state yet: {len(self._x)}/{self.dynamics.h} ego samples, "
                f"last {t - self._t_ego:.2f} s ago"
            )
        xh, uh = self._histories()
        ego = self._ego
        assert ego is not None
        if self.objects is not None:
            opp, ids = opponents_from_objects(self.objects, ego.psi, self.track)
        else:
            opp, ids = np.zeros((0, 4)), np.zeros(0, dtype=np.int64)
        return WorldState(
            x_hist=xh,
            u_hist=uh,
            ego_frenet=(ego.s, ego.l),
            opponents=opp,
            ids=ids,
            accel=self.history.accel(ids),
        )

    def eps_wm(self) -> float:
        """ε_ego^wm over the last window (0 before the first comparison)."""
        if not self._err2:
            return 0.0
        return min(math.sqrt(float(np.mean(self._err2))), self.settings.eps_max)

    def envelope(
        self,
        *,
        mu: float | None = None,
        tire_temps_c: npt.ArrayLike | None = None,
        eps_wm: float | None = None,
        rho_e: tuple[float, float, float] | None = None,
    ) -> Envelope:
        """E_t (eq. supp_online_envelope) from the current (or the given) μ, T, ε and ρ_e
        (the bundle's if None), with
        the signals ``settings.degradation`` names: a signal left out does not contract ρ_a
        (ψ ≡ 1 without the thermal one, λ_wm = 0 without the world model's; T̄ and ε are
        still reported)."""
        st = self.settings
        thermal = st.degradation in ("thermal", "synergistic")
        deviation = st.degradation in ("wm", "synergistic")
        factor = adaptive_factor(
            self.mu if mu is None else mu,
            st.mu_ref,
            self.tire_temps_c if tire_temps_c is None else tire_temps_c,
            self.eps_wm() if eps_wm is None else eps_wm,
            lambda_wm=st.lambda_wm if deviation else 0.0,
            psi=None if thermal else _no_attenuation,
        )
        return online_envelope(self.E0, factor, rho_e=self.rho_e if rho_e is None else rho_e)
