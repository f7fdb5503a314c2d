"""The localizer: sensor messages in, ego state and residuals out (S2.1–S2.4, S2.6).

Turns each sensor message into a :class:`~racing.estimation.Measurement` of S2.2, drives
the :class:`~racing.estimation.Eskf` with the IMU, and reports

* the ego state x_t of S2.6 as :class:`schemas.EgoState` (pose, body velocities, yaw
  rate, body accelerations, the (6, 6) covariance of x, y, ψ, vx, vy, r, and Frenet s, l
  when a track is given);
* :class:`schemas.Residuals` for the safety monitor (S9): per-channel innovations,
  normalised innovations and Huber weights, and the availability flags of S9.1.

Channels (name → group): ``gnss_pos``, ``gnss_psi`` → gnss; ``lidar_pos``, ``lidar_psi``
→ lidar; ``optical_v`` → kis; ``wheels_vx`` → wheels. Positions are 3-D (x, y, z).

The filter starts once a position (GNSS or LiDAR), a heading (GNSS or LiDAR) and a body
velocity (optical, else the front wheels) have been received; until then
``EgoState.valid`` is False. A car that starts moving (a new episode places it at speed)
would otherwise start at rest, and the filter diverges before it has learnt its speed.
Without any velocity sensor for ``init_wait_v_s`` after the pose, it starts at rest with
a one-sigma velocity of ``init_sigma_v_unknown``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from racing.estimation import so3
from racing.estimation.eskf import ChannelReport, Eskf, EskfSettings
from racing.estimation.measurements import Kind, Measurement
from racing.track import Track
from schemas import (
    EgoState,
    Gnss,
    GnssHeading,
    Imu,
    LidarPose,
    OpticalSpeed,
    ResidualChannel,
    Residuals,
    SensorAvailability,
    WheelSpeeds,
)

__all__ = ["Localizer", "LocalizerSettings"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class LocalizerSettings:
    """Sensor models and availability timeouts of the localizer (S2.2, S9.1)."""

    eskf: EskfSettings = field(default_factory=EskfSettings)
    gnss_lever: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [m] antenna, body frame
    lidar_lever: tuple[float, float, float] = (0.5, 0.0, 1.1)  # [m] LiDAR, body frame
    gnss_sigma_min: float = 0.01  # [m] floor under the receiver's reported sigma
    heading_sigma_min: float = 0.002  # [rad] floor under the reported heading sigma
    lidar_sigma_min: float = 0.02  # [m] floor under the matcher's reported sigma
    lidar_fitness_min: float = 0.2  # [-] LiDAR poses with a worse match are ignored
    optical_sigma: float = 0.04  # [m/s] optical ground speed, per axis
    wheel_sigma: float = 0.15  # [m/s] front-wheel speed as vx, at standstill
    wheel_sigma_rel: float = 0.02  # [-] plus this fraction of the speed (tire slip)
    use_wheels: bool = True  # fuse wheel speed (False: only checked by the safety monitor)
    reinit_after_s: float = 0.5  # [s] every position fix rejected this long: start again
    init_wait_v_s: float = 0.3  # [s] wait this long after the pose for a body velocity
    init_sigma_v_unknown: float = 30.0  # [m/s] one-sigma of a start at rest, speed unknown
    timeout_imu: float = 0.05  # [s] no IMU for this long → s_IMU = 0 (S9.1)
    timeout_gnss: float = 0.3  # [s]
    timeout_lidar: float = 0.5  # [s]
    timeout_wheels: float = 0.1  # [s]
    timeout_kis: float = 0.1  # [s] optical speed

    def __post_init__(self) -> None:
        bad = {k: v for k, v in vars(self).items() if isinstance(v, float) and v <= 0.0}
        if bad:
            raise ValueError(f"LocalizerSettings: must be positive: {bad}")


_GROUP_TIMEOUTS = ("imu", "gnss", "lidar", "wheels", "kis")


class Localizer:
    """Sensor messages → :class:`Eskf` → :class:`EgoState` and :class:`Residuals`.

    Call the ``on_*`` method of each message as it arrives; :meth:`on_imu` returns True
    when a new state is ready (:meth:`ego_state`). Times are the messages' ``t_meas``.
    """

    def __init__(self, settings: LocalizerSettings | None = None, track: Track | None = None):
        self.settings = settings or LocalizerSettings()
        self.track = track
        self.eskf = Eskf(self.settings.eskf)
        self.reports: list[ChannelReport] = []  # since the last residuals() call
        self.last_seen: dict[str, float] = {}  # group → t_meas of the newest sample
        self._last_pos: Measurement | None = None
        self._last_psi: Measurement | None = None
        self._v_body0: FloatArray | None = None  # newest optical velocity, else wheels
        self._v_optical = False  # _v_body0 came from the optical sensor (vx and vy)
        self._pose_since: float | None = None  # [s] first IMU sample with a pose to start at
        self._imu: tuple[float, FloatArray, FloatArray] | None = None
        self._s_hint: float | None = None
        self._gated_since: float | None = None  # [s] first of a streak of gated positions
        self.restarts = 0

    def reset(self) -> None:
        """Forget the estimate (a new episode, a divergence); the next position and heading
        fixes start the filter again. Sensor arrival times are kept."""
        self.eskf = Eskf(self.settings.eskf)
        self._last_pos = self._last_psi = self._v_body0 = None
        self._v_optical = False
        self._pose_since = None
        self._imu = None
        self._s_hint = None
        self._gated_since = None

    # ---- inputs --------------------------------------------------------------------------
    def on_imu(self, msg: Imu) -> bool:
        t = msg.t_meas
        gyro, acc = np.asarray(msg.gyro, float), np.asarray(msg.acc, float)
        self.last_seen["imu"] = t
        if self._imu is not None and t <= self._imu[0]:
            return False  # out of order or repeated: the history only grows forward
        self._imu = (t, gyro, acc)
        if not self.eskf.initialized:
            return self._try_initialize(t, gyro, acc)
        reports = self.eskf.on_imu(t, gyro, acc)
        self.reports.extend(reports)
        for r in reports:  # a streak of gated position fixes: the estimate is the suspect
            if r.name.endswith("_pos") and r.accepted:
                self._gated_since = None
            elif r.name.endswith("_pos") and r.reason.startswith("gated"):
                if self._gated_since is None:
                    self._gated_since = r.t_meas
                elif r.t_meas - self._gated_since > self.settings.reinit_after_s:
                    self.restarts += 1
                    self.reset()
                    return False
        return True

    def on_gnss(self, msg: Gnss) -> None:
        st = self.settings
        sigma = np.maximum(np.asarray(msg.sigma, float), st.gnss_sigma_min)
        self.last_seen["gnss"] = msg.t_meas
        self._add(
            Measurement(
                "gnss_pos",
                "gnss",
                Kind.position,
                msg.t_meas,
                np.asarray(msg.p, float),
                sigma,
                lever=np.asarray(st.gnss_lever),
            )
        )

    def on_gnss_heading(self, msg: GnssHeading) -> None:
        sigma = max(msg.sigma, self.settings.heading_sigma_min)
        self.last_seen["gnss"] = msg.t_meas
        self._add(self._yaw("gnss_psi", "gnss", msg.t_meas, msg.psi, sigma))

    def on_lidar_pose(self, msg: LidarPose) -> None:
        st = self.settings
        if msg.fitness < st.lidar_fitness_min:
            return
        self.last_seen["lidar"] = msg.t_meas
        sigma_p = max(msg.sigma_p, st.lidar_sigma_min)
        self._add(
            Measurement(
                "lidar_pos",
                "lidar",
                Kind.position,
                msg.t_meas,
                np.asarray(msg.p, float),
                np.array([sigma_p, sigma_p, 2.0 * sigma_p]),
                lever=np.asarray(st.lidar_lever),
            )
        )
        self._add(self._yaw("lidar_psi", "lidar", msg.t_meas, msg.psi, msg.sigma_psi))

    def on_optical(self, msg: OpticalSpeed) -> None:
        self.last_seen["kis"] = msg.t_meas
        z = np.array([msg.vx, msg.vy])
        self._v_body0, self._v_optical = np.array([msg.vx, msg.vy, 0.0]), True
        sigma = np.full(2, self.settings.optical_sigma)
        self._add(
            Measurement("optical_v", "kis", Kind.body_velocity, msg.t_meas, z, sigma, axes=(0, 1))
        )

    def on_wheels(self, msg: WheelSpeeds) -> None:
        """Front-wheel mean speed as vx (the front axle is not driven: no traction slip)."""
        st = self.settings
        self.last_seen["wheels"] = msg.t_meas
        if not st.use_wheels:
            return
        v = 0.5 * float(msg.omega[0] + msg.omega[1]) * msg.radius
        if not self._v_optical:
            self._v_body0 = np.array([v, 0.0, 0.0])
        sigma = np.array([st.wheel_sigma + st.wheel_sigma_rel * abs(v)])
        self._add(
            Measurement(
                "wheels_vx",
                "wheels",
                Kind.body_velocity,
                msg.t_meas,
                np.array([v]),
                sigma,
                axes=(0,),
            )
        )

    # ---- initialisation --------------------------------------------------------------------
    def _yaw(self, name: str, group: str, t: float, psi: float, sigma: float) -> Measurement:
        return Measurement(name, group, Kind.yaw, t, np.array([psi]), np.array([sigma]))

    def _add(self, meas: Measurement) -> None:
        if meas.kind is Kind.position:
            self._last_pos = meas
        elif meas.kind is Kind.yaw:
            self._last_psi = meas
        if self.eskf.initialized:
            self.eskf.add(meas)

    def _try_initialize(self, t: float, gyro: FloatArray, acc: FloatArray) -> bool:
        st = self.settings
        pos, psi = self._last_pos, self._last_psi
        if pos is None or psi is None:
            return False
        if self._pose_since is None:
            self._pose_since = t
        std = None
        if self._v_body0 is not None:
            v_b = self._v_body0
        elif t - self._pose_since < st.init_wait_v_s:
            return False
        else:
            v_b = np.zeros(3)
            std = st.eskf.initial_std()
            std[6:9] = max(st.init_sigma_v_unknown, st.eskf.init_sigma_v)
        R = so3.rot_z(float(psi.z[0]))
        v = R @ v_b
        # the fix was taken at pos.t_meas: carry it forward at the current velocity
        p = pos.z - R @ pos.lever + v * (t - pos.t_meas)
        self.eskf.initialize(t, R, p, v, omega_m=gyro, a_m=acc, std=std)
        return True

    # ---- outputs ---------------------------------------------------------------------------
    def availability(self, t: float) -> SensorAvailability:
        """The flags s of S9.1: a sensor is available if it was heard from recently."""
        st = self.settings
        timeouts = {
            "imu": st.timeout_imu,
            "gnss": st.timeout_gnss,
            "lidar": st.timeout_lidar,
            "wheels": st.timeout_wheels,
            "kis": st.timeout_kis,
        }
        flags = {
            g: g in self.last_seen and t - self.last_seen[g] <= timeouts[g] for g in _GROUP_TIMEOUTS
        }
        return SensorAvailability(**flags)

    def ego_state(self) -> EgoState:
        """x_t of S2.6 at the newest node; ``valid`` False before initialisation."""
        if not self.eskf.initialized or self._imu is None:
            return EgoState(
                x=0.0, y=0.0, psi=0.0, vx=0.0, vy=0.0, r=0.0, cov=np.eye(6), valid=False
            )
        f, (_, gyro, acc) = self.eskf, self._imu
        x = f.x
        R = x.R
        v_b = R.T @ x.v
        w = gyro - x.b_g
        a_b = acc - x.b_a + R.T @ x.g  # kinematic body acceleration
        psi = so3.yaw(R)
        # J (6, 18): x, y, ψ, vx, vy, r from the error state
        J = np.zeros((6, 18))
        J[0, 3] = J[1, 4] = 1.0
        J[2, 0:3] = so3.yaw_jacobian(R)
        J[3:5, 0:3] = so3.hat(v_b)[0:2]
        J[3:5, 6:9] = R.T[0:2]
        J[5, 11] = -1.0
        cov = J @ f.P @ J.T
        cov[5, 5] += f.settings.sigma_gyro**2
        s = l = 0.0  # noqa: E741
        if self.track is not None:
            fp = self.track.to_frenet_point(float(x.p[0]), float(x.p[1]), self._s_hint)
            s, l = fp.s, fp.l  # noqa: E741
            self._s_hint = s
        return EgoState(
            x=float(x.p[0]),
            y=float(x.p[1]),
            z=float(x.p[2]),
            psi=psi,
            vx=float(v_b[0]),
            vy=float(v_b[1]),
            r=float(w[2]),
            a_x=float(a_b[0]),
            a_y=float(a_b[1]),
            s=s,
            l=l,
            cov=0.5 * (cov + cov.T),
            b_g=x.b_g.copy(),
            b_a=x.b_a.copy(),
            valid=bool(np.all(np.isfinite(cov))),
        )

    def residuals(self, t: float) -> Residuals:
        """Innovations reported since the last call, with availability (S9)."""
        reports, self.reports = self.reports, []
        channels = [
            ResidualChannel(
                name=r.name,
                group=r.group,
                t_meas=r.t_meas,
                innovation=np.asarray(r.innovation, float),
                nis=r.nis,
                huber_weight=np.full(r.innovation.shape[0], r.huber_weight),
                accepted=r.accepted,
            )
            for r in reports
        ]
        v_est = 0.0
        if self.eskf.initialized:
            v_b = self.eskf.x.v_body
            v_est = math.hypot(float(v_b[0]), float(v_b[1]))
        return Residuals(
            channels=channels,
            availability=self.availability(t),
            v_est=v_est,
            discarded_late=self.eskf.counters.discarded_late,
        )
