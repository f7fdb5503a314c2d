"""Estimated world state: ego (S2.1–S2.4, S2.6), residuals (S9), objects (S2.5)."""

from __future__ import annotations

from pydantic import Field

from .base import Message, NDArray, Struct

__all__ = [
    "EgoState",
    "ResidualChannel",
    "Residuals",
    "SensorAvailability",
    "TrackedObject",
    "TrackedObjects",
]


class EgoState(Message):
    """The ego state x_t (S2.6) as the localizer estimates it.

    ``cov`` is the covariance of [x, y, psi, vx, vy, r] (6, 6), from the
    square-root factor of eq. supp_factorized_cov.
    """

    x: float  # [m] world frame
    y: float  # [m]
    z: float = 0.0  # [m]
    psi: float  # [rad]
    vx: float  # [m/s] body frame
    vy: float  # [m/s]
    r: float  # [rad/s]
    a_x: float = 0.0  # [m/s²] body frame, gravity removed
    a_y: float = 0.0  # [m/s²]
    s: float = 0.0  # [m] Frenet progress
    l: float = 0.0  # [m] Frenet lateral offset, left positive  # noqa: E741
    cov: NDArray = Field(description="(6, 6) covariance of x, y, psi, vx, vy, r")
    b_g: NDArray | None = Field(default=None, description="(3,) gyro bias [rad/s]")
    b_a: NDArray | None = Field(default=None, description="(3,) accelerometer bias [m/s²]")
    valid: bool = True  # False until initialised or after divergence


class ResidualChannel(Struct):
    """One measurement channel's innovation (S2.4, S9.3)."""

    name: str  # e.g. "gnss_pos", "lidar_psi", "optical_vx"
    group: str  # "gnss" | "lidar" | "kis" | "wheels" | "imu"
    t_meas: float  # [s]
    innovation: NDArray = Field(description="(m,) measurement minus prediction, channel units")
    nis: float  # [-] normalised innovation squared
    huber_weight: NDArray = Field(description="(m,) Huber weights of eq. supp_huber_weight")
    accepted: bool = True  # False if discarded (too late, gated)


class SensorAvailability(Struct):
    """The availability flags s of S9.1 (True = valid and up to date)."""

    imu: bool = False
    gnss: bool = False
    lidar: bool = False
    wheels: bool = False
    kis: bool = False  # optical (Kistler-like) speed


class Residuals(Message):
    """Per-channel innovations and sensor availability for the safety monitor (S9)."""

    channels: list[ResidualChannel] = Field(default_factory=list)
    availability: SensorAvailability = Field(default_factory=SensorAvailability)
    v_est: float = 0.0  # [m/s] estimator speed magnitude, eq. for e_ke
    discarded_late: int = 0  # delayed measurements discarded so far (S2.3)


class TrackedObject(Struct):
    """One tracked opponent (S2.5): vehicle frame and Frenet coordinates."""

    id: int  # stable track id
    x: float  # [m] vehicle (body) frame, forward
    y: float  # [m] vehicle frame, left
    psi: float  # [rad] heading relative to the ego heading
    vx: float  # [m/s] velocity in the vehicle frame, relative to ground
    vy: float  # [m/s]
    length: float  # [m]
    width: float  # [m]
    s: float  # [m] Frenet progress of the opponent
    l: float  # [m]  # noqa: E741
    ds: float  # [m] s_opponent − s_ego, wrapped to (−L/2, L/2]
    dl: float  # [m] l_opponent − l_ego
    dv: float  # [m/s] opponent speed minus ego speed along the track
    cov: NDArray = Field(description="(5, 5) covariance of x, y, vx, vy, psi")
    confirmed: bool = True
    age: float = 0.0  # [s] since birth
    sources: list[str] = Field(
        default_factory=list
    )  # modalities that updated it last: lidar, radar


class TrackedObjects(Message):
    """o_t: the set of tracked opponents (S2.5, S2.6)."""

    objects: list[TrackedObject] = Field(default_factory=list)
    ego_s: float = 0.0  # [m] ego progress used for ds
