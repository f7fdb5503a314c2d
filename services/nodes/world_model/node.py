"""world_model: the predictive world model as a service (S4, S5.4, S7.2; DESIGN §1).

Reads ``state/ego``, ``control/command``, ``state/objects``, ``sensors/tires`` and
``sim/episode`` (road friction μ, for now the simulator's road condition); publishes
``wm/envelope`` (E_t = ρ_a ρ_e ⊙ E0) and ``wm/prediction`` (the opponents' futures for an ego
that holds its speed and lateral offset) at ``--envelope-hz``; answers the ``wm/rollout``
queryable with the parallel futures of K candidates; serves the same model over HTTP
(FastAPI, ``--http-port``, OpenAPI at ``/docs``; ``services.nodes.world_model.http``), on
loopback unless ``--http-host`` says otherwise.

The trained models come from ``--models`` (the shipped ``models/world_model`` bundle by
default; ``limitrace train world-model`` rebuilds it).
"""

from __future__ import annotations

import argparse
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np

from racing.track import DEFAULT_TRACK, Track, load_track
from racing.vehicle import Envelope
from racing.world_model import (
    Futures,
    OnlineSettings,
    OnlineWorldState,
    RolloutSettings,
    WorldModelBundle,
    WorldState,
    load_bundle,
    opponents_from_objects,
    steady_history,
    with_present,
)
from schemas import (
    ControlCommand,
    EgoState,
    Episode,
    Prediction,
    RolloutReply,
    RolloutRequest,
    TireTemperatures,
    TrackedObjects,
)
from services.runtime import Node, add_fleet_args, run_node, setup_logging
from services.runtime.http_guard import HttpGuardSettings, guard_of
from services.runtime.settings import add_settings_args, settings_from_args
from services.runtime.tracks import query_track

__all__ = ["WorldModelCore", "WorldModelNode", "WorldModelServiceSettings", "main", "parser"]


@dataclass(frozen=True)
class WorldModelServiceSettings:
    models: str = ""  # model bundle folder ("": the shipped models/world_model)
    track: str = DEFAULT_TRACK  # circuit to load if nobody answers sim/track
    envelope_hz: float = 10.0  # [Hz] wm/envelope and wm/prediction rate
    prediction_horizon_s: float = 3.0  # [s] horizon of wm/prediction
    # which signals contract E_t through ρ_a (S10.3): both (eq. supp_adaptive_factor as
    # written), the tire temperature alone, the prediction deviation alone, or neither
    degradation: Literal["none", "thermal", "wm", "synergistic"] = "synergistic"
    http_host: str = "127.0.0.1"  # HTTP API address (loopback; 0.0.0.0: every interface)
    http_port: int = 8090  # HTTP API port (0: no HTTP server)
    # the HTTP API's guards (services.runtime.http_guard). A 36 x 30 rollout request with 4
    # opponents is ~48 KiB of JSON, the largest allowed (K = 64, H = 60, 16 opponents, floats
    # at full precision) ~225 KiB: 1 MiB is 4x that. An HTTP rollout costs ~26 ms of CPU
    # (docs/world_model.md), so 10 POSTs/s from one address are a quarter of a core and a
    # burst of 20 half a second of one; the planner's rollouts come over Zenoh, not HTTP.
    http_max_body_kib: int = 1024  # [KiB] largest request body (413 above)
    http_post_hz: float = 10.0  # [1/s] POSTs per client address, sustained (429 above)
    http_post_burst: int = 20  # [-] POSTs per client address in one burst
    cors_origins: tuple[str, ...] = ()  # browser origins allowed to call the API (none: no CORS)
    track_timeout_s: float = 1.0  # [s] wait for sim/track at start
    keep_timings: int = 20000  # [-] rollout times kept for benchmarks

    def __post_init__(self) -> None:
        if not 0.5 <= self.envelope_hz <= 100.0:
            raise ValueError(f"envelope_hz must be in [0.5, 100], got {self.envelope_hz}")
        if not 0 <= self.http_port <= 65535:
            raise ValueError(f"http_port must be in [0, 65535], got {self.http_port}")
        if not 0.1 <= self.prediction_horizon_s <= 6.0:
            raise ValueError("prediction_horizon_s must be in [0.1, 6] s")
        self.http_guard()  # ValueError for a bad limit or origin

    def http_guard(self) -> HttpGuardSettings:
        """The HTTP API's guards from the ``http_*`` and ``cors_origins`` fields."""
        return guard_of(self)


class WorldModelCore:
    """The model, its online state and a lock: what the Zenoh node and HTTP share.

    Node handlers (one thread) feed :attr:`online` under :attr:`lock`; queries (the node's
    queryable or HTTP threads) take a snapshot of w_t under the lock and roll out outside it.
    """

    def __init__(
        self, bundle: WorldModelBundle, track: Track, online: OnlineSettings | None = None
    ) -> None:
        self.bundle = bundle
        self.track = track
        self.model = bundle.world_model(track)
        self.dynamics = self.model.dynamics
        self.interaction = self.model.interaction
        self.online = OnlineWorldState(self.dynamics, track, bundle.E0, online, bundle.rho_e)
        self.lock = threading.Lock()
        self.now = 0.0  # [s] bus time of the latest input
        self.rollout_ms: deque[float] = deque(maxlen=20000)

    @property
    def settings(self) -> RolloutSettings:
        return self.model.settings

    @property
    def controls_max(self) -> int:
        """Most inputs one open-loop ego prediction takes."""
        return self.model.controls_max

    def world_state(
        self, ego: EgoState | None = None, objects: TrackedObjects | None = None
    ) -> WorldState:
        """w_t: the server's own history and tracked opponents, or the caller's ego state and
        opponents where given (ValueError if neither has an ego state)."""
        with self.lock:
            own = self.online.world_state(self.now) if self.online.ready(self.now) else None
            u_now = self.online.command
        if ego is None:
            if own is None:
                raise LookupError("the server has no ego state yet; pass one in the request")
            w = own
        elif own is not None and _same_car(own, ego, self.dynamics.dt):
            # the caller's state is newer than the history's last sample (≤ one model step)
            w = with_present(own, ego)
        else:
            xh, uh = steady_history(ego, self.dynamics.h, self.dynamics.dt, u_now)
            w = WorldState(
                xh,
                uh,
                (ego.s, ego.l),
                own.opponents if own else np.zeros((0, 4)),
                own.ids if own else np.zeros(0, dtype=np.int64),
                own.accel if own else None,
            )
        if objects is not None:
            opp, ids = opponents_from_objects(objects, float(w.x[2]), self.track)
            with self.lock:
                accel = self.online.history.accel(ids)
            w = replace(w, opponents=opp, ids=ids, accel=accel)
        return w

    def envelope(self, **changes: Any) -> Envelope:
        with self.lock:
            return self.online.envelope(**changes)

    def rollout(
        self, w: WorldState, candidates: Any, dt: float, mu: float | None = None
    ) -> Futures:
        env = self.envelope(mu=mu) if mu is not None else self.envelope()
        f = self.model.rollout(w, candidates, env, dt)
        self.rollout_ms.append(f.compute_ms)
        return f

    def model_info(self) -> dict[str, Any]:
        meta = self.bundle.metadata
        return {
            "model": self.bundle.version,
            "path": str(self.bundle.path) if self.bundle.path else None,
            "dynamics_dt_s": self.dynamics.dt,
            "history_steps": self.dynamics.h,
            "interaction_dt_s": self.interaction.dt,
            "limits": {
                "K_max": self.settings.K_max,
                "H_max": self.settings.H_max,
                "J_max": self.settings.J_max,
                "dt_s": [self.settings.dt_min, self.settings.dt_max],
                "controls_max": self.controls_max,
            },
            **meta,
        }


def _same_car(w: WorldState, ego: EgoState, dt: float) -> bool:
    """The request's ego is the history's car at most ~2 model steps on (position within the
    distance driven, speed within 3 m/s): its history and inputs still describe it."""
    x = w.x
    reach = 2.0 * dt * max(abs(float(x[3])), abs(ego.vx)) + 1.0
    return math.hypot(x[0] - ego.x, x[1] - ego.y) < reach and abs(x[3] - ego.vx) < 3.0


def futures_reply(f: Futures, model: str) -> RolloutReply:
    """The wire form of F_t (schemas.RolloutReply)."""
    return RolloutReply(
        dt=f.dt,
        ego=f.ego,
        ego_frenet=f.ego_frenet,
        opponent_ids=f.opponent_ids,
        opponents=f.opponents,
        a=f.a,
        eta_env=f.eta_env,
        eta_lim=f.eta_lim,
        model=model,
        compute_ms=f.compute_ms,
    )


class WorldModelNode(Node):
    name = "world_model"

    def __init__(
        self,
        settings: WorldModelServiceSettings,
        *,
        bundle: WorldModelBundle | None = None,
        track: Track | None = None,
        **kw: Any,
    ) -> None:
        super().__init__(**kw)
        self.settings = settings
        self.bundle = bundle or load_bundle(settings.models or None)
        self._track = track
        self.core: WorldModelCore | None = None
        self._http: Any = None
        self._episode: int | None = None
        self.env_out = self.publisher("wm/envelope")
        self.pred_out = self.publisher("wm/prediction")
        self.subscribe("state/ego", self.on_ego)
        self.subscribe("control/command", self.on_command)
        self.subscribe("state/objects", self.on_objects)
        self.subscribe("sensors/tires", self.on_tires)
        self.subscribe("sim/episode", self.on_episode)
        self.queryable("wm/rollout", self.on_rollout)
        self.timer(settings.envelope_hz, self.publish, main=True)
        self.ready = False

    # ---- lifecycle ------------------------------------------------------------------------
    def on_start(self) -> None:
        track = self._track or query_track(self, timeout=self.settings.track_timeout_s)
        if track is None:
            self.log.info("no answer on sim/track: loading %s", self.settings.track)
            track = load_track(self.settings.track)
        self.core = WorldModelCore(
            self.bundle, track, OnlineSettings(degradation=self.settings.degradation)
        )
        if self.settings.http_port:
            from services.nodes.world_model.http import serve_in_thread

            cfg = self.settings
            self._http = serve_in_thread(
                self.core, cfg.http_host, cfg.http_port, guard=cfg.http_guard()
            )
            self.log.info(
                "HTTP API on http://%s:%d (OpenAPI at /docs)", cfg.http_host, cfg.http_port
            )

    def on_stop(self) -> None:
        if self._http is not None:
            self._http.stop()

    def _core(self) -> WorldModelCore:
        if self.core is None:
            self.on_start()
        assert self.core is not None
        return self.core

    # ---- inputs -----------------------------------------------------------------------------
    def on_ego(self, msg: EgoState) -> None:
        core = self._core()
        with core.lock:
            core.now = max(core.now, msg.header.stamp)
            core.online.on_ego(msg, msg.header.stamp)

    def on_command(self, msg: ControlCommand) -> None:
        core = self._core()
        with core.lock:
            core.online.on_command(msg.a_x, msg.delta)

    def on_objects(self, msg: TrackedObjects) -> None:
        core = self._core()
        with core.lock:
            core.online.on_objects(msg)

    def on_tires(self, msg: TireTemperatures) -> None:
        core = self._core()
        with core.lock:
            core.online.on_tires(msg.temp_c)

    def on_episode(self, msg: Episode) -> None:
        core = self._core()
        with core.lock:
            core.online.on_mu(msg.mu)
            if self._episode is not None and msg.episode_id != self._episode:
                core.online.reset()
        self._episode = msg.episode_id

    # ---- outputs ----------------------------------------------------------------------------
    def publish(self) -> None:
        core = self._core()
        self.env_out.put(core.envelope().to_message())
        t = self.now()
        with core.lock:
            core.now = max(core.now, t)
            ready = core.online.ready(core.now)
        if not ready:
            return
        self.ready = True
        if not self.pred_out.observed:  # a rollout for nobody: wm/rollout queries go on
            return
        w = core.world_state()
        if w.opponents.shape[0] == 0:
            self.pred_out.put(Prediction(dt=0.1, ids=w.ids, states=np.zeros((0, 1, 4))))
            return
        f = core.rollout(w, self._hold_candidate(w), 0.1)
        self.pred_out.put(Prediction(dt=f.dt, ids=f.opponent_ids, states=f.opponents[0]))

    def _hold_candidate(self, w: WorldState) -> np.ndarray:
        """One candidate: the ego holding its speed and lateral offset."""
        H = round(self.settings.prediction_horizon_s / 0.1)
        v = float(math.hypot(w.x[3], w.x[4]))
        s = w.ego_frenet[0] + v * 0.1 * np.arange(1, H + 1)
        return np.stack((s, np.full(H, w.ego_frenet[1]), np.full(H, v)), axis=-1)[None]

    def on_rollout(self, req: RolloutRequest) -> RolloutReply:
        core = self._core()
        t0 = time.perf_counter()
        w = core.world_state(req.ego, req.objects)
        f = core.rollout(w, req.candidates, req.dt, req.mu)
        reply = futures_reply(f, core.bundle.version)
        reply.compute_ms = (time.perf_counter() - t0) * 1e3
        self.record_loop("rollout", f.compute_ms)
        self.record_loop("query", reply.compute_ms)
        return reply


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="limitrace run world_model", description=__doc__)
    add_settings_args(p, WorldModelServiceSettings, title="service")
    add_fleet_args(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    setup_logging(args.log_level)
    try:
        node = WorldModelNode(
            settings_from_args(WorldModelServiceSettings, args),
            instance=args.instance,
            car=args.car,
            seed=args.seed,
        )
    except FileNotFoundError as exc:
        logging.getLogger("world_model").error("%s", exc)
        return 2
    return run_node(node, args)
