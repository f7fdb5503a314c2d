"""The perception node on LocalBus beside the simulator: tracked opponents where they are."""

from __future__ import annotations

import math

import pytest

from racing.control import ControlLoopSettings
from racing.perception import EgoPose, PerceptionSettings
from schemas import GroundTruth, SimCommand, SimControlRequest, TrackedObjects
from services.nodes.controller import ControllerNode, ControllerSettings
from services.nodes.echo import Echo
from services.nodes.perception import PerceptionNode, PerceptionServiceSettings, parser
from services.nodes.sim_bridge import SimBridge, SimBridgeSettings
from services.runtime import LocalBus


def test_objects_follow_the_opponents() -> None:
    bus = LocalBus()
    bus.add(SimBridge(SimBridgeSettings(mode="idle", truth_hz=50.0)))
    bus.add(
        ControllerNode(
            ControllerSettings(reference="raceline", state_source="ground_truth"),
            ControlLoopSettings(),
        )
    )
    node = bus.add(
        PerceptionNode(PerceptionServiceSettings(pose_source="ground_truth"), PerceptionSettings())
    )
    objects: list[TrackedObjects] = []
    truth: list[GroundTruth] = []
    sink = Echo([])
    sink.subscribe("state/objects", objects.append)
    sink.subscribe("sim/ground_truth", truth.append)
    bus.add(sink)
    reply = sink.query(
        "sim/control", SimControlRequest(command=SimCommand.reset, seed=1, n_opponents=3)
    )
    assert reply is not None and reply.ok
    bus.run_until(4.0)
    assert 35 <= len(objects) <= 41  # one per LiDAR sweep (10 Hz)
    assert node.skipped == 0
    last, gt = objects[-1], truth[-1]
    ego = gt.ego
    c, s = math.cos(ego.psi), math.sin(ego.psi)
    near = [o for o in gt.opponents if math.hypot(o.x - ego.x, o.y - ego.y) < 50.0]
    assert near, "the scenario has no opponent within 50 m"
    for o in near:  # every near opponent is tracked within a metre (vehicle frame)
        xb = c * (o.x - ego.x) + s * (o.y - ego.y)
        yb = -s * (o.x - ego.x) + c * (o.y - ego.y)
        d = min(math.hypot(t.x - xb, t.y - yb) for t in last.objects)
        assert d < 1.0, f"opponent {o.id} at ({xb:.1f}, {yb:.1f}) m: nearest track {d:.2f} m"
    assert all(t.confirmed and t.cov.shape == (5, 5) for t in last.objects)
    assert len({t.id for t in last.objects}) == len(last.objects)
    assert all(-1500 < t.ds < 1500 for t in last.objects)  # Frenet from sim/track


def test_settings_and_pose_lookup() -> None:
    args = parser().parse_args(["--pose-source", "ground_truth", "--pose-max-age-s", "0.05"])
    assert args.pose_source == "ground_truth" and args.pose_max_age_s == 0.05
    with pytest.raises(ValueError, match="pose_buffer_s"):
        PerceptionServiceSettings(pose_buffer_s=0.05, pose_max_age_s=0.1)


def test_a_scan_is_placed_between_the_estimates_around_it_unless_they_are_too_old() -> None:
    node = PerceptionNode(PerceptionServiceSettings(pose_max_age_s=0.1), PerceptionSettings())
    node._pose(EgoPose(1.0, 0.0, 0.0, 0.0, 20.0, 0.0, 0.0, 0.0))
    node._pose(EgoPose(1.02, 0.4, 0.0, 0.0, 20.0, 0.0, 0.0, 0.4))
    node._pose(EgoPose(1.5, 10.0, 0.0, 0.0, 20.0, 0.0, 0.0, 10.0))  # after a 0.48 s hole
    mid = node.pose_at(1.01)
    assert mid is not None and abs(mid.x - 0.2) < 1e-12 and mid.t == 1.01
    assert node.pose_at(1.3) is None  # the newest estimate before it is 0.28 s old
    late = node.pose_at(1.55)
    assert late is not None and late.x == 10.0  # newer than the last one, but close
    assert node.pose_at(0.95) is not None and node.pose_at(0.8) is None  # before the first
