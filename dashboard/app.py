"""The dashboard's HTTP API and page (FastAPI; OpenAPI at ``/docs`` and ``/openapi.json``).

==============================  ==============================================================
``GET /``                       the page: viser scene, envelope, traces, safety and fleet panels
``GET /api/state``              latest ego state, safety mode, active service versions
``GET /api/services``           services seen on ``fleet/health/*``: version, health, drops
``GET /api/safety``             the safety mode, its reasons, since when, and recent changes
``POST /api/safety/mode``       request a mode (bearer token): signed ``safety/request``
``POST /api/fleet/swap``        hot-swap a service's version (bearer token): signed ``fleet/swap``
``GET /api/episode``            the simulator's current episode
``GET /api/envelope``           E_t and E0 at the current speed, current (a_x, a_y) and trail
``GET /api/traces``             speed, η_env and η_lim over the last seconds
``GET /api/scene``              the viser port and what the scene last drew
==============================  ==============================================================

Only the two POSTs change anything, and only with ``Authorization: Bearer
<token>`` (the operator token, ``LIMITRACE_TOKEN``): without it or with a wrong one the
answer is 401 and nothing is published. A body that fails validation is a 422 that says where
and what, without echoing the value (:mod:`dashboard.http_errors`). Units are SI; times are
simulated seconds. The service that serves this app (:mod:`services.nodes.dashboard`) puts
body-size, rate and CORS guards in front of it (``services.runtime.http_guard``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from fastapi import Depends, FastAPI, HTTPException
from fastapi.responses import HTMLResponse
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import BaseModel, Field

from .http_errors import answer_validation_errors
from .operator import OperatorDesk, RequestedMode
from .store import Snapshot, Store

__all__ = ["SceneInfo", "create_app"]

PAGE = Path(__file__).with_name("static") / "index.html"
ENVELOPE_POINTS = 96  # boundary points per super-ellipse
_bearer = HTTPBearer(auto_error=False, description="the operator token (LIMITRACE_TOKEN)")


# ---- response models ----------------------------------------------------------------------
class EgoOut(BaseModel):
    t: float = Field(description="[s] stamp")
    x: float = Field(description="[m] world")
    y: float = Field(description="[m] world")
    psi: float = Field(description="[rad]")
    vx: float = Field(description="[m/s] body")
    vy: float = Field(description="[m/s] body")
    r: float = Field(description="[rad/s]")
    a_x: float = Field(description="[m/s²] body")
    a_y: float = Field(description="[m/s²] body")
    s: float = Field(description="[m] Frenet")
    l: float = Field(description="[m] Frenet, left positive")  # noqa: E741
    speed: float = Field(description="[m/s]")
    valid: bool


class ModeOut(BaseModel):
    mode: str = Field(description="normal | degradation | emergency_stop")
    reasons: list[str]
    source: str
    since: float = Field(description="[s] bus time the mode began")
    automatic: str
    operator: str | None
    t: float = Field(description="[s] stamp of the latest safety/mode")


class ControlOut(BaseModel):
    controller: str
    status: str
    eta_env: float
    eta_lim: float
    solve_ms: float


class StateOut(BaseModel):
    t: float = Field(description="[s] newest bus stamp seen")
    ego: EgoOut | None
    mode: ModeOut | None
    control: ControlOut | None
    versions: dict[str, str] = Field(description="service → version of the live services")
    planner: str | None
    rtf: float | None = Field(
        None, description="[-] real-time factor: simulated seconds per wall second"
    )


class ServiceOut(BaseModel):
    service: str
    version: str
    instance: str
    role: str = Field(description="active | standby (a hot swap's new or old instance)")
    alive: bool = Field(description="health seen within the timeout")
    age_s: float = Field(description="[s] wall time since its last health message")
    status: str
    ready: bool
    detail: str
    uptime_s: float
    loop_hz: float
    handler_p99_ms: float
    received: int
    dropped: int = Field(description="payloads dropped (undecodable, invalid, too new)")
    dropped_by_topic: dict[str, int]


class ModeChangeOut(BaseModel):
    t: float
    mode: str
    previous: str | None
    reasons: list[str]
    source: str


class SafetyOut(BaseModel):
    mode: ModeOut | None
    changes: list[ModeChangeOut] = Field(description="recent mode changes, oldest first")
    requests_sent: int


class ModeRequestIn(BaseModel):
    mode: RequestedMode = Field(description="the requested mode, or clear")
    reason: str = Field("", max_length=200, description="free text, kept with the request")


class ModeRequestOut(BaseModel):
    published: bool
    mode: RequestedMode
    operator: str
    nonce: str
    stamp: float = Field(description="[s] bus time the request was signed at")


class EpisodeOut(BaseModel):
    episode_id: int
    seed: int
    kind: str
    track: str
    status: str
    t: float
    horizon_s: float
    n_opponents: int
    mu: float
    reason: str
    metrics: dict[str, float]


class EpisodeReply(BaseModel):
    episode: EpisodeOut | None


class LimitsOut(BaseModel):
    a_x_acc: float = Field(description="[m/s²]")
    a_x_dec: float = Field(description="[m/s²], positive")
    a_y: float = Field(description="[m/s²]")
    c: float = Field(description="[-] super-ellipse exponent")
    boundary: list[list[float]] = Field(description="(N, 2) a_x, a_y on the boundary")


class EnvelopeOut(BaseModel):
    v: float = Field(description="[m/s] speed the envelopes are taken at")
    a: list[float] | None = Field(description="(2,) current a_x, a_y [m/s²]")
    trail: list[list[float]] = Field(description="(N, 2) recent a_x, a_y, oldest first")
    E_t: LimitsOut | None
    E0: LimitsOut | None
    rho_a: float | None
    mu: float | None
    mode_scale: float | None
    eta_env: float | None = Field(description="[-] η_env of the current (a_x, a_y) in E_t")


class TracesOut(BaseModel):
    t: list[float]
    v: list[float | None]
    eta_env: list[float | None]
    eta_lim: list[float | None]


class CandidatesOut(BaseModel):
    received: int = Field(description="plan/candidates messages received")
    count: int
    rejected: int
    selected: int | None
    score_min: float | None
    score_max: float | None
    planner: str | None
    t: float | None


class SceneOut(BaseModel):
    viser_port: int | None = Field(description="the viser scene's port (null: no scene)")
    frames: int = Field(description="scene updates so far")
    candidates_drawn: int = Field(description="candidate messages the scene drew")
    candidates: CandidatesOut


class SceneInfo:
    """What the page needs to know about the viser scene (filled in by its owner)."""

    def __init__(self, port: int | None = None) -> None:
        self.port = port
        self.frames = 0
        self.candidates_drawn = 0


# ---- conversions --------------------------------------------------------------------------
def _f(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _mode(s: Snapshot) -> ModeOut | None:
    m = s.mode
    if m is None:
        return None
    return ModeOut(
        mode=m.mode.name,
        reasons=list(m.reasons),
        source=m.source,
        since=m.since,
        automatic=m.automatic.name,
        operator=m.operator.name if m.operator is not None else None,
        t=m.header.stamp,
    )


def _ego(s: Snapshot) -> EgoOut | None:
    e = s.ego
    if e is None:
        return None
    return EgoOut(
        t=e.header.stamp,
        x=e.x,
        y=e.y,
        psi=e.psi,
        vx=e.vx,
        vy=e.vy,
        r=e.r,
        a_x=e.a_x,
        a_y=e.a_y,
        s=e.s,
        l=e.l,
        speed=math.hypot(e.vx, e.vy),
        valid=e.valid,
    )


def _limits(env: Any, v: float) -> LimitsOut:
    a_acc, a_dec, a_y, c = env.limits_at(v)
    phi = np.linspace(0.0, 2.0 * np.pi, ENVELOPE_POINTS + 1)
    cs, sn = np.cos(phi), np.sin(phi)
    ax_lim = np.where(cs >= 0.0, a_acc, a_dec)
    rad = ((np.abs(cs) / ax_lim) ** c + (np.abs(sn) / a_y) ** c) ** (-1.0 / c)
    pts = np.column_stack([rad * cs, rad * sn]).round(3)
    return LimitsOut(a_x_acc=a_acc, a_x_dec=a_dec, a_y=a_y, c=c, boundary=pts.tolist())


def services_out(store: Store, s: Snapshot) -> list[ServiceOut]:
    out = []
    for name in sorted(s.services):
        seen = s.services[name]
        h = seen.health
        dropped = {k: v.dropped for k, v in h.topics.items() if v.dropped}
        out.append(
            ServiceOut(
                service=h.service,
                version=h.version,
                instance=h.instance,
                role=h.role,
                alive=store.alive(seen),
                age_s=store.age_s(seen),
                status=h.status,
                ready=h.ready,
                detail=h.detail,
                uptime_s=h.uptime_s,
                loop_hz=h.loop_hz,
                handler_p99_ms=h.handler_p99_ms,
                received=sum(v.received for v in h.topics.values()),
                dropped=sum(dropped.values()),
                dropped_by_topic=dropped,
            )
        )
    return out


def candidates_out(s: Snapshot) -> CandidatesOut:
    c = s.candidates
    if c is None:
        return CandidatesOut(
            received=0,
            count=0,
            rejected=0,
            selected=None,
            score_min=None,
            score_max=None,
            planner=None,
            t=None,
        )
    score = np.asarray(c.score, dtype=np.float64)
    finite = score[np.isfinite(score)]
    return CandidatesOut(
        received=s.candidates_received,
        count=int(np.asarray(c.points).shape[0]),
        rejected=int(np.count_nonzero(np.asarray(c.rejected))),
        selected=c.selected if c.selected >= 0 else None,
        score_min=float(finite.min()) if finite.size else None,
        score_max=float(finite.max()) if finite.size else None,
        planner=c.planner or None,
        t=c.header.stamp,
    )


class SwapIn(BaseModel):
    service: str = Field(min_length=1, max_length=40, pattern=r"^[a-z_]+$")
    to: str = Field(min_length=1, max_length=80, description="variant or version, e.g. osqp_mpc")
    timeout_s: float = Field(default=30.0, gt=0.0, le=300.0, allow_inf_nan=False)


class SwapOut(BaseModel):
    ok: bool
    service: str
    reason: str
    old_instance: str
    old_version: str
    new_instance: str
    new_version: str
    healthy_s: float
    total_s: float


#: the node's swap client: (service, to, timeout_s) → the launcher's reply, None if none came
Swapper = Callable[[str, str, float], Any]


# ---- the app ------------------------------------------------------------------------------
def create_app(
    store: Store,
    desk: OperatorDesk,
    scene: SceneInfo | None = None,
    swapper: Swapper | None = None,
) -> FastAPI:
    """The FastAPI application over a :class:`~dashboard.store.Store`."""
    scene = scene or SceneInfo()
    app = FastAPI(title="limitrace dashboard", version="1.0", description=__doc__)
    answer_validation_errors(app)  # a 422 that never echoes a NaN it cannot encode

    @app.get("/", response_class=HTMLResponse, include_in_schema=False)
    def page() -> HTMLResponse:
        return HTMLResponse(PAGE.read_text(encoding="utf-8"))

    @app.get("/api/state", response_model=StateOut)
    def state() -> StateOut:
        """Latest ego state, safety mode, controller figures and service versions."""
        s = store.snapshot()
        d = s.diagnostics
        control = (
            ControlOut(
                controller=d.controller,
                status=d.status.value,
                eta_env=d.eta_env,
                eta_lim=d.eta_lim,
                solve_ms=d.solve_ms,
            )
            if d is not None
            else None
        )
        versions = {
            k: v.health.version for k, v in s.services.items() if store.alive(v) and "#" not in k
        }
        planner = s.trajectory.planner if s.trajectory is not None else None
        return StateOut(
            t=s.t,
            ego=_ego(s),
            mode=_mode(s),
            control=control,
            versions=versions,
            planner=planner,
            rtf=s.rtf,
        )

    @app.get("/api/services", response_model=list[ServiceOut])
    def services() -> list[ServiceOut]:
        """Every service seen on ``fleet/health/*``, alive or not."""
        return services_out(store, store.snapshot())

    @app.get("/api/safety", response_model=SafetyOut)
    def safety() -> SafetyOut:
        """The current mode with its reasons, and the recent mode changes."""
        s = store.snapshot()
        changes = [
            ModeChangeOut(
                t=c.t,
                mode=c.mode.name,
                previous=c.previous.name if c.previous is not None else None,
                reasons=list(c.reasons),
                source=c.source,
            )
            for c in s.mode_changes
        ]
        return SafetyOut(mode=_mode(s), changes=changes, requests_sent=len(desk.sent))

    def operator(
        credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
    ) -> None:
        """401 unless the bearer token is the operator's. A dependency: FastAPI runs it before
        it reads the body, so a caller without the token learns nothing else."""
        token = credentials.credentials if credentials is not None else None
        if not desk.authorized(token):
            raise HTTPException(
                401, "a valid operator token is required", headers={"WWW-Authenticate": "Bearer"}
            )

    @app.post(
        "/api/safety/mode",
        response_model=ModeRequestOut,
        status_code=202,
        dependencies=[Depends(operator)],
        responses={401: {"description": "no or wrong bearer token: nothing was published"}},
    )
    def request_mode(body: ModeRequestIn) -> ModeRequestOut:
        """Publish a signed operator request on ``safety/request`` (bearer token required).

        The safety monitor merges it with its own checks: a more conservative mode applies
        at once; a return towards Normal only when the automatic checks allow it.
        """
        req = desk.request(body.mode, body.reason)
        return ModeRequestOut(
            published=True,
            mode=body.mode,
            operator=req.operator,
            nonce=req.nonce,
            stamp=req.header.stamp,
        )

    @app.post(
        "/api/fleet/swap",
        response_model=SwapOut,
        dependencies=[Depends(operator)],
        responses={
            401: {"description": "no or wrong bearer token: nothing was asked"},
            503: {"description": "no launcher answered fleet/swap"},
        },
    )
    def swap(body: SwapIn) -> SwapOut:
        """Hot-swap ``service`` to ``to``, make-before-break (DESIGN §5), and wait for the
        outcome: ``ok`` false with the reason when the new version was not healthy in time
        (the old one stays active)."""
        reply = swapper(body.service, body.to, body.timeout_s) if swapper is not None else None
        if reply is None:
            raise HTTPException(503, "no launcher answered fleet/swap (is `limitrace up` running?)")
        return SwapOut(**reply.model_dump(exclude={"header"}))

    @app.get("/api/episode", response_model=EpisodeReply)
    def episode() -> EpisodeReply:
        """The simulator's latest ``sim/episode`` (null before the first)."""
        e = store.snapshot().episode
        if e is None:
            return EpisodeReply(episode=None)
        return EpisodeReply(
            episode=EpisodeOut(
                episode_id=e.episode_id,
                seed=e.seed,
                kind=e.kind,
                track=e.track,
                status=e.status.value,
                t=e.t,
                horizon_s=e.horizon_s,
                n_opponents=e.n_opponents,
                mu=e.mu,
                reason=e.reason,
                metrics={k: v for k, v in e.metrics.items() if math.isfinite(v)},
            )
        )

    @app.get("/api/envelope", response_model=EnvelopeOut)
    def envelope() -> EnvelopeOut:
        """E_t and E0 at the current speed, the current (a_x, a_y) and its trail."""
        s = store.snapshot()
        e = s.ego
        v = math.hypot(e.vx, e.vy) if e is not None else 0.0
        env = s.envelope
        a = [e.a_x, e.a_y] if e is not None else None
        eta = None
        if env is not None and e is not None:
            eta = _f(float(env.eta(e.a_x, e.a_y, v)))
        return EnvelopeOut(
            v=v,
            a=a,
            trail=[[ax, ay] for ax, ay in s.trail],
            E_t=_limits(env, v) if env is not None else None,
            E0=_limits(env.nominal, v) if env is not None else None,
            rho_a=env.rho_a if env is not None else None,
            mu=env.mu if env is not None else None,
            mode_scale=env.mode_scale if env is not None else None,
            eta_env=eta,
        )

    @app.get("/api/traces", response_model=TracesOut)
    def traces() -> TracesOut:
        """Speed, η_env and η_lim at ~10 Hz over the last seconds (null where unknown)."""
        tr = store.snapshot().traces
        return TracesOut(
            t=[p.t for p in tr],
            v=[_f(p.v) for p in tr],
            eta_env=[_f(p.eta_env) for p in tr],
            eta_lim=[_f(p.eta_lim) for p in tr],
        )

    @app.get("/api/scene", response_model=SceneOut)
    def scene_info() -> SceneOut:
        """The viser port for the page's frame, and what the scene last drew."""
        return SceneOut(
            viser_port=scene.port,
            frames=scene.frames,
            candidates_drawn=scene.candidates_drawn,
            candidates=candidates_out(store.snapshot()),
        )

    return app
