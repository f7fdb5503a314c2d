"""The whole pipeline on the simulator's own LiDAR and radar (S2.5): IDs through a
crossing, radar-only stretches, and the output's frames and Frenet coordinates."""

from __future__ import annotations

import math

import numpy as np
import pytest

from racing.perception import EgoPose, Perception
from racing.sim.sensors import BoxTruth
from racing.track import load_track
from schemas import EgoState, SensorFault, TrackedObject

from . import drive

V = 40.0  # [m/s] ego speed along world +x


def _match(objects: list[TrackedObject], x: float, y: float) -> TrackedObject | None:
    near = [o for o in objects if math.hypot(o.x - x, o.y - y) < 1.0]
    return near[0] if len(near) == 1 else None


def test_two_opponents_crossing_laterally_keep_their_ids() -> None:
    """A at 15 m and B at 24 m ahead swap sides at ±3 m/s; B passes behind A in the LiDAR's
    view. After confirmation each keeps one ID, and the two never share one."""

    def opponents(t: float) -> tuple[BoxTruth, ...]:
        ya, yb = -4.5 + 3.0 * t, 4.5 - 3.0 * t
        psi_a, psi_b = math.atan2(3.0, V), math.atan2(-3.0, V)
        return (
            BoxTruth(1, V * t + 15.0, ya, psi_a, V, 3.0),
            BoxTruth(2, V * t + 24.0, yb, psi_b, V, -3.0),
        )

    _, sweeps = drive(3.0, opponents)
    ids: dict[int, set[int]] = {1: set(), 2: set()}
    seen = {1: 0, 2: 0}
    scored = [(t, objects, truth) for t, objects, truth in sweeps if t >= 0.3]
    for t, objects, truth in scored:
        for b in truth:
            ob = _match(objects, b.x - V * t, b.y)  # body frame: the ego is at (V t, 0)
            if ob is not None:
                ids[b.id].add(ob.id)
                seen[b.id] += 1
    assert len(ids[1]) == 1 and len(ids[2]) == 1
    assert ids[1] != ids[2]
    assert min(seen.values()) >= 0.9 * len(scored)  # B's track coasts through the overlap


def test_radar_alone_keeps_a_track_alive() -> None:
    """LiDAR drops out for 2 s (twice the coast time): the radar alone holds the opponent,
    same ID, and the LiDAR finds it again under that ID."""

    def opponents(t: float) -> tuple[BoxTruth, ...]:
        return (BoxTruth(1, V * t + 30.0 + 2.0 * t, 1.5, 0.0, V + 2.0, 0.0),)

    dropout = SensorFault(sensor="lidar", kind="dropout", start=1.0, duration=2.0)
    per, sweeps = drive(4.0, opponents, faults=(dropout,))
    assert all(t < 1.0 + 1e-9 or t >= 3.0 - 1e-9 for t, _, _ in sweeps)
    before = [objs for t, objs, _ in sweeps if 0.5 < t < 1.0]
    after = [(t, objs) for t, objs, _ in sweeps if t >= 3.0]
    tid = before[-1][0].id
    assert after, "LiDAR back after the dropout"
    for t, objs in after:
        assert [o.id for o in objs] == [tid]
        assert objs[0].x == pytest.approx(30.0 + 2.0 * t, abs=0.5)
    ego = EgoPose(2.9, V * 2.9, 0.0, 0.0, V, 0.0, 0.0)
    mid = per.objects(2.9, ego)  # in the middle of the dropout the track is there, radar-fed
    assert [o.id for o in mid] == [tid]
    assert mid[0].x == pytest.approx(30.0 + 2.0 * 2.9, abs=1.5)
    assert mid[0].vx == pytest.approx(V + 2.0, abs=0.5)


def test_objects_frames_frenet_and_covariance() -> None:
    """Ego and a car 20 m ahead, 1 m left, both on the track's tangent at s = 300 m: vehicle
    frame, relative heading, s / l / ds / dl / dv against the truth, and the covariance."""
    track = load_track("yas_north")
    s0, v_o = 300.0, V + 3.0
    pose, ahead = track.to_cartesian(s0, 0.0), track.to_cartesian(s0 + 20.0, 1.0)
    ex, ey, epsi = float(pose.x), float(pose.y), float(pose.psi)
    ox, oy, opsi = float(ahead.x), float(ahead.y), float(ahead.psi)

    def opponents(t: float) -> tuple[BoxTruth, ...]:
        vxw, vyw = v_o * math.cos(opsi), v_o * math.sin(opsi)
        return (BoxTruth(1, ox + vxw * t, oy + vyw * t, opsi, vxw, vyw),)

    _, sweeps = drive(1.0, opponents, perception=Perception(track=track), start=(ex, ey, epsi, s0))
    t, (ob,), (box,) = sweeps[-1]
    e = (ex + V * math.cos(epsi) * t, ey + V * math.sin(epsi) * t)
    c, s = math.cos(epsi), math.sin(epsi)
    assert ob.x == pytest.approx(c * (box.x - e[0]) + s * (box.y - e[1]), abs=0.2)
    assert ob.y == pytest.approx(-s * (box.x - e[0]) + c * (box.y - e[1]), abs=0.2)
    assert ob.psi == pytest.approx(opsi - epsi, abs=0.03)
    assert ob.vx == pytest.approx(v_o * math.cos(opsi - epsi), abs=0.3)
    fo = track.to_frenet_point(box.x, box.y, s0 + 20.0 + v_o * t)
    fe = track.to_frenet_point(*e, s0 + V * t)
    assert ob.s == pytest.approx(fo.s, abs=0.2) and ob.l == pytest.approx(fo.l, abs=0.2)
    assert ob.ds == pytest.approx(fo.s - fe.s, abs=0.2)
    assert ob.dl == pytest.approx(fo.l - fe.l, abs=0.2)
    dv = v_o * math.cos(opsi - track.interp(fo.s).psi) - V * math.cos(epsi - track.interp(fe.s).psi)
    assert ob.dv == pytest.approx(float(dv), abs=0.3)
    assert ob.confirmed and ob.length == pytest.approx(5.0, abs=0.2)
    assert ob.sources == ["lidar", "radar"]
    cov = np.asarray(ob.cov)
    assert cov.shape == (5, 5)
    np.testing.assert_allclose(cov, cov.T)
    assert np.all(np.linalg.eigvalsh(cov) > 0.0)


def test_ds_wraps_across_the_start_line() -> None:
    track = load_track("yas_north")
    per = Perception(track=track)
    L = track.L
    pose, ahead = track.to_cartesian(L - 10.0, 0.0), track.to_cartesian(15.0, 0.0)
    trk_x = np.array([float(ahead.x), float(ahead.y), 0.0, 0.0, float(ahead.psi)])
    from racing.perception.tracker import Track

    per.tracker.tracks.append(Track(7, trk_x, np.eye(5) * 0.01, 0.0, 0.0, 0.0, 5.0, 1.9, 3, True))
    ego = EgoPose(0.0, float(pose.x), float(pose.y), float(pose.psi), 30.0, 0.0, 0.0, L - 10.0)
    (ob,) = per.objects(0.0, ego)
    assert ob.ds == pytest.approx(25.0, abs=0.1)
    assert ob.dv == pytest.approx(-30.0, abs=0.2)  # parked car, ego at 30 m/s


def test_ego_pose_from_the_localizer_state() -> None:
    msg = EgoState(x=1.0, y=2.0, psi=0.3, vx=20.0, vy=0.5, r=0.1, s=42.0, cov=np.eye(6))
    msg.header.stamp = 12.5
    assert EgoPose.from_state(msg) == EgoPose(12.5, 1.0, 2.0, 0.3, 20.0, 0.5, 0.1, 42.0)


def test_static_radar_clutter_is_removed() -> None:
    """The simulator's radar clutter has the Doppler of the static world: none survives."""
    per, sweeps = drive(1.0, lambda t: ())
    assert per.last_radar is not None and per.last_radar.points.shape[0] > 0
    assert not per.last_radar.moving.any()
    assert all(objs == [] for _, objs, _ in sweeps) and per.tracker.tracks == []


def test_the_region_of_interest_is_the_track_grown_by_the_margin() -> None:
    track = load_track("yas_north")
    region = Perception(track=track).region
    assert region is not None
    s = np.arange(0.0, track.L, 5.0)
    smp = track.interp(s)
    for l_rel, inside in ((0.0, True), (1.0, True), (2.5, True), (5.0, False)):
        left = track.to_cartesian(s, smp.w_left + l_rel if l_rel else 0.0)
        frac = region.contains(left.x, left.y).mean()
        assert frac > 0.97 if inside else frac < 0.1


def test_a_track_set_later_takes_effect() -> None:
    """The service learns the track after start-up: the turn rate and the region follow."""
    per = Perception()
    assert per.tracker.turn_rate is None and per.region is None
    per.track = load_track("yas_north")
    assert per.tracker.turn_rate is not None and per.region is not None
    per.track = None
    assert per.tracker.turn_rate is None and per.region is None


def test_a_pose_between_two_estimates_is_interpolated_along_the_shorter_arc() -> None:
    from racing.perception import EgoPose

    a = EgoPose(1.0, 0.0, 0.0, math.pi - 0.1, 10.0, 0.0, 0.2, 100.0)
    b = EgoPose(1.02, 0.2, 0.0, -math.pi + 0.1, 12.0, 0.0, 0.4, 100.2)
    mid = EgoPose.between(a, b, 1.01)
    assert mid.t == 1.01 and mid.x == 0.1 and mid.vx == 11.0 and abs(mid.s - 100.1) < 1e-12
    assert abs(math.remainder(mid.psi - math.pi, math.tau)) < 1e-12  # across ±π, not through 0
    assert EgoPose.between(a, b, 5.0).x == b.x  # clamped to the interval
