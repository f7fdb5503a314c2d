"""dashboard: the race engineer's live view and the operator's safety controls (DESIGN §1, §6).

Reads ``state/ego``, ``state/objects``, ``sim/ground_truth``, ``sim/episode``,
``plan/candidates``, ``plan/trajectory``, ``wm/envelope``, ``control/diagnostics``,
``safety/mode``, ``fleet/health/*`` and (``--lidar``) ``sensors/lidar`` into a
:class:`dashboard.Store`; serves the page and the REST API (FastAPI, ``--http-port``,
OpenAPI at ``/docs``) and the viser scene (``--viser-port``); publishes signed operator
requests on ``safety/request``.

Both servers bind to loopback by default. In front of the REST API,
:mod:`services.runtime.http_guard` limits body size (413) and POSTs per client address (429
with ``Retry-After``), and no cross-origin request is answered unless ``--cors-origins`` names
its origin. The operator token is ``LIMITRACE_TOKEN``; if it is unset the dashboard makes one
and logs it (then no safety monitor that was started without it will accept the requests).
The viser view offers no mode control: modes change only through ``POST /api/safety/mode``
with the token as bearer.
"""

from __future__ import annotations

import argparse
import secrets
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from dashboard import OperatorDesk, SceneInfo, Store, StoreSettings, create_app
from racing.track import DEFAULT_TRACK, Track, load_track
from schemas import SafetyRequest, SwapReply, TrackRequest
from services.runtime import Node, add_fleet_args, env, run_node, setup_logging
from services.runtime.http_guard import HttpGuardSettings, guard_of
from services.runtime.settings import add_settings_args, settings_from_args
from services.runtime.tracks import track_from_geometry

__all__ = ["DashboardNode", "DashboardSettings", "main", "parser"]


VIEW_HZ = 20.0  # [Hz, wall] the most samples of a fast stream the dashboard takes


@dataclass(frozen=True)
class DashboardSettings:
    http_host: str = "127.0.0.1"  # page and REST API address
    http_port: int = 8080  # page and REST API port (0: no HTTP server)
    # the REST API's guards (services.runtime.http_guard): its largest valid body (a mode
    # request with a 200-character reason, every character escaped) is under 3 KiB; POSTs are
    # button presses and scripted swaps, so 20/s from one address is far above any use
    http_max_body_kib: int = 64  # [KiB] largest request body (413 above)
    http_post_hz: float = 20.0  # [1/s] POSTs per client address, sustained (429 above)
    http_post_burst: int = 40  # [-] POSTs per client address in one burst
    cors_origins: tuple[str, ...] = ()  # browser origins allowed to call the API (none: no CORS)
    viser_host: str = "127.0.0.1"  # viser scene address (loopback: no mode control there)
    viser_port: int = 8081  # viser scene port (0: no scene)
    scene_hz: float = 10.0  # [Hz] scene redraw rate
    operator: str = "dashboard"  # operator name written into safety requests
    track: str = DEFAULT_TRACK  # circuit to draw if nobody answers sim/track
    track_timeout_s: float = 2.0  # [s] wait for sim/track per attempt
    trace_s: float = 30.0  # [s] length of the speed and η traces
    lidar: bool = True  # subscribe to sensors/lidar (drawn when the scene's checkbox is on)

    def __post_init__(self) -> None:
        for name in ("http_port", "viser_port"):
            if not 0 <= getattr(self, name) <= 65535:
                raise ValueError(f"{name} must be in [0, 65535], got {getattr(self, name)}")
        if not 1.0 <= self.scene_hz <= 60.0:
            raise ValueError(f"scene_hz must be in [1, 60], got {self.scene_hz}")
        if not self.operator:
            raise ValueError("operator must not be empty")
        self.http_guard()  # ValueError for a bad limit or origin

    def http_guard(self) -> HttpGuardSettings:
        """The REST API's guards from the ``http_*`` and ``cors_origins`` fields."""
        return guard_of(self)


class DashboardNode(Node):
    name = "dashboard"
    exclusive = False  # several engineers may each run one

    def __init__(
        self,
        settings: DashboardSettings,
        *,
        token: str | None = None,
        track: Track | None = None,
        **kw: Any,
    ) -> None:
        super().__init__(**kw)
        self.settings = settings
        token = token if token is not None else env.token()
        if not token:
            token = secrets.token_urlsafe(18)
            self.log.warning("no LIMITRACE_TOKEN: operator token for this run: %s", token)
        self.store = Store(StoreSettings(trace_s=settings.trace_s))
        self.scene_info = SceneInfo()
        self._request_out = self.publisher("safety/request")
        self.desk = OperatorDesk(token, settings.operator, now=self.now, publish=self._publish)
        self._track = track
        self.http: Any = None
        self.scene: Any = None
        st = self.store
        # a person's view: 20 Hz of the fast streams is plenty (Zenoh drops the rest)
        self.subscribe("state/ego", st.on_ego, max_hz=VIEW_HZ)
        self.subscribe("sim/clock", st.on_clock, max_hz=5.0)
        self.subscribe("state/objects", st.on_objects)
        self.subscribe("sim/ground_truth", st.on_truth, max_hz=VIEW_HZ)
        self.subscribe("sim/episode", st.on_episode)
        self.subscribe("plan/candidates", st.on_candidates)
        self.subscribe("plan/trajectory", st.on_trajectory)
        self.subscribe("wm/envelope", st.on_envelope)
        self.subscribe("control/diagnostics", st.on_diagnostics, max_hz=VIEW_HZ)
        self.subscribe("safety/mode", st.on_mode)
        self.subscribe("fleet/health/*", st.on_health)  # a Zenoh wildcard: every service
        if settings.lidar and settings.viser_port:
            self.subscribe("sensors/lidar", st.on_lidar, max_hz=5.0)

    def _swap(self, service: str, to: str, timeout_s: float) -> SwapReply | None:
        """Ask the launcher for a hot swap (signed with the operator token); None if no
        launcher answered. Runs on an HTTP thread: the bus query is thread-safe."""
        from services.fleet.swap import signed_request

        req = signed_request(
            service, to, self.desk.token, operator=self.settings.operator, timeout_s=timeout_s
        )
        self.log.info("swap %s → %s requested", service, to)
        reply: SwapReply | None = self.query("fleet/swap", req, timeout=timeout_s + 25.0)
        return reply

    def _publish(self, req: SafetyRequest, stamp: float) -> None:
        self._request_out.put(req, stamp=stamp)
        self.log.info("operator request %s by %s", req.mode, req.operator)

    # ---- lifecycle ------------------------------------------------------------------------
    def on_start(self) -> None:
        cfg = self.settings
        if cfg.viser_port:
            from dashboard.scene import Scene

            self.scene = Scene(
                self.store,
                self.scene_info,
                host=cfg.viser_host,
                port=cfg.viser_port,
                hz=cfg.scene_hz,
            ).start()
            self.log.info("viser scene on %s:%d", cfg.viser_host, self.scene_info.port)
        if cfg.http_port:
            from services.nodes.world_model.http import HttpServer

            app = create_app(self.store, self.desk, self.scene_info, swapper=self._swap)
            self.http = HttpServer(
                app, cfg.http_host, cfg.http_port, guard=cfg.http_guard()
            ).start()
            self.log.info("dashboard on http://%s:%d", cfg.http_host, cfg.http_port)
        if self.scene is not None:  # the track only matters to the scene
            threading.Thread(target=self._load_track, name="track", daemon=True).start()

    def on_stop(self) -> None:
        if self.http is not None:
            self.http.stop()
        if self.scene is not None:
            self.scene.stop()

    def _load_track(self) -> None:
        """The track and racing line for the scene: ``sim/track``, else the named circuit."""
        track, raceline = self._track, None
        if track is None:
            geo = self.query("sim/track", TrackRequest(), timeout=self.settings.track_timeout_s)
            if geo is not None:
                track = track_from_geometry(geo)
                if geo.raceline is not None:
                    raceline = np.asarray(geo.raceline)[:, 1:3]
        if track is None:
            self.log.info("no answer on sim/track: drawing %s", self.settings.track)
            track = load_track(self.settings.track)
        if raceline is None:
            from racing.planning import racing_line
            from racing.world_model.bundle import agent_envelope

            line = racing_line(track, agent_envelope())
            raceline = np.column_stack([line.x, line.y])
        self.scene.set_track(track, raceline)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="limitrace run dashboard", description=__doc__)
    add_settings_args(p, DashboardSettings, title="service")
    add_fleet_args(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    setup_logging(args.log_level)
    node = DashboardNode(
        settings_from_args(DashboardSettings, args),
        car=args.car,
        instance=args.instance,
        seed=args.seed,
    )
    return run_node(node, args)
