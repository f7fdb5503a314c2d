"""Frame change and the elevation-consistency ground model (S2.5)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from racing.perception import GroundSettings, remove_ground, sensor_to_body

from . import MOUNT, lidar_cloud, lidar_rays


def test_sensor_to_body_applies_the_mount() -> None:
    p = np.array([[1.0, 0.0, 0.0, 9.0], [0.0, 2.0, -1.0, 9.0]])
    out = sensor_to_body(p, np.array([2.0, 1.0, 0.5, math.pi / 2]))
    np.testing.assert_allclose(out, [[2.0, 2.0, 0.5], [0.0, 1.0, -0.5]], atol=1e-12)


def test_flat_ground_is_removed_and_a_car_is_kept() -> None:
    cloud = lidar_cloud([(20.0, 0.0, 0.0, 5.0, 1.9, 1.0)])
    p = sensor_to_body(cloud, MOUNT)
    gm = remove_ground(p, origin=(0.5, 0.0))
    on_car = (np.abs(p[:, 0] - 20.0) < 2.6) & (np.abs(p[:, 1]) < 1.0) & (p[:, 2] > 0.05)
    assert gm.ground[np.abs(p[:, 2]) < 0.05].mean() > 0.999
    assert not gm.ground[on_car & (p[:, 2] > 0.25)].any()
    np.testing.assert_allclose(gm.plane, [0.0, 0.0, 0.0], atol=0.03)


def _plane_cloud(a: float, b: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Rays of the LiDAR (at 1.1 m, body frame x 0.5) onto the plane z = a x + b y, plus a
    post 0.3–1.0 m above the plane at (25, 3); body-frame points and the post mask."""
    dirs, _ = lidar_rays()
    o = np.array([0.5, 0.0, 1.1])
    denom = dirs[:, 2] - a * dirs[:, 0] - b * dirs[:, 1]
    t = (a * o[0] + b * o[1] - o[2]) / np.where(np.abs(denom) > 1e-9, denom, -1e-9)
    keep = (t > 1.0) & (t < 120.0)
    ground = o + dirs[keep] * t[keep, None]
    rng = np.random.default_rng(seed)
    ground[:, 2] += rng.normal(0.0, 0.01, ground.shape[0])
    zp = np.linspace(0.3, 1.0, 12)
    post = np.column_stack((np.full(12, 25.0), np.full(12, 3.0), a * 25.0 + b * 3.0 + zp))
    return np.vstack((ground, post)), np.r_[np.zeros(len(ground), bool), np.ones(12, bool)]


@pytest.mark.parametrize(
    ("bank_deg", "slope_deg"), [(0.0, 0.0), (6.0, 0.0), (0.0, 5.0), (4.0, -3.0)]
)
def test_banked_and_sloped_ground_is_removed(bank_deg: float, slope_deg: float) -> None:
    a, b = math.tan(math.radians(slope_deg)), math.tan(math.radians(bank_deg))
    p, post = _plane_cloud(a, b)
    gm = remove_ground(p, origin=(0.5, 0.0))
    assert gm.ground[~post].mean() > 0.995
    assert not gm.ground[post].any()
    np.testing.assert_allclose(gm.plane, [a, b, 0.0], atol=0.03)


def test_without_the_near_field_plane_a_bank_is_not_removed() -> None:
    """The reason for the plane refinement: a flat start rejects the banked first rings."""
    b = math.tan(math.radians(6.0))
    p, post = _plane_cloud(0.0, b)
    flat = remove_ground(p, GroundSettings(min_plane_cells=10**9), origin=(0.5, 0.0))
    assert flat.ground[~post].mean() < 0.9


def test_a_step_higher_than_h_th_is_not_ground() -> None:
    """Δz_max = min(Δr tan(slope_max), h_th − ε): a 0.4 m kerb-like step at 30 m stays."""
    p, _ = _plane_cloud(0.0, 0.0)
    step = (p[:, 0] > 30.0) & (np.abs(p[:, 1]) < 3.0)
    p[step, 2] += 0.4
    gm = remove_ground(p, origin=(0.5, 0.0))
    assert not gm.ground[step].any()
    assert gm.ground[~step].mean() > 0.995


def test_settings_are_validated() -> None:
    with pytest.raises(ValueError):
        GroundSettings(epsilon=0.3, h_th=0.2)
