"""The viser scene: track, cars and candidates drawn from a store (a real viser server)."""

from __future__ import annotations

import numpy as np

from dashboard import SceneInfo, Store
from dashboard.scene import (
    LIDAR_MAX_POINTS,
    Scene,
    height_colors,
    lidar_points,
    polyline_segments,
    score_colors,
)
from racing.track import load_track
from schemas import GroundTruth, LidarScan, VehicleTruth

from .conftest import candidates, ego


def test_polyline_segments_join_consecutive_points() -> None:
    xy = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    open_ = polyline_segments(xy, closed=False)
    closed = polyline_segments(xy, closed=True)
    assert open_.shape == (2, 2, 3) and closed.shape == (3, 2, 3)
    assert np.array_equal(closed[-1, :, :2], [[1.0, 1.0], [0.0, 0.0]])


def test_score_colours_run_red_to_green_and_rejected_are_grey() -> None:
    c = score_colors(np.array([0.0, 1.0, 2.0, 5.0]), np.array([False, False, False, True]))
    assert tuple(c[0]) == (255, 60, 40) and tuple(c[2]) == (0, 255, 40)
    assert tuple(c[3]) == (90, 90, 90)


def test_lidar_points_are_moved_by_the_mount_strided_and_finite() -> None:
    pts = np.array([[10.0, 0.0, -1.0, 0.5], [np.nan, 0.0, 0.0, 0.1], [0.0, 2.0, 0.0, 0.2]])
    body = lidar_points(pts, np.array([1.0, 0.0, 1.5, np.pi / 2]))
    # yaw 90°: sensor x → body y; the NaN return is dropped
    assert body.dtype == np.float32 and body.shape == (2, 3)
    assert np.allclose(body, [[1.0, 10.0, 0.5], [-1.0, 0.0, 1.5]], atol=1e-6)
    many = np.random.default_rng(0).normal(size=(3 * LIDAR_MAX_POINTS + 7, 4))
    assert len(lidar_points(many, np.zeros(4))) <= LIDAR_MAX_POINTS
    assert lidar_points(np.zeros((5, 2)), np.zeros(4)).shape == (0, 3)
    c = height_colors(np.array([-1.0, 0.0, 2.0, 9.0]))
    assert c.dtype == np.uint8 and (c[0] == c[1]).all() and (c[2] == c[3]).all()
    assert c[2, 1] > c[1, 1]


def test_the_scene_draws_what_the_store_holds() -> None:
    from tests.conftest import free_port

    st = Store()
    info = SceneInfo()
    scene = Scene(st, info, port=free_port(), hz=20.0)
    try:
        assert info.port == scene.server.get_port()
        scene.set_track(load_track("yas_north"), None)
        st.on_ego(ego(1.0))
        truth = GroundTruth(
            ego=VehicleTruth(id=0, x=50.0, y=2.0, psi=0.1, vx=40.0, vy=0.0, r=0.0),
            opponents=[
                VehicleTruth(id=i, x=80.0 + 10 * i, y=0.0, psi=0.0, vx=35.0, vy=0.0, r=0.0)
                for i in (1, 2)
            ],
        )
        st.on_truth(truth)
        st.on_candidates(candidates(1.0))
        scene.update()
        assert info.candidates_drawn == 1 and info.frames == 1
        assert set(scene._cars) == {"/cars/ego", "/cars/opponents/1", "/cars/opponents/2"}
        assert scene._candidates.visible and scene._futures.visible
        assert np.asarray(scene._candidates.points).shape == (36 * 29, 2, 3)
        scene.update()  # the same candidates are not drawn twice
        assert info.candidates_drawn == 1
        st.on_truth(truth.model_copy(update={"opponents": truth.opponents[:1]}))
        scene.update()
        assert "/cars/opponents/2" not in scene._cars
        # LiDAR: received, but drawn only once the checkbox is on
        sweep = np.random.default_rng(1).uniform(-20, 20, size=(500, 4)).astype(np.float32)
        st.on_lidar(LidarScan(t_meas=1.0, points=sweep, mount=np.array([1.0, 0.0, 1.5, 0.0])))
        scene.update()
        assert scene._lidar is None
        scene.show_lidar.value = True
        scene.update()
        assert scene._lidar is not None and scene._lidar.visible
        assert np.asarray(scene._lidar.points).shape == (500, 3)
        scene.show_lidar.value = False
        scene.update()
        assert not scene._lidar.visible
    finally:
        scene.stop()
