"""The world model's HTTP API (FastAPI; OpenAPI at ``/docs`` and ``/openapi.json``).

=========================  ===================================================================
``POST /v1/rollout``       parallel futures of K candidates (S5.4), as the ``wm/rollout`` query
``GET /v1/envelope``       E_t at a speed, for a friction, tire temperature and model error
``POST /v1/predict/ego``   open-loop ego prediction under given inputs (S4.1)
``GET /v1/model``          model version, training metrics, data hashes, request limits
``GET /healthz``           liveness and whether a live world state exists
=========================  ===================================================================

Bad input is a 4xx with a message that says what is wrong: 422 for malformed or out-of-range
values, 413 when K or H exceed the documented limits (``GET /v1/model`` → ``limits``), 409
when the request relies on the live world state and the server has none yet. Arrays travel
as nested JSON lists; units are SI (docs/conventions.md).

No endpoint needs a token: none changes anything (a rollout or prediction only computes, from
the request and a snapshot of the live state), and the planner asks over Zenoh, not here. The
server binds to loopback unless told otherwise (``--http-host``); in front of it,
:mod:`services.runtime.http_guard` limits body size (413), POSTs per client address (429 with
``Retry-After``) and answers no cross-origin request unless ``--cors-origins`` names it.
"""

from __future__ import annotations

import threading
import time
from dataclasses import replace
from typing import TYPE_CHECKING, Annotated, Any

import numpy as np
from fastapi import FastAPI, HTTPException, Query
from fastapi.responses import Response
from pydantic import BaseModel, ConfigDict, Field

from dashboard.http_errors import answer_validation_errors
from racing.world_model import WorldState
from schemas import EgoState
from services.runtime.http_guard import HttpGuardSettings, protect

if TYPE_CHECKING:
    from services.nodes.world_model.node import WorldModelCore

__all__ = ["HttpServer", "create_app", "serve_in_thread"]

Finite = Annotated[float, Field(allow_inf_nan=False)]
MU_MIN = 0.01  # [-] lowest friction a request may assume (below it ρ_a can underflow to 0)
Control = Annotated[float, Field(allow_inf_nan=False, ge=-60.0, le=30.0)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class EgoIn(_Strict):
    """The ego state x_t (world frame, body velocities) and its Frenet coordinates."""

    x: Finite = Field(ge=-1e5, le=1e5, description="[m] world x")
    y: Finite = Field(ge=-1e5, le=1e5, description="[m] world y")
    psi: Finite = Field(ge=-10.0, le=10.0, description="[rad] heading")
    vx: Finite = Field(ge=0.0, le=120.0, description="[m/s] body longitudinal velocity")
    vy: Finite = Field(0.0, ge=-30.0, le=30.0, description="[m/s] body lateral velocity")
    r: Finite = Field(0.0, ge=-5.0, le=5.0, description="[rad/s] yaw rate")
    s: Finite = Field(ge=-1e5, le=1e5, description="[m] Frenet progress")
    l: Finite = Field(0.0, ge=-50.0, le=50.0, description="[m] Frenet lateral offset")  # noqa: E741


class OpponentIn(_Strict):
    """One opponent in track coordinates."""

    id: int = Field(ge=0, le=2**31 - 1)
    s: Finite = Field(ge=-1e5, le=1e5, description="[m]")
    l: Finite = Field(ge=-50.0, le=50.0, description="[m]")  # noqa: E741
    v_s: Finite = Field(ge=-20.0, le=120.0, description="[m/s] speed along the track")
    v_l: Finite = Field(0.0, ge=-30.0, le=30.0, description="[m/s] speed across the track")
    a_s: Finite = Field(
        0.0,
        ge=-60.0,
        le=60.0,
        description="[m/s²] its observed acceleration along the track (the slope of v_s over "
        "the last 0.2 s; 0: unknown)",
    )


class RolloutIn(_Strict):
    """K candidates of H steps, each step [s, l, v_x] at t + (k + 1) dt.

    Limits: ``GET /v1/model`` → ``limits`` (K ≤ 64, H ≤ 60 by default).
    """

    candidates: list[list[list[Finite]]] = Field(
        description="(K, H, 3) s [m], l [m], v_x [m/s] per step", min_length=1
    )
    dt: Finite = Field(0.1, ge=0.05, le=0.5, description="[s] candidate step")
    ego: EgoIn | None = Field(None, description="x_t; null: the server's live state")
    opponents: list[OpponentIn] | None = Field(
        None, max_length=16, description="null: the server's tracked opponents"
    )
    mu: Finite | None = Field(None, ge=MU_MIN, le=3.0, description="[-] friction to assume")


class RolloutOut(BaseModel):
    dt: float
    ego: list[list[list[float]]] = Field(description="(K, H+1, 6) x, y, psi, vx, vy, r")
    ego_frenet: list[list[list[float]]] = Field(description="(K, H+1, 2) s, l")
    opponent_ids: list[int]
    opponents: list[list[list[list[float]]]] = Field(description="(K, J, H+1, 4)")
    a: list[list[list[float]]] = Field(description="(K, H, 2) predicted a_x, a_y [m/s²]")
    eta_env: list[list[float]] = Field(description="(K, H)")
    eta_lim: list[list[float]] = Field(description="(K, H)")
    model: str
    compute_ms: float


class PredictEgoIn(_Strict):
    """Inputs u = [a_x, δ] held for one model step each (``GET /v1/model`` → dynamics_dt_s)."""

    controls: list[Annotated[list[Control], Field(min_length=2, max_length=2)]] = Field(
        min_length=1, description="(H, 2) a_x [m/s²] in [−60, 30], δ [rad] in [−0.6, 0.6]"
    )
    ego: EgoIn | None = Field(None, description="x_t; null: the server's live state")


class PredictEgoOut(BaseModel):
    dt: float
    states: list[list[float]] = Field(description="(H+1, 6) x, y, psi, vx, vy, r")
    model: str


class EnvelopeOut(BaseModel):
    v: float
    a_x_max_acc: float
    a_x_max_dec: float
    a_y_max: float
    c: float
    rho_a: float
    mu: float
    psi_temp: float
    tire_temp_c: float
    eps_wm: float


class _ArrayResponse(Response):
    """JSON with numpy arrays encoded by orjson (nested lists of floats)."""

    media_type = "application/json"

    def render(self, content: Any) -> bytes:
        import orjson

        arrays = {
            k: np.ascontiguousarray(v) if isinstance(v, np.ndarray) else v
            for k, v in content.items()
        }
        return orjson.dumps(arrays, option=orjson.OPT_SERIALIZE_NUMPY)


def _ego_state(e: EgoIn) -> EgoState:
    return EgoState(
        x=e.x, y=e.y, psi=e.psi, vx=e.vx, vy=e.vy, r=e.r, s=e.s, l=e.l, cov=np.zeros((6, 6))
    )


def _world(
    core: WorldModelCore, ego: EgoIn | None, opponents: list[OpponentIn] | None
) -> WorldState:
    try:
        w = core.world_state(_ego_state(ego) if ego is not None else None)
    except LookupError as exc:
        raise HTTPException(409, str(exc)) from None
    if opponents is not None:
        opp = np.array([[o.s, o.l, o.v_s, o.v_l] for o in opponents]).reshape(-1, 4)
        ids = np.array([o.id for o in opponents], dtype=np.int64)
        accel = np.array([o.a_s for o in opponents], dtype=np.float64)
        w = replace(w, opponents=opp, ids=ids, accel=accel)
    return w


def _finite_or_422(*arrays: np.ndarray) -> None:
    if not all(np.all(np.isfinite(a)) for a in arrays):
        raise HTTPException(
            422, "the prediction left the model's domain (non-finite values): check the inputs"
        )


def create_app(core: WorldModelCore) -> FastAPI:
    """The FastAPI application over a :class:`services.nodes.world_model.node.WorldModelCore`."""
    app = FastAPI(
        title="limitrace world model",
        version=core.bundle.version,
        description=__doc__,
    )

    answer_validation_errors(app)  # where and what, without echoing a NaN JSON cannot carry

    @app.post("/v1/rollout", response_model=RolloutOut, responses={409: {}, 413: {}, 422: {}})
    def rollout(body: RolloutIn) -> Response:
        """Parallel futures F_t of K candidates (S5.4, eq. supp_parallel_futures)."""
        K = len(body.candidates)
        H = max(len(c) for c in body.candidates)
        lim = core.settings
        if lim.K_max < K or lim.H_max < H:
            raise HTTPException(
                413, f"K={K}, H={H}: the limits are K ≤ {lim.K_max}, H ≤ {lim.H_max}"
            )
        if any(len(c) != H for c in body.candidates) or any(
            len(p) != 3 for c in body.candidates for p in c
        ):
            raise HTTPException(422, "candidates must be a (K, H, 3) array: [s, l, v_x] per step")
        w = _world(core, body.ego, body.opponents)
        try:
            with np.errstate(all="ignore"):  # a diverging prediction is caught below
                f = core.rollout(w, np.asarray(body.candidates, dtype=np.float64), body.dt, body.mu)
        except OverflowError as exc:
            raise HTTPException(413, str(exc)) from None
        except ValueError as exc:
            raise HTTPException(422, str(exc)) from None
        _finite_or_422(f.ego, f.opponents, f.a, f.eta_env, f.eta_lim)
        # the arrays go straight to orjson (numpy-aware): validating and encoding ~30k floats
        # through pydantic and json costs 40 ms; the response model above documents the shape
        return _ArrayResponse(
            {
                "dt": f.dt,
                "ego": f.ego,
                "ego_frenet": f.ego_frenet,
                "opponent_ids": f.opponent_ids,
                "opponents": f.opponents,
                "a": f.a,
                "eta_env": f.eta_env,
                "eta_lim": f.eta_lim,
                "model": core.bundle.version,
                "compute_ms": f.compute_ms,
            }
        )

    @app.get("/v1/envelope", response_model=EnvelopeOut)
    def envelope(
        v: Annotated[float, Query(ge=0.0, le=120.0, allow_inf_nan=False, description="[m/s]")],
        mu: Annotated[
            float | None,
            Query(ge=MU_MIN, le=3.0, allow_inf_nan=False, description="[-] μ_t"),
        ] = None,
        tire_temp: Annotated[
            float | None,
            Query(ge=-40.0, le=250.0, allow_inf_nan=False, description="[°C] mean tire temp"),
        ] = None,
        eps_wm: Annotated[
            float | None, Query(ge=0.0, le=100.0, allow_inf_nan=False, description="[-] ε")
        ] = None,
    ) -> EnvelopeOut:
        """E_t = ρ_a ρ_e ⊙ E0 at speed v (eq. supp_online_envelope); unset factors are live."""
        temps = None if tire_temp is None else np.full(4, tire_temp)
        try:
            env = core.envelope(mu=mu, tire_temps_c=temps, eps_wm=eps_wm)
        except ValueError as exc:  # e.g. ρ_a = μ/μ_ref ψ(T) exp(−λ ε) underflowing to 0
            raise HTTPException(422, f"no envelope for these factors: {exc}") from None
        a_acc, a_dec, a_y, c = env.limits_at(v)
        return EnvelopeOut(
            v=v,
            a_x_max_acc=a_acc,
            a_x_max_dec=a_dec,
            a_y_max=a_y,
            c=c,
            rho_a=env.rho_a,
            mu=env.mu,
            psi_temp=env.psi_temp,
            tire_temp_c=env.tire_temp_c,
            eps_wm=env.eps_wm,
        )

    @app.post("/v1/predict/ego", response_model=PredictEgoOut, responses={409: {}, 413: {}})
    def predict_ego(body: PredictEgoIn) -> PredictEgoOut:
        """x̂_{t+1..t+H} under the given inputs (eq. supp_wm_dyn, recursive)."""
        if len(body.controls) > core.controls_max:
            raise HTTPException(
                413, f"H={len(body.controls)}: the limit is {core.controls_max} inputs"
            )
        w = _world(core, body.ego, None)
        u = np.asarray(body.controls, dtype=np.float64)
        if np.any(np.abs(u[:, 1]) > 0.6):
            raise HTTPException(422, "steering δ must lie in [−0.6, 0.6] rad")
        try:
            with np.errstate(all="ignore"):  # a diverging prediction is caught below
                states = core.model.predict_ego(w, u)
        except OverflowError as exc:
            raise HTTPException(413, str(exc)) from None
        except ValueError as exc:
            raise HTTPException(422, str(exc)) from None
        _finite_or_422(states)
        return PredictEgoOut(dt=core.dynamics.dt, states=states.tolist(), model=core.bundle.version)

    @app.get("/v1/model")
    def model() -> dict[str, Any]:
        """Model versions, training metrics, data hashes and the request limits."""
        return core.model_info()

    @app.get("/healthz")
    def healthz() -> dict[str, Any]:
        with core.lock:
            live = core.online.ready(core.now)
        return {"ok": True, "live_world_state": live, "t": core.now}

    return app


class HttpServer:
    """uvicorn serving the app on a daemon thread, behind the guards of
    :mod:`services.runtime.http_guard` (body size, rate limit, CORS closed unless named).

    The client address the rate limit counts by is the TCP peer's: ``X-Forwarded-For`` is not
    read (``proxy_headers`` off), since nothing proxies these servers and a client could
    forge it."""

    def __init__(
        self, app: FastAPI, host: str, port: int, *, guard: HttpGuardSettings | None = None
    ) -> None:
        import uvicorn

        protect(app, guard if guard is not None else HttpGuardSettings())
        self.server = uvicorn.Server(
            uvicorn.Config(
                app,
                host=host,
                port=port,
                log_level="warning",
                access_log=False,
                proxy_headers=False,
            )
        )
        self.thread = threading.Thread(target=self.server.run, name="http", daemon=True)

    def start(self, timeout: float = 10.0) -> HttpServer:
        self.thread.start()
        t_end = time.monotonic() + timeout
        while not self.server.started and self.thread.is_alive() and time.monotonic() < t_end:
            time.sleep(0.02)
        if not self.server.started:
            raise RuntimeError("the HTTP server did not start (is the port free?)")
        return self

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=5.0)


def serve_in_thread(
    core: WorldModelCore, host: str, port: int, *, guard: HttpGuardSettings
) -> HttpServer:
    """The world model's API on ``host:port`` behind ``guard``."""
    return HttpServer(create_app(core), host, port, guard=guard).start()
