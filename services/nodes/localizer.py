"""localizer: ego-state estimation from the car's sensors (S2.1–S2.4; DESIGN §1).

Reads ``sensors/imu``, ``gnss``, ``gnss_heading``, ``lidar_pose``, ``wheels`` and
``optical_speed``; fuses every IMU sample and publishes ``state/ego`` at ``--ego-hz`` (every
IMU sample at or above the IMU rate; stamped with the IMU sample's time) and
``state/residuals`` at ``--residuals-hz`` for the safety monitor. Frenet s, l come
from the ``sim/track`` queryable.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from racing.estimation import EskfSettings, Localizer, LocalizerSettings
from schemas import Episode, Imu
from services.runtime import Node, add_fleet_args, run_node, setup_logging
from services.runtime.settings import add_settings_args, settings_from_args
from services.runtime.tracks import query_track

__all__ = ["LocalizerNode", "LocalizerServiceSettings", "main", "parser"]


@dataclass(frozen=True)
class LocalizerServiceSettings:
    ego_hz: float = 100.0  # [Hz] state/ego rate, simulated time (every IMU sample at 100)
    residuals_hz: float = 50.0  # [Hz] state/residuals rate (the safety monitor's rate)
    track_timeout_s: float = 0.5  # [s] wait per sim/track query (Frenet s, l)
    keep_timings: int = 20000  # [-] update times kept for benchmarks

    def __post_init__(self) -> None:
        if not 1.0 <= self.residuals_hz <= 500.0:
            raise ValueError(f"residuals_hz must be in [1, 500], got {self.residuals_hz}")
        if not 10.0 <= self.ego_hz <= 1000.0:
            raise ValueError(f"ego_hz must be in [10, 1000], got {self.ego_hz}")


class LocalizerNode(Node):
    name = "localizer"

    def __init__(
        self, settings: LocalizerServiceSettings, loc: LocalizerSettings, **kw: Any
    ) -> None:
        super().__init__(**kw)
        self.settings = settings
        self.localizer = Localizer(loc)
        self.update_ms: deque[float] = deque(maxlen=settings.keep_timings)
        self._track_asked = False
        self._next_ego = -math.inf  # [s] t_meas from which the next state/ego goes out
        self.ego_out = self.publisher("state/ego")
        self.res_out = self.publisher("state/residuals")
        self.subscribe("sensors/imu", self.on_imu)
        # measurements are queued and fused as one ensemble at the next IMU sample (S2.3)
        loc = self.localizer
        self.subscribe("sensors/gnss", loc.on_gnss)
        self.subscribe("sensors/gnss_heading", loc.on_gnss_heading)
        self.subscribe("sensors/lidar_pose", loc.on_lidar_pose)
        self.subscribe("sensors/wheels", loc.on_wheels)
        self.subscribe("sensors/optical_speed", loc.on_optical)
        self.timer(settings.residuals_hz, self.publish_residuals)
        self.subscribe("sim/episode", self.on_episode)
        self._episode: int | None = None

    def _ensure_track(self) -> None:
        if self.localizer.track is not None or self._track_asked:
            return
        self._track_asked = True  # one try per start; without it s, l stay 0
        self.localizer.track = query_track(self, timeout=self.settings.track_timeout_s)
        if self.localizer.track is None:
            self.log.warning("no answer on sim/track: publishing s = l = 0")

    def on_episode(self, msg: Episode) -> None:
        """A new simulated episode places the car anew: start the estimate again."""
        if self._episode is not None and msg.episode_id != self._episode:
            self.log.info("episode %d: restarting the estimate", msg.episode_id)
            self.localizer.reset()
        self._episode = msg.episode_id

    def on_imu(self, msg: Imu) -> None:
        self._ensure_track()
        t0 = time.perf_counter()
        ready = self.localizer.on_imu(msg)
        if not ready:
            return
        self.update_ms.append((time.perf_counter() - t0) * 1e3)
        self.record_loop("imu_update", self.update_ms[-1])
        t, period = msg.t_meas, 1.0 / self.settings.ego_hz
        if self._next_ego - 2.0 * period <= t < self._next_ego - 1e-6:
            return  # fused; the next state/ego carries it
        # on the grid of the period (a late sample does not shift the later ones); a gap or
        # a clock that went back starts the grid anew
        on_grid = 0.0 <= t - self._next_ego < period
        self._next_ego = self._next_ego + period if on_grid else t + period
        self.ego_out.put(self.localizer.ego_state(), stamp=msg.t_meas)

    def publish_residuals(self) -> None:
        self.res_out.put(self.localizer.residuals(self.now()))


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="limitrace run localizer", description=__doc__)
    add_settings_args(p, LocalizerServiceSettings, title="service")
    add_settings_args(p, LocalizerSettings, title="sensor models")
    add_settings_args(p, EskfSettings, title="filter")
    add_fleet_args(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    setup_logging(args.log_level)
    loc = dataclasses.replace(
        settings_from_args(LocalizerSettings, args), eskf=settings_from_args(EskfSettings, args)
    )
    node = LocalizerNode(
        settings_from_args(LocalizerServiceSettings, args),
        loc,
        instance=args.instance,
        car=args.car,
        seed=args.seed,
    )
    return run_node(node, args)
