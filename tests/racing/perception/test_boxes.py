"""Oriented boxes from LiDAR clusters, merging and rejection (S2.5, eqs. C v_j = λ_j v_j,
R_obb)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from racing.perception import (
    Box,
    BoxSettings,
    boxes_from_clusters,
    cluster_points,
    fit_box,
    merge_clusters,
    remove_ground,
    sensor_to_body,
)

from . import MOUNT, BoxSpec, lidar_cloud


def detect(boxes: list[BoxSpec], prior: float = 0.0, st: BoxSettings | None = None) -> list[Box]:
    """The LiDAR front end on a raycast sweep of ``boxes`` (body frame)."""
    p = sensor_to_body(lidar_cloud(boxes), MOUNT)
    gm = remove_ground(p, origin=(0.5, 0.0))
    q = p[~gm.ground]
    lab = cluster_points(q, origin=MOUNT[:3])

    def psi_prior(x: float, y: float) -> float:
        return prior

    lab = merge_clusters(q, lab, st, psi_prior=psi_prior)
    return boxes_from_clusters(
        q, lab, gm.z_ground[~gm.ground], st, sensor_xy=(0.5, 0.0), psi_prior=psi_prior
    )


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@pytest.mark.parametrize(
    ("x", "y", "psi_deg"),
    [
        (20.0, 0.0, 0.0),  # rear face only (I-shape)
        (15.0, 6.0, 10.0),  # rear and left side (L-shape)
        (-25.0, -3.0, -5.0),  # front and side, behind
        (3.0, 5.0, 0.0),  # alongside: the whole side
        (12.0, -4.0, 30.0),  # turned 30° (L-shape, both faces long)
        (60.0, 2.0, 0.0),  # far: one or two rings
    ],
)
def test_known_boxes_are_recovered(x: float, y: float, psi_deg: float) -> None:
    psi = math.radians(psi_deg)
    boxes = detect([(x, y, psi, 5.0, 1.9, 1.0)])
    assert len(boxes) == 1
    b = boxes[0]
    assert math.hypot(b.x - x, b.y - y) < 0.2
    assert abs(_wrap(b.psi - psi)) < math.radians(3.0)
    assert b.length == pytest.approx(5.0, abs=0.15)
    assert b.width == pytest.approx(1.9, abs=0.15)
    assert 0.5 < b.height < 1.05  # the highest ring on the car: one ring at 60 m


def test_rear_view_centre_moves_back_by_half_a_length() -> None:
    """Fix 3: only the rear face at x = 17.5 is visible; the centre is 2.5 m beyond it."""
    rng = np.random.default_rng(0)
    xy = np.column_stack((np.full(40, 17.5), rng.uniform(-0.95, 0.95, 40)))
    b = fit_box(xy, 1.0, psi_prior=0.0)
    assert b.x == pytest.approx(20.0, abs=0.01)
    assert b.length_seen < 0.05 and b.length == 5.0
    assert abs(b.psi) < math.radians(0.5)  # the face's PCA axis is its width: the prior picks


def test_pure_pca_without_the_l_shape_refinement_is_biased() -> None:
    """Fix 1: the closeness search straightens the PCA angle of an L-shaped view."""
    psi = math.radians(30.0)
    raw = detect([(12.0, -4.0, psi, 5.0, 1.9, 1.0)], st=BoxSettings(refine_deg=0.0))
    fixed = detect([(12.0, -4.0, psi, 5.0, 1.9, 1.0)])
    assert abs(_wrap(fixed[0].psi - psi)) < abs(_wrap(raw[0].psi - psi))


def test_side_by_side_cars_are_not_merged() -> None:
    """Seen from behind, two cars 1.1 m apart would make one 4.9 m 'side' across the track;
    the heading prior keeps them apart."""
    boxes = detect([(25.0, 1.5, 0.0, 5.0, 1.9, 1.0), (25.0, -1.5, 0.0, 5.0, 1.9, 1.0)])
    assert len(boxes) == 2
    assert sorted(b.y for b in boxes) == pytest.approx([-1.5, 1.5], abs=0.2)


@pytest.mark.parametrize(
    "thing",
    [
        (30.0, 0.0, math.pi / 2, 16.0, 0.5, 1.2),  # a wall across the view: too long
        (20.0, -6.0, 0.0, 0.4, 0.4, 3.5),  # a post: too tall
        (25.0, 3.0, 0.0, 4.0, 1.5, 0.15),  # a kerb-high slab: too low
    ],
)
def test_geometrically_inconsistent_objects_are_rejected(thing: BoxSpec) -> None:
    assert detect([thing]) == []


def test_fragments_of_one_car_are_merged() -> None:
    """Two clusters 1.5 m apart along one car's side merge; the box has the car's size."""
    rng = np.random.default_rng(1)
    a = np.column_stack((rng.uniform(10.0, 12.0, 60), np.full(60, 3.0), rng.uniform(0.3, 1.0, 60)))
    b = np.column_stack((rng.uniform(13.5, 14.8, 40), np.full(40, 3.0), rng.uniform(0.3, 1.0, 40)))
    p = np.vstack((a, b))
    lab = np.r_[np.zeros(60, np.int64), np.ones(40, np.int64)]
    merged = merge_clusters(p, lab, psi_prior=lambda x, y: 0.0)
    assert (merged == merged[0]).all()
    apart = np.vstack((a, b + np.array([8.0, 0.0, 0.0])))  # 9.5 m long together: two objects
    assert len(set(merge_clusters(apart, lab).tolist())) == 2
