"""Common vehicle frame and ground removal (S2.5, eq. for Δz_max).

Points arrive in their sensor frame (``docs/conventions.md``: x forward, y left, z up) and
are moved into the body frame with the sensor's mounting pose ``(x, y, z, yaw)``. The body
frame's z = 0 is the ground under the car (the LiDAR sits ``mount z`` above it).

Ground removal is the radial-bin elevation-consistency model of S2.5, on heights ``h``
above a near-field plane (below). Around the sensor the x-y plane is cut into
``n_sectors`` azimuth sectors and radial bins ``dr`` wide; the lowest point of each
(sector, bin) cell is the ground candidate. Walking outwards along a sector from
``r_near``, a cell's lowest point is accepted as ground when it rises by no more than

    Δz_max = min(Δr · tan(slope_max), h_th − ε)

above the last accepted ground height, ``Δr`` being the radial distance to that last
accepted cell (so empty bins widen the allowance, up to the cap ``h_th − ε``). A rejected
cell keeps the last ground height. A point is ground when it lies less than ``h_th``
above its cell's ground height.

Near-field plane refinement: inside ``r_near`` the cells' lowest points are fitted with a
plane ``z = a x + b y + c`` by least squares, refitted on the cells within 4, 2 and 1 ×
``h_th`` of the previous fit (an object standing in the near field leaves high lowest points
that the trimming drops; a plane steeper than ``slope_max`` is refused for the flat
``z = ground_z0``). Near-field points are ground when less than ``h_th`` above the plane,
and the walk runs on the heights above the plane extended outwards: a banked or sloped
road is removed where a flat start would reject the first rings, and where the far rings,
15 m apart at 50 m, rise by more than the cap between them (1.3 m on a 5° climb). Changes
of slope beyond the near field are what the walk itself follows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from .kernels import ground_walk

__all__ = ["GroundModel", "GroundSettings", "remove_ground", "sensor_to_body"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class GroundSettings:
    """The elevation-consistency model of S2.5 and its near-field plane."""

    slope_max_deg: float = 8.0  # [deg] slope_max, steepest admissible ground slope
    h_th: float = 0.2  # [m] h_th, a point this far above the local ground is an obstacle
    epsilon: float = 0.04  # [m] ε, safety margin under h_th of the per-ring rise cap
    dr: float = 1.0  # [m] radial bin width Δr
    n_sectors: int = 360  # [-] azimuth sectors (1° each by default)
    r_max: float = 130.0  # [m] farthest radial bin; points beyond are never ground
    r_near: float = 15.0  # [m] near-field radius of the plane refinement
    ground_z0: float = 0.0  # [m] ground height under the car, body frame (no plane fit)
    min_plane_cells: int = 20  # [-] fewer near-field cells: keep the flat z = ground_z0

    def __post_init__(self) -> None:
        if not (0.0 < self.epsilon < self.h_th):
            raise ValueError("need 0 < epsilon < h_th")
        if not (0.0 < self.slope_max_deg < 45.0):
            raise ValueError("slope_max_deg must be in (0, 45)")
        if self.dr <= 0.0 or self.n_sectors < 1 or self.r_near >= self.r_max:
            raise ValueError("need dr > 0, n_sectors >= 1 and r_near < r_max")


class GroundModel(NamedTuple):
    """Result of :func:`remove_ground`."""

    ground: NDArray[np.bool_]  # (N,) True for ground points
    plane: FloatArray  # (3,) near-field plane a, b, c of z = a x + b y + c (body frame)
    z_ground: FloatArray  # (N,) local ground height under each point [m]


def sensor_to_body(points: NDArray[np.floating], mount: NDArray[np.floating]) -> FloatArray:
    """Sensor-frame points (N, ≥3) → body-frame x, y, z (N, 3) [m].

    ``mount`` (4,) is the sensor pose in the body frame, x, y, z [m] and yaw [rad]:
    ``p_b = R(yaw) p_s + t`` (docs/conventions.md, rotations map child to parent).
    """
    p = np.asarray(points, dtype=np.float64)[:, :3]
    mx, my, mz, myaw = (float(v) for v in np.asarray(mount, dtype=np.float64)[:4])
    c, s = math.cos(myaw), math.sin(myaw)
    out = np.empty_like(p)
    out[:, 0] = c * p[:, 0] - s * p[:, 1] + mx
    out[:, 1] = s * p[:, 0] + c * p[:, 1] + my
    out[:, 2] = p[:, 2] + mz
    return out


def _fit_plane(xyz: FloatArray, h_th: float) -> FloatArray:
    """Least-squares plane z = a x + b y + c through ``xyz`` (M, 3), refitted on the points
    within 4, 2 and 1 × ``h_th`` of the previous fit → (a, b, c)."""
    keep = np.ones(xyz.shape[0], dtype=bool)
    coef = np.zeros(3)
    for thr in (4.0 * h_th, 2.0 * h_th, h_th):
        if keep.sum() < 3:
            break
        A = np.column_stack((xyz[keep, 0], xyz[keep, 1], np.ones(int(keep.sum()))))
        coef = np.linalg.lstsq(A, xyz[keep, 2], rcond=None)[0]
        res = xyz[:, 2] - (coef[0] * xyz[:, 0] + coef[1] * xyz[:, 1] + coef[2])
        keep = np.abs(res) < thr
    return np.asarray(coef, dtype=np.float64)


def remove_ground(
    p: FloatArray,
    settings: GroundSettings | None = None,
    *,
    origin: tuple[float, float] = (0.0, 0.0),
) -> GroundModel:
    """Classify body-frame points ``p`` (N, 3) [m] into ground / non-ground (S2.5).

    Args:
        p: (N, 3) body-frame points.
        settings: the model's thresholds.
        origin: x, y [m] of the sensor in the body frame; the radial bins are centred here
            (the LiDAR's rings are circles around it).
    """
    st = settings or GroundSettings()
    n = p.shape[0]
    dx, dy = p[:, 0] - origin[0], p[:, 1] - origin[1]
    r = np.hypot(dx, dy)
    n_bins = math.ceil(st.r_max / st.dr)
    k = np.minimum((r / st.dr).astype(np.int64), n_bins)  # n_bins: beyond r_max
    sec = ((np.arctan2(dy, dx) + math.pi) / (2.0 * math.pi) * st.n_sectors).astype(np.int64)
    sec = np.clip(sec, 0, st.n_sectors - 1)
    cell = sec * (n_bins + 1) + k
    n_cells = st.n_sectors * (n_bins + 1)

    def cell_min(values: FloatArray, where: NDArray[np.bool_] | None = None) -> FloatArray:
        out = np.full(n_cells, np.inf)
        if where is None:
            np.minimum.at(out, cell, values)
        else:
            np.minimum.at(out, cell[where], values[where])
        return out.reshape(st.n_sectors, n_bins + 1)

    # near-field plane from the cells' lowest points
    k_near = math.ceil(st.r_near / st.dr)
    z_min = cell_min(p[:, 2], k < k_near)
    near_cells = np.isfinite(z_min[:, :k_near])
    plane = np.array([0.0, 0.0, st.ground_z0])
    if near_cells.sum() >= st.min_plane_cells:
        i_sec, i_bin = np.nonzero(near_cells)
        az_c = (i_sec + 0.5) / st.n_sectors * 2.0 * math.pi - math.pi
        r_c = (i_bin + 0.5) * st.dr
        cand = np.column_stack(
            (
                origin[0] + r_c * np.cos(az_c),
                origin[1] + r_c * np.sin(az_c),
                z_min[i_sec, i_bin],
            )
        )
        fitted = _fit_plane(cand, st.h_th)
        if math.hypot(fitted[0], fitted[1]) <= math.tan(math.radians(st.slope_max_deg)):
            plane = fitted
    z_plane = plane[0] * p[:, 0] + plane[1] * p[:, 1] + plane[2]
    h = p[:, 2] - z_plane  # height above the near-field plane

    # outward walk per sector on h: eq. Δz_max = min(Δr tan(slope_max), h_th − ε)
    h_min = cell_min(h)
    tan_s = math.tan(math.radians(st.slope_max_deg))
    h_g = ground_walk(h_min, k_near, st.dr, tan_s, st.h_th - st.epsilon)
    h_local = h_g.ravel()[cell]
    ground = h - h_local < st.h_th
    return GroundModel(ground=ground.reshape(n), plane=plane, z_ground=z_plane + h_local)
