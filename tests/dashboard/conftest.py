"""Messages the dashboard tests feed in, and a store and app over them."""

from __future__ import annotations

import numpy as np
import pytest

from dashboard import OperatorDesk, SceneInfo, Store
from racing.vehicle import car_envelope
from schemas import (
    Candidates,
    Clock,
    ControlDiagnostics,
    EgoState,
    Episode,
    EpisodeStatus,
    Health,
    Mode,
    SafetyMode,
    SafetyRequest,
    TopicStats,
)

TOKEN = "dashboard-test-token"


def ego(t: float, *, v: float = 40.0, a_x: float = -5.0, a_y: float = 12.0) -> EgoState:
    m = EgoState(
        x=10.0 + v * t,
        y=2.0,
        psi=0.1,
        vx=v,
        vy=0.0,
        r=0.0,
        a_x=a_x,
        a_y=a_y,
        s=v * t,
        l=0.5,
        cov=np.eye(6),
    )
    m.header.stamp = t
    return m


def candidates(t: float, K: int = 36, H: int = 30, *, J: int = 2) -> Candidates:
    """K straight candidates fanned out in l; the last 6 rejected; #3 selected."""
    tt = 0.1 * np.arange(H)
    pts = np.zeros((K, H, 9))
    for k in range(K):
        pts[k, :, 0] = tt
        pts[k, :, 1] = 40.0 * tt
        pts[k, :, 2] = (k - K / 2) * 0.3 * tt
        pts[k, :, 4] = 40.0
        pts[k, :, 7] = 40.0 * tt
        pts[k, :, 8] = (k - K / 2) * 0.3 * tt
    rejected = np.zeros(K, dtype=bool)
    rejected[-6:] = True
    score = np.linspace(-1.0, 1.0, K)
    futures = np.stack(
        [
            np.column_stack([100.0 + 35.0 * np.arange(H + 1) * 0.1, np.full(H + 1, 1.0 * j)])
            for j in range(J)
        ]
    )
    m = Candidates(
        points=pts,
        score=score,
        s_safety=score,
        s_speed=score,
        s_violation=np.zeros(K),
        rho_track=np.zeros(K),
        rho_opponent=np.zeros(K),
        eta_lim_max=np.full(K, 0.8),
        rejected=rejected,
        reasons=["" if not r else "track" for r in rejected],
        selected=3,
        opponent_futures=futures,
        planner="world_model",
    )
    m.header.stamp = t
    return m


def mode(t: float, m: Mode, reasons: list[str] | None = None, since: float = 0.0) -> SafetyMode:
    msg = SafetyMode(mode=m, reasons=reasons or [], source="automatic", since=since)
    msg.header.stamp = t
    return msg


def health(service: str, *, dropped: int = 0) -> Health:
    return Health(
        service=service,
        version="1.2.3",
        instance="abc",
        uptime_s=5.0,
        loop_hz=50.0,
        handler_p50_ms=0.1,
        handler_p99_ms=0.4,
        topics={"sensors/imu": TopicStats(received=100, dropped=dropped)},
    )


def episode() -> Episode:
    return Episode(
        episode_id=3,
        seed=7,
        track="yas_north",
        status=EpisodeStatus.running,
        t=4.0,
        n_opponents=2,
        metrics={"progress_m": 100.0},
    )


def diagnostics(t: float) -> ControlDiagnostics:
    m = ControlDiagnostics(
        controller="cilqr",
        solve_ms=3.0,
        iterations=4,
        cost=1.0,
        converged=True,
        e_y=0.1,
        e_v=0.2,
        yaw_rate_err=0.0,
        eta_env=0.7,
        eta_lim=0.8,
    )
    m.header.stamp = t
    return m


class Sent:
    """A fake ``safety/request`` publisher that keeps what it was given."""

    def __init__(self) -> None:
        self.requests: list[SafetyRequest] = []
        self.now = 12.5

    def publish(self, req: SafetyRequest, stamp: float) -> None:
        req.header.stamp = stamp
        self.requests.append(req)


def filled_store() -> Store:
    st = Store()
    st.on_health(health("localizer", dropped=2))
    st.on_health(health("controller"))
    st.on_episode(episode())
    st.on_envelope(car_envelope().scaled(rho_a=0.9).to_message())
    for i in range(40):
        t = 0.05 * i
        st.on_diagnostics(diagnostics(t))
        st.on_ego(ego(t))
    st.on_candidates(candidates(2.0))
    st.on_mode(mode(1.0, Mode.emergency_stop, ["waiting for sensors"]))
    st.on_mode(mode(1.5, Mode.normal, since=1.5))
    st.on_clock(Clock(rate=0.8))  # --rate auto slowed the simulator
    return st


@pytest.fixture
def sent() -> Sent:
    return Sent()


@pytest.fixture
def desk(sent: Sent) -> OperatorDesk:
    return OperatorDesk(TOKEN, "alice", now=lambda: sent.now, publish=sent.publish)


@pytest.fixture
def client(desk: OperatorDesk):  # type: ignore[no-untyped-def]
    from fastapi.testclient import TestClient

    from dashboard import create_app

    with TestClient(create_app(filled_store(), desk, SceneInfo(port=8081))) as c:
        yield c
