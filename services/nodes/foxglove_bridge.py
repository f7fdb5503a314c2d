"""foxglove: the live fleet over the Foxglove WebSocket protocol (docs/recording.md).

Serves the views of :mod:`services.recording.views` (the track, the cars, the ego estimate,
the 36 candidates coloured by score, the selected trajectory, the LiDAR points, the safety
mode and the envelope, in Foxglove's own schemas) on ``ws://HOST:PORT`` (8765 by default),
so the Foxglove app connects while the car races: *Open connection → Foxglove WebSocket*.
A sample is decoded only while a client takes its view.

Runs in the fleet when ``LIMITRACE_FOXGLOVE=1`` (``make up``, ``limitrace up``) or under the
compose profile ``foxglove``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from schemas import TrackRequest, key
from services.recording.views import VIEW_TOPICS, FoxgloveViews
from services.runtime import Node, add_fleet_args, run_node, setup_logging
from services.runtime.settings import add_settings_args, settings_from_args

__all__ = ["FoxgloveBridgeNode", "FoxgloveSettings", "main", "parser"]

TRACK_EVERY_S = 5.0  # [s] wall: the track goes out again this often (a live view has no past)


@dataclass(frozen=True)
class FoxgloveSettings:
    host: str = "127.0.0.1"  # WebSocket bind address (0.0.0.0 in a container)
    port: int = 8765  # WebSocket port (Foxglove's default)

    def __post_init__(self) -> None:
        if not 0 <= self.port <= 65535:
            raise ValueError(f"port must be in [0, 65535], got {self.port}")


class FoxgloveBridgeNode(Node):
    """Taps the view topics of one car and logs their views into a WebSocket server."""

    name = "foxglove"
    exclusive = False  # several may serve side by side

    def __init__(self, settings: FoxgloveSettings | None = None, **kw: Any) -> None:
        super().__init__(**kw)
        self.settings = settings or FoxgloveSettings()
        self.server: Any = None
        self.views: FoxgloveViews | None = None
        self._track_logged = 0.0
        for name in VIEW_TOPICS:
            self.tap(key(name, self.car), self.on_sample)
        self.timer(1.0, self.tick, wall=True)

    @property
    def port(self) -> int:
        """The port the server listens on (the given one, or the one picked for 0)."""
        return int(self.server.port) if self.server is not None else self.settings.port

    def on_start(self) -> None:
        import foxglove

        ctx = foxglove.Context()
        self.views = FoxgloveViews(ctx)
        self.server = foxglove.start_server(
            name=f"limitrace {self.car}",
            host=self.settings.host,
            port=self.settings.port,
            context=ctx,
        )
        self.log.info("Foxglove WebSocket on ws://%s:%d", self.settings.host, self.port)

    def on_sample(self, key_expr: str, payload: bytes, t_ns: int) -> None:
        if self.views is not None:
            self.views.sample(key_expr, payload, t_ns)

    def tick(self) -> None:
        v = self.views
        if v is None:
            return
        now = time.monotonic()
        ask = lambda: self.query("sim/track", TrackRequest(), timeout=1.0)  # noqa: E731
        if v.ensure_track(ask, now, time.time_ns()):
            self._track_logged = now
        elif v.track is not None and now - self._track_logged >= TRACK_EVERY_S:
            v.relog_track(time.time_ns())  # for the clients that connected since
            self._track_logged = now

    def on_stop(self) -> None:
        if self.server is not None:
            self.server.stop()


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="limitrace run foxglove", description=__doc__)
    add_settings_args(p, FoxgloveSettings, title="server")
    add_fleet_args(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    setup_logging(args.log_level)
    node = FoxgloveBridgeNode(
        settings_from_args(FoxgloveSettings, args),
        car=args.car,
        instance=args.instance,
        seed=args.seed,
    )
    return run_node(node, args, clock="wall")
