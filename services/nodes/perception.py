"""perception: opponents from LiDAR and radar, tracked (S2.5; DESIGN §1).

Reads ``sensors/lidar``, ``sensors/radar`` and ``state/ego`` (or ``sim/ground_truth`` with
``--pose-source ground_truth``); publishes ``state/objects`` after every LiDAR sweep. Each
scan is placed with the ego pose at its measurement time (the newest state at or before
``t_meas``, from a short buffer), so the LiDAR's latency does not smear the opponents.
Frenet coordinates come from the ``sim/track`` queryable.
"""

from __future__ import annotations

import argparse
import bisect
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

from racing.perception import EgoPose, Perception, PerceptionSettings
from schemas import EgoState, GroundTruth, LidarScan, RadarScan, TrackedObjects
from services.runtime import Node, add_fleet_args, run_node, setup_logging
from services.runtime.settings import add_settings_args, settings_from_args
from services.runtime.tracks import query_track

__all__ = ["PerceptionNode", "PerceptionServiceSettings", "main", "parser"]


@dataclass(frozen=True)
class PerceptionServiceSettings:
    pose_source: Literal["estimate", "ground_truth"] = "estimate"  # state/ego or sim truth
    pose_buffer_s: float = 0.5  # [s] ego poses kept to place late scans
    pose_max_age_s: float = 0.1  # [s] a scan whose nearest pose is older is skipped
    track_timeout_s: float = 0.5  # [s] wait per sim/track query (Frenet coordinates)
    keep_timings: int = 5000  # [-] frame times kept for benchmarks

    def __post_init__(self) -> None:
        if self.pose_buffer_s <= self.pose_max_age_s:
            raise ValueError("pose_buffer_s must exceed pose_max_age_s")


class PerceptionNode(Node):
    name = "perception"

    def __init__(
        self, settings: PerceptionServiceSettings, perception: PerceptionSettings, **kw: Any
    ) -> None:
        super().__init__(**kw)
        self.settings = settings
        self.perception = Perception(perception)
        self.poses: deque[EgoPose] = deque()
        self.frame_ms: deque[float] = deque(maxlen=settings.keep_timings)
        self.skipped = 0
        self._track_asked = False
        self.out = self.publisher("state/objects")
        if settings.pose_source == "ground_truth":
            self.subscribe("sim/ground_truth", self.on_truth)
        else:
            self.subscribe("state/ego", self.on_ego)
        self.subscribe("sensors/lidar", self.on_lidar)
        self.subscribe("sensors/radar", self.on_radar)

    # ---- ego poses --------------------------------------------------------------------------
    def _pose(self, pose: EgoPose) -> None:
        if self.poses and pose.t <= self.poses[-1].t:
            return
        self.poses.append(pose)
        while self.poses and pose.t - self.poses[0].t > self.settings.pose_buffer_s:
            self.poses.popleft()

    def on_ego(self, msg: EgoState) -> None:
        if msg.valid:
            self._pose(EgoPose.from_state(msg))

    def on_truth(self, msg: GroundTruth) -> None:
        e = msg.ego
        self._pose(EgoPose(msg.header.stamp, e.x, e.y, e.psi, e.vx, e.vy, e.r, e.s))

    def pose_at(self, t: float) -> EgoPose | None:
        """The pose at ``t``, if the newest estimate at or before it (or the oldest after it)
        is close enough: interpolated towards the next estimate where there is one."""
        if not self.poses:
            return None
        times = [p.t for p in self.poses]
        i = bisect.bisect_right(times, t + 1e-9) - 1
        pose = self.poses[max(i, 0)]
        if abs(pose.t - t) > self.settings.pose_max_age_s:
            return None
        if 0 <= i < len(self.poses) - 1:
            return EgoPose.between(pose, self.poses[i + 1], t)
        return pose

    def _ensure_track(self) -> None:
        if self.perception.track is not None or self._track_asked:
            return
        self._track_asked = True
        self.perception.track = query_track(self, timeout=self.settings.track_timeout_s)
        if self.perception.track is None:
            self.log.warning("no answer on sim/track: publishing without Frenet coordinates")

    # ---- scans -------------------------------------------------------------------------------
    def on_lidar(self, scan: LidarScan) -> None:
        self._ensure_track()
        pose = self.pose_at(scan.t_meas)
        if pose is None:
            self.skipped += 1
            return
        t0 = time.perf_counter()
        self.perception.on_lidar(scan, pose)
        now = self.poses[-1]
        objects = self.perception.objects(now.t, now)
        self.frame_ms.append((time.perf_counter() - t0) * 1e3)
        self.record_loop("frame", self.frame_ms[-1])
        self.out.put(TrackedObjects(objects=objects, ego_s=now.s), stamp=now.t)

    def on_radar(self, scan: RadarScan) -> None:
        pose = self.pose_at(scan.t_meas)
        if pose is None:
            self.skipped += 1
            return
        self.perception.on_radar(scan, pose)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="limitrace run perception", description=__doc__)
    add_settings_args(p, PerceptionServiceSettings, title="service")
    add_settings_args(p, PerceptionSettings, title="perception")
    add_fleet_args(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    setup_logging(args.log_level)
    node = PerceptionNode(
        settings_from_args(PerceptionServiceSettings, args),
        settings_from_args(PerceptionSettings, args),
        car=args.car,
        instance=args.instance,
        seed=args.seed,
    )
    return run_node(node, args)
