"""Spherical-voxel connected components (S2.5, eq. for (r, az, el))."""

from __future__ import annotations

import math

import numpy as np

from racing.perception import LIDAR_CLUSTERS, ClusterSettings, cluster_points


def _blob(centre: tuple[float, float, float], n: int, spread: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.asarray(centre) + rng.uniform(-spread, spread, (n, 3))


def test_separate_objects_get_separate_labels_and_small_ones_go() -> None:
    a = _blob((20.0, 0.0, 0.5), 200, 0.3, 0)
    b = _blob((20.0, 4.0, 0.5), 200, 0.3, 1)  # 11° apart in azimuth
    c = _blob((40.0, -10.0, 0.5), 2, 0.01, 2)  # below min_points
    lab = cluster_points(np.vstack((a, b, c)), LIDAR_CLUSTERS)
    assert len(set(lab[:200])) == 1 and len(set(lab[200:400])) == 1
    assert lab[0] != lab[200] and lab[0] >= 0 and lab[200] >= 0
    assert (lab[400:] == -1).all()
    assert lab.max() == 1


def test_voxels_grow_with_range() -> None:
    """Two points 0.5 m apart laterally: separate at 5 m (5.7° ≫ reach), joined at 100 m."""
    st = ClusterSettings(min_points=1)
    near = cluster_points(np.array([[5.0, 0.0, 0.0], [5.0, 0.5, 0.0]]), st)
    far = cluster_points(np.array([[100.0, 0.0, 0.0], [100.0, 0.5, 0.0]]), st)
    assert near[0] != near[1]
    assert far[0] == far[1]


def test_azimuth_wraps_around_behind_the_sensor() -> None:
    eps = math.radians(0.1)
    p = np.array(
        [
            [-30 * math.cos(eps), 30 * math.sin(eps), 0.0],
            [-30 * math.cos(eps), -30 * math.sin(eps), 0.0],
        ]
    )
    lab = cluster_points(p, ClusterSettings(min_points=1))
    assert lab[0] == lab[1] == 0


def test_labels_are_deterministic_and_empty_input_is_fine() -> None:
    p = np.vstack((_blob((10.0, 3.0, 0.5), 50, 0.2, 3), _blob((-15.0, 0.0, 0.5), 50, 0.2, 4)))
    np.testing.assert_array_equal(cluster_points(p), cluster_points(p.copy()))
    assert cluster_points(np.zeros((0, 3))).shape == (0,)
