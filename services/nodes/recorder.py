"""recorder: the whole bus of one car into MCAP files (docs/recording.md; DESIGN §5).

Taps ``limitrace/{car}/**`` and writes every sample exactly as it arrived (message encoding
``msgpack``, the wire's JSON Schemas) plus the Foxglove views of :mod:`services.recording.views`
into ``--out`` (``runs/recordings/`` by default), rotating by size and age within a disk
budget. Queries (``wm/rollout``, ``sim/track``) are not samples and are not recorded; the
track the views draw is asked for once on ``sim/track``.

Runs in the fleet when ``LIMITRACE_RECORD=1`` (``make up``, ``limitrace up``) or under the
compose profile ``record``. Its health counts, per wire topic, the samples it wrote.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from schemas import PREFIX, TrackRequest
from services.recording.files import RecordingWriter, RotationSettings, relative_topic
from services.recording.views import FoxgloveViews
from services.runtime import Node, add_fleet_args, package_version, run_node, setup_logging
from services.runtime.settings import add_settings_args, settings_from_args

__all__ = ["RecorderNode", "RecorderSettings", "main", "parser"]


EGO_VIEW_HZ = 25.0  # [Hz] views of the ego estimate (state/ego, 100 Hz, all goes on file)


@dataclass(frozen=True)
class RecorderSettings:
    out: str = "runs/recordings"  # folder of the MCAP files
    views: bool = True  # also write the Foxglove views (docs/recording.md)
    lidar_view_hz: float = 2.0  # [Hz] LiDAR point-cloud views (the bus's scans all go in)

    def __post_init__(self) -> None:
        if not self.lidar_view_hz > 0:
            raise ValueError(f"lidar_view_hz must be > 0, got {self.lidar_view_hz}")


class RecorderNode(Node):
    """Writes every sample of the car's keys; one :class:`RecordingWriter` per process."""

    name = "recorder"
    exclusive = False  # recorders run side by side and never take over anything

    def __init__(
        self,
        settings: RecorderSettings | None = None,
        rotation: RotationSettings | None = None,
        **kw: Any,
    ) -> None:
        super().__init__(**kw)
        self.settings = settings or RecorderSettings()
        self.rotation = rotation or RotationSettings()
        self.writer: RecordingWriter | None = None
        self.views: FoxgloveViews | None = None
        self._files_seen = 0
        self.tap(f"{PREFIX}/{self.car}/**", self.on_sample)
        self.timer(1.0, self.tick, wall=True)

    def on_start(self) -> None:
        self.writer = RecordingWriter(
            self.settings.out,
            stem=self.car,
            settings=self.rotation,
            metadata={
                "car": self.car,
                "recorder": self.source,
                "key_prefix": f"{PREFIX}/{self.car}/",
                "encoding": "msgpack; numpy arrays as ext type 1 [dtype, shape, bytes]",
            },
        )
        self._files_seen = len(self.writer.files)
        if self.settings.views:
            self.views = FoxgloveViews(
                self.writer.context,
                max_hz={"sensors/lidar": self.settings.lidar_view_hz, "state/ego": EGO_VIEW_HZ},
            )
        self.log.info("recording into %s", self.writer.path)

    def on_sample(self, key_expr: str, payload: bytes, t_ns: int) -> None:
        w = self.writer
        if w is None:
            return
        w.raw(key_expr, payload, t_ns)
        parts = relative_topic(key_expr)
        if parts is not None:
            self.counters.get(parts[1]).received += 1
        if self.views is not None:
            self.views.sample(key_expr, payload, t_ns)

    def tick(self) -> None:
        w = self.writer
        if w is None:
            return
        t0 = time.perf_counter()
        w.tick()
        if self.views is not None:
            if len(w.files) != self._files_seen:  # a new file: it needs the track again
                self._files_seen = len(w.files)
                self.views.relog_track(time.time_ns())
            self.views.ensure_track(
                lambda: self.query("sim/track", TrackRequest(), timeout=1.0),
                time.monotonic(),
                time.time_ns(),
            )
        self.record_loop("flush", (time.perf_counter() - t0) * 1e3)

    def health(self) -> Any:
        h = super().health()
        w = self.writer
        if w is not None:
            h.detail = (
                f"{w.path.name}: {sum(w.counts.values())} samples, {w.bytes_in / 1e6:.1f} MB "
                f"of payload, {len(w.files)} file(s), {w.write_errors} write error(s)"
            )
            h.status = "degraded" if w.write_errors else "ok"
        return h

    def on_stop(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.log.info("closed %s", self.writer.path)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="limitrace run recorder", description=__doc__)
    add_settings_args(p, RecorderSettings, title="recorder")
    add_settings_args(p, RotationSettings, title="files")
    add_fleet_args(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    setup_logging(args.log_level)
    node = RecorderNode(
        settings_from_args(RecorderSettings, args),
        settings_from_args(RotationSettings, args),
        car=args.car,
        instance=args.instance,
        seed=args.seed,
        version=package_version(),
    )
    return run_node(node, args, clock="wall")
