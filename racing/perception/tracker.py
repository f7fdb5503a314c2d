"""EKF multi-object tracker with asynchronous LiDAR and radar updates (S2.5, x_o = (p_o, v_o, ψ_o)).

Each opponent is one EKF over the state, in the **world** frame (docs/conventions.md)::

    x_o = [p_x, p_y, v_x, v_y, ψ]     position [m], ground velocity [m/s], heading [rad]

A world (odometry) frame keeps a car that drives beside the ego nearly still in the state
even when the ego turns; outputs are rotated into the vehicle frame on request (the
pipeline). Motion model: constant speed with the velocity and heading turning at a known
rate ``ω`` (the ``turn_rate`` input: the pipeline gives the track's curvature at the car
times its speed along the track — a race car follows the track; ``ω = 0`` is plain
constant velocity), white-noise acceleration of spectral density ``Σ = R(ψ) diag(q_long²,
q_lat²) R(ψ)ᵀ`` (braking at 25 m/s² is along the car) and a heading random walk
``q_psi²``; with ``θ = ω Δt``::

    F(Δt) = [[I, Δt sinc(θ/2) R(θ/2), 0], [0, R(θ), 0], [0, 0, 1]],   ψ⁻ = ψ + θ
    Q(Δt) = [[|Δt|³/3 Σ, Δt²/2 Σ, 0], [Δt²/2 Σ, |Δt| Σ, 0], [0, 0, q_psi² |Δt|]]

In a corner at 50 m/s and 20 m/s² the velocity turns by 0.4 rad/s; a constant-velocity
model lags that by metres per second, the turning model does not.

Measurements (modality-specific covariances, asynchronous: each update first predicts the
track to the measurement's own time ``t_meas``; ``Δt`` may be negative for a measurement
older than the track — LiDAR arrives 50 ms late, radar 30 ms — which runs ``F`` backwards
and still *adds* ``Q(|Δt|)``, a conservative retrodiction):

- **LiDAR box** ``z = [x, y, ψ]``: linear, ``H = [I 0 0; 0 0 1]``. The box axis is
  ambiguous by π, so the heading innovation is folded into (−π/2, π/2]. ``R`` is
  anisotropic: along an axis seen over less than the car's size the centre came from the
  partial-view correction, and its σ grows by ``sigma_lidar_partial`` times the unseen
  fraction.
- **Radar cluster** ``z = [x, y, v_r]``: the centroid of the returns and their mean
  radial velocity over ground (the ego's motion removed). The returns lie on the faces that
  look at the sensor ``p_s``, so ``h_p = p + R(ψ) c_vis`` with ``c_vis`` the mean centre of
  the visible faces in the box frame (nonlinear in ψ: ``∂h_p/∂ψ = R'(ψ) c_vis``); the mean
  Doppler of a translating car is ``h_v = ūᵀ v`` with ``ū`` the mean of the returns' own
  line-of-sight unit vectors (taken from the measurement: near and off-axis, the line of
  sight to a predicted face centre can be 5° off, which at 40 m/s is 2–3 m/s of Doppler).
  ``R`` is anisotropic in the car's axes: a handful of returns falls at random on the rear
  and side faces, so the centroid wanders by ~ half a length along the car.
- **Kinematic constraint** after every update (speed above ``v_beta_min``): the
  pseudo-measurement ``0 = ψ − atan2(v_y, v_x)`` with σ ``sigma_beta`` (the sideslip) —
  a car moves along its heading. It lets the velocity (well observed: radar Doppler, the
  box track) hold the heading where the boxes do not (radar-only stretches, far boxes).

Association per modality: spatial gating on the Mahalanobis distance of the position
innovation ``d² = νᵀ S⁻¹ ν < gate_chi2`` (and ``|ν| < gate_max_m``), then the Hungarian
assignment (``scipy.optimize.linear_sum_assignment``) on ``d²``; a pair must also pass the
track-consistency check of its third row — the LiDAR heading innovation
(``< gate_heading_chi2``), the radar Doppler innovation (``< gate_doppler_chi2``).
Lifecycle: an unassigned LiDAR box whose footprint, grown by ``birth_margin_m``, overlaps
no track's predicted footprint starts a tentative track (velocity prior: the ego's speed
along the box heading, σ ``sigma_v0``). Its ``confirm_hits``-th LiDAR box confirms it
(radar updates keep tracks alive but confirm none: a single radar return near a car can be
anything); it is deleted if not confirmed within ``tentative_s``. Any track is deleted after
``coast_s`` (tentative: ``tentative_coast_s``) without an update, or when a track with more
hits sits within ``duplicate_m`` of it. IDs are integers from 1, never reused.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from racing.geometry import wrap_angle
from racing.sim.simulator import Box, boxes_overlap

__all__ = [
    "LidarDetection",
    "RadarDetection",
    "Track",
    "Tracker",
    "TrackerSettings",
    "associate",
    "ekf_update",
    "kinematic_model",
    "lidar_model",
    "predict",
    "radar_model",
]

FloatArray = NDArray[np.float64]
N_X = 5  # state size: p_x, p_y, v_x, v_y, ψ
_GATED = 1e9  # cost of a pair outside the gate
TurnRate = Callable[[FloatArray], float]  # state x (5,) → turn rate ω [rad/s]


@dataclass(frozen=True)
class TrackerSettings:
    """Motion model, measurement covariances, gates and track lifecycle (S2.5)."""

    q_long: float = 15.0  # [m/s^1.5] white-noise acceleration density (√ PSD) along the car
    q_lat: float = 2.0  # [m/s^1.5] across the car (the turn rate input carries the corners)
    q_psi: float = 0.3  # [rad/√s] heading random-walk density
    sigma_lidar_p: float = 0.05  # [m] LiDAR box centre, per axis, fully seen car
    sigma_lidar_p_per_m: float = 0.001  # [m/m] extra centre σ per metre of range
    sigma_lidar_partial: float = 0.15  # [m] extra centre σ along an axis seen not at all
    sigma_lidar_psi: float = 0.04  # [rad] LiDAR box heading at ``n_ref`` points, ∝ 1/√n
    n_ref: int = 30  # [-]
    sigma_lidar_psi_min: float = 0.01  # [rad] and clipped to [min, max]
    sigma_lidar_psi_max: float = 0.15  # [rad]
    sigma_radar_along: float = 1.5  # [m] radar centroid along the car (returns spread over
    # the visible faces, a few at random on each: the centroid moves by ~ half a length)
    sigma_radar_across: float = 0.5  # [m] radar centroid across the car
    sigma_radar_vr: float = 0.25  # [m/s] radar mean radial velocity
    gate_chi2: float = 13.8  # [-] position gate on d² (2 dof, 99.9 %)
    gate_max_m: float = 6.0  # [m] and no farther than this in Euclidean distance
    gate_doppler_chi2: float = 10.8  # [-] radar Doppler consistency (1 dof, 99.9 %)
    gate_heading_chi2: float = 10.8  # [-] LiDAR heading consistency (1 dof, 99.9 %)
    sigma_beta: float = 0.05  # [rad] sideslip: heading vs velocity direction (pseudo-meas.)
    v_beta_min: float = 5.0  # [m/s] below this speed the heading is free of the velocity
    sigma_v0: float = 8.0  # [m/s] velocity σ of a new track
    sigma_psi0: float = 0.3  # [rad] heading σ of a new track (on top of the box's)
    birth_margin_m: float = 0.5  # [m] no birth from a box this close to a track's box
    confirm_hits: int = 2  # [-] LiDAR boxes (the first included) that confirm a track
    tentative_s: float = 0.5  # [s] a tentative track not confirmed by then is deleted
    tentative_coast_s: float = 0.25  # [s] a tentative track is deleted after this without hits
    coast_s: float = 1.0  # [s] a confirmed track is deleted after this without an update
    duplicate_m: float = 1.2  # [m] of two tracks this close, the one with fewer hits goes
    size_gain: float = 0.2  # [-] low-pass gain of the size on each LiDAR box

    def __post_init__(self) -> None:
        if self.confirm_hits < 1 or self.coast_s <= 0.0 or self.gate_chi2 <= 0.0:
            raise ValueError("need confirm_hits >= 1, coast_s > 0, gate_chi2 > 0")


@dataclass(frozen=True, slots=True)
class LidarDetection:
    """A LiDAR box, world frame (from :class:`racing.perception.boxes.Box` and the ego pose)."""

    x: float  # [m] centre
    y: float  # [m]
    psi: float  # [rad] box heading (ambiguous by π)
    length: float  # [m] corrected size
    width: float  # [m]
    length_seen: float  # [m] visible extents
    width_seen: float  # [m]
    range_m: float  # [m] distance from the sensor
    n_points: int  # [-]


@dataclass(frozen=True, slots=True)
class RadarDetection:
    """A radar cluster, world frame, Doppler compensated for the ego's motion."""

    x: float  # [m] centroid of the returns
    y: float  # [m]
    v_r: float  # [m/s] mean radial velocity over ground of the returns
    u_x: float  # [-] mean of the returns' horizontal line-of-sight unit vectors, world
    u_y: float  # [-] frame (so that v_r = uᵀ v_o for a car translating at v_o)
    sensor_x: float  # [m] radar position
    sensor_y: float  # [m]
    n_points: int  # [-]


@dataclass
class Track:
    """One opponent hypothesis; ``x`` (5,) and ``P`` (5, 5) hold at time ``t``."""

    id: int
    x: FloatArray
    P: FloatArray
    t: float  # [s] time of x, P
    t_birth: float  # [s]
    t_last: float  # [s] last update, any modality
    length: float  # [m]
    width: float  # [m]
    hits: int = 1  # LiDAR updates (birth included): what confirms a track
    confirmed: bool = False
    t_source: dict[str, float] = field(default_factory=dict)  # modality → last update [s]

    def position_at(self, t: float) -> tuple[float, float]:
        """[m] the position predicted to ``t`` [s] at constant velocity."""
        dt = t - self.t
        return float(self.x[0] + self.x[2] * dt), float(self.x[1] + self.x[3] * dt)


def _car_axes_cov(psi: float, s_along: float, s_across: float) -> FloatArray:
    """(2, 2) world-frame covariance with σ ``s_along`` along heading ``psi`` [rad] and
    ``s_across`` across it."""
    c, s = math.cos(psi), math.sin(psi)
    Rot = np.array([[c, -s], [s, c]])
    return Rot @ np.diag([s_along**2, s_across**2]) @ Rot.T


def predict(
    x: FloatArray, P: FloatArray, dt: float, st: TrackerSettings, omega: float = 0.0
) -> tuple[FloatArray, FloatArray]:
    """Prediction over ``dt`` [s] (may be < 0): x (5,), P (5, 5) → x⁻, P⁻.

    ``omega`` [rad/s] is the turn rate the velocity and heading rotate at (an input, e.g.
    the track's curvature times the speed along it; 0: constant velocity). With
    ``θ = ω Δt`` the exact coordinated turn: ``p⁻ = p + Δt sinc(θ/2) R(θ/2) v`` (the chord),
    ``v⁻ = R(θ) v``, ``ψ⁻ = ψ + θ``.
    """
    theta = omega * dt
    c, s = math.cos(theta), math.sin(theta)
    ch, sh = math.cos(0.5 * theta), math.sin(0.5 * theta)
    chord = dt * (sh / (0.5 * theta) if abs(theta) > 1e-9 else 1.0)
    F = np.eye(N_X)
    F[:2, 2:4] = chord * np.array([[ch, -sh], [sh, ch]])
    F[2:4, 2:4] = np.array([[c, -s], [s, c]])
    a = abs(dt)
    Sigma = _car_axes_cov(float(x[4]), st.q_long, st.q_lat)  # acceleration PSD
    Q = np.zeros((N_X, N_X))
    Q[:4, :4] = np.kron(np.array([[a**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, a]]), Sigma)
    Q[4, 4] = st.q_psi**2 * a
    xp = F @ x
    xp[4] = wrap_angle(float(x[4]) + theta)
    return xp, F @ P @ F.T + Q


def lidar_model(
    x: FloatArray, det: LidarDetection, st: TrackerSettings, length: float, width: float
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """LiDAR box measurement: innovation ν (3,), H (3, 5), R (3, 3) and z (3,).

    ``ν_ψ`` is folded into (−π/2, π/2] (the box axis has no front). ``length``, ``width``
    are the track's size, used to scale the partial-view σ."""
    H = np.zeros((3, N_X))
    H[0, 0] = H[1, 1] = H[2, 4] = 1.0
    z = np.array([det.x, det.y, det.psi])
    d_psi = wrap_angle(det.psi - float(x[4]))
    if abs(d_psi) > 0.5 * math.pi:
        d_psi = wrap_angle(d_psi - math.pi)
    nu = np.array([det.x - x[0], det.y - x[1], d_psi])
    base = st.sigma_lidar_p + st.sigma_lidar_p_per_m * det.range_m
    unseen_l = max(0.0, 1.0 - det.length_seen / max(length, 1e-6))
    unseen_w = max(0.0, 1.0 - det.width_seen / max(width, 1e-6))
    s_a = base + st.sigma_lidar_partial * unseen_l
    s_b = base + st.sigma_lidar_partial * unseen_w
    R = np.zeros((3, 3))
    R[:2, :2] = _car_axes_cov(det.psi, s_a, s_b)
    s_psi = st.sigma_lidar_psi * math.sqrt(st.n_ref / max(det.n_points, 1))
    s_psi = min(max(s_psi, st.sigma_lidar_psi_min), st.sigma_lidar_psi_max)
    R[2, 2] = s_psi**2
    return nu, H, R, z


def _visible_face_offset(
    x: FloatArray, sensor: FloatArray, length: float, width: float
) -> tuple[FloatArray, FloatArray]:
    """Mean centre of the box faces that look at ``sensor`` (2,) — box frame ``c_vis`` —
    and its world-frame image ``R(ψ) c_vis`` with ``∂(R(ψ) c_vis)/∂ψ``: two (2,)."""
    c, s = math.cos(float(x[4])), math.sin(float(x[4]))
    d = sensor - x[:2]
    ox, oy = c * d[0] + s * d[1], -s * d[0] + c * d[1]
    hx, hy = 0.5 * length, 0.5 * width
    faces = []
    if abs(ox) > hx:
        faces.append((math.copysign(hx, ox), 0.0))
    if abs(oy) > hy:
        faces.append((0.0, math.copysign(hy, oy)))
    cv = np.mean(np.asarray(faces), axis=0) if faces else np.zeros(2)
    world = np.array([c * cv[0] - s * cv[1], s * cv[0] + c * cv[1]])
    d_world = np.array([-s * cv[0] - c * cv[1], c * cv[0] - s * cv[1]])
    return world, d_world


def radar_model(
    x: FloatArray, det: RadarDetection, st: TrackerSettings, length: float, width: float
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Radar cluster measurement: innovation ν (3,), H (3, 5), R (3, 3) and z (3,)."""
    sensor = np.array([det.sensor_x, det.sensor_y])
    off, d_off = _visible_face_offset(x, sensor, length, width)
    u = np.array([det.u_x, det.u_y])
    h = np.array([x[0] + off[0], x[1] + off[1], float(u @ x[2:4])])
    H = np.zeros((3, N_X))
    H[0, 0] = H[1, 1] = 1.0
    H[:2, 4] = d_off
    H[2, 2:4] = u
    z = np.array([det.x, det.y, det.v_r])
    R = np.zeros((3, 3))
    R[:2, :2] = _car_axes_cov(float(x[4]), st.sigma_radar_along, st.sigma_radar_across)
    R[2, 2] = st.sigma_radar_vr**2
    return z - h, H, R, z


def kinematic_model(
    x: FloatArray, st: TrackerSettings
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The non-holonomic pseudo-measurement ``0 = ψ − atan2(v_y, v_x) + β``, β ~ N(0, σ_β²):
    a car moves along its heading up to its sideslip. Innovation ν (1,), H (1, 5), R (1, 1)."""
    vx, vy = float(x[2]), float(x[3])
    v2 = vx * vx + vy * vy
    H = np.array([[0.0, 0.0, vy / v2, -vx / v2, 1.0]])
    nu = np.array([-wrap_angle(float(x[4]) - math.atan2(vy, vx))])
    return nu, H, np.array([[st.sigma_beta**2]])


def ekf_update(
    x: FloatArray, P: FloatArray, nu: FloatArray, H: FloatArray, R: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """EKF update with innovation ν (m,): ``K = P Hᵀ S⁻¹``, ``x + K ν``, Joseph-form P."""
    S = H @ P @ H.T + R
    K = np.linalg.solve(S, H @ P).T
    x_new = x + K @ nu
    x_new[4] = wrap_angle(float(x_new[4]))
    IKH = np.eye(P.shape[0]) - K @ H
    P_new = IKH @ P @ IKH.T + K @ R @ K.T
    return x_new, 0.5 * (P_new + P_new.T)


def associate(cost: FloatArray, gate: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """Hungarian assignment on ``cost`` (T, D) restricted to the pairs where ``gate``."""
    if cost.size == 0 or not gate.any():
        return []
    c = np.where(gate, cost, _GATED)
    rows, cols = linear_sum_assignment(c)
    return [(int(i), int(j)) for i, j in zip(rows, cols, strict=True) if gate[i, j]]


class Tracker:
    """The set of tracks, updated asynchronously by modality (S2.5)."""

    def __init__(
        self, settings: TrackerSettings | None = None, turn_rate: TurnRate | None = None
    ) -> None:
        self.settings = settings or TrackerSettings()
        self.turn_rate = turn_rate
        self.tracks: list[Track] = []
        self._next_id = 1

    def predicted(self, track: Track, t: float) -> tuple[FloatArray, FloatArray]:
        """x (5,), P (5, 5) of ``track`` predicted to ``t`` [s] (the track is not changed)."""
        omega = self.turn_rate(track.x) if self.turn_rate is not None else 0.0
        return predict(track.x, track.P, t - track.t, self.settings, omega)

    def reset(self) -> None:
        """Forget every track (IDs keep counting)."""
        self.tracks.clear()

    # ---- updates -------------------------------------------------------------------------
    def update_lidar(
        self, t: float, dets: Sequence[LidarDetection], *, v_birth: float = 0.0
    ) -> list[tuple[int, int]]:
        """LiDAR boxes measured at ``t`` [s]; unassigned ones start tracks moving at
        ``v_birth`` [m/s] along their heading. Returns the (track id, detection index) pairs."""
        pairs = self._update(t, dets, "lidar")
        used = {j for _, j in pairs}
        for j, det in enumerate(dets):
            if j in used or self._blocks_birth(t, det):
                continue
            self._birth(t, det, v_birth)
        self._prune(t)
        return pairs

    def update_radar(self, t: float, dets: Sequence[RadarDetection]) -> list[tuple[int, int]]:
        """Radar clusters measured at ``t`` [s]; they update tracks, never start one."""
        pairs = self._update(t, dets, "radar")
        self._prune(t)
        return pairs

    def _update(
        self, t: float, dets: Sequence[LidarDetection | RadarDetection], modality: str
    ) -> list[tuple[int, int]]:
        st = self.settings
        n_t, n_d = len(self.tracks), len(dets)
        if n_t == 0 or n_d == 0:
            return []
        cost = np.full((n_t, n_d), _GATED)
        gate = np.zeros((n_t, n_d), dtype=bool)
        cache: dict[tuple[int, int], tuple[FloatArray, FloatArray, FloatArray]] = {}
        pred = [self.predicted(tr, t) for tr in self.tracks]
        # candidate pairs first, vectorised: the models run only on nearby pairs
        p_trk = np.array([xp[:2] for xp, _ in pred])
        p_det = np.array([(d.x, d.y) for d in dets])
        reach = st.gate_max_m + 0.5 * np.array([tr.length for tr in self.tracks])
        dist = np.hypot(*(p_det[None, :, :] - p_trk[:, None, :]).transpose(2, 0, 1))
        for i, j in zip(*np.nonzero(dist <= reach[:, None]), strict=True):
            tr, (xp, Pp), det = self.tracks[i], pred[i], dets[j]
            if isinstance(det, LidarDetection):
                nu, H, R, _ = lidar_model(xp, det, st, tr.length, tr.width)
            else:
                nu, H, R, _ = radar_model(xp, det, st, tr.length, tr.width)
            S = H @ Pp @ H.T + R
            d2 = float(nu[:2] @ np.linalg.solve(S[:2, :2], nu[:2]))
            ok = d2 < st.gate_chi2 and math.hypot(nu[0], nu[1]) < st.gate_max_m
            if ok:  # track consistency: LiDAR heading, radar Doppler (1 dof each)
                chi2 = st.gate_doppler_chi2 if modality == "radar" else st.gate_heading_chi2
                ok = nu[2] ** 2 / S[2, 2] < chi2
            if ok:
                gate[i, j], cost[i, j] = True, d2
                cache[i, j] = (nu, H, R)
        pairs = associate(cost, gate)
        out = []
        for i, j in pairs:
            tr, (xp, Pp) = self.tracks[i], pred[i]
            nu, H, R = cache[i, j]
            tr.x, tr.P = ekf_update(xp, Pp, nu, H, R)
            if math.hypot(tr.x[2], tr.x[3]) > st.v_beta_min:
                tr.x, tr.P = ekf_update(tr.x, tr.P, *kinematic_model(tr.x, st))
            tr.t = t
            tr.t_last = max(tr.t_last, t)
            tr.t_source[modality] = max(tr.t_source.get(modality, -math.inf), t)
            if modality == "lidar":
                det = dets[j]
                assert isinstance(det, LidarDetection)
                tr.hits += 1
                g = st.size_gain
                tr.length += g * (det.length - tr.length)
                tr.width += g * (det.width - tr.width)
            if tr.hits >= st.confirm_hits:
                tr.confirmed = True
            out.append((tr.id, j))
        return out

    # ---- lifecycle -----------------------------------------------------------------------
    def _blocks_birth(self, t: float, det: LidarDetection) -> bool:
        """Whether ``det``'s box grown by ``birth_margin_m`` overlaps a track's box at ``t``
        (a fragment of a tracked car must not start a second track)."""
        m = 2.0 * self.settings.birth_margin_m
        grown = Box(det.x, det.y, det.psi, det.length + m, det.width + m)
        reach = 0.5 * math.hypot(grown.length, grown.width)
        for tr in self.tracks:
            x, y = tr.position_at(t)
            if math.hypot(x - det.x, y - det.y) > reach + 0.5 * math.hypot(tr.length, tr.width):
                continue
            if boxes_overlap(grown, Box(x, y, float(tr.x[4]), tr.length, tr.width)):
                return True
        return False

    @staticmethod
    def _near(t: float, point: tuple[float, float], tracks: Sequence[Track], dist: float) -> bool:
        """Whether ``point`` (x, y) [m] lies within ``dist`` of one of ``tracks`` at ``t``."""
        return any(math.dist(point, tr.position_at(t)) < dist for tr in tracks)

    def _birth(self, t: float, det: LidarDetection, v_birth: float) -> None:
        st = self.settings
        x = np.array(
            [det.x, det.y, v_birth * math.cos(det.psi), v_birth * math.sin(det.psi), det.psi]
        )
        _, _, R, _ = lidar_model(x, det, st, det.length, det.width)
        P = np.zeros((N_X, N_X))
        P[:2, :2] = R[:2, :2]
        P[2, 2] = P[3, 3] = st.sigma_v0**2
        P[4, 4] = R[2, 2] + st.sigma_psi0**2
        self.tracks.append(
            Track(
                id=self._next_id,
                x=x,
                P=P,
                t=t,
                t_birth=t,
                t_last=t,
                length=det.length,
                width=det.width,
                confirmed=st.confirm_hits <= 1,
                t_source={"lidar": t},
            )
        )
        self._next_id += 1

    def _prune(self, t: float) -> None:
        st = self.settings
        keep = []
        for tr in self.tracks:
            idle = t - tr.t_last
            if tr.confirmed:
                alive = idle <= st.coast_s
            else:
                alive = idle <= st.tentative_coast_s and t - tr.t_birth <= st.tentative_s
            if alive:
                keep.append(tr)
        # duplicates: of two tracks closer than duplicate_m at t, keep the one with more hits
        keep.sort(key=lambda tr: (-tr.hits, tr.id))
        out: list[Track] = []
        for tr in keep:
            if not self._near(t, tr.position_at(t), out, st.duplicate_m):
                out.append(tr)
        out.sort(key=lambda tr: tr.id)
        self.tracks = out
