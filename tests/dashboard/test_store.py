"""The store: latest messages, downsampled histories, mode changes, liveness, threads."""

from __future__ import annotations

import threading

import numpy as np

from dashboard import Store, StoreSettings
from schemas import Envelope as EnvelopeMsg
from schemas import Mode

from .conftest import diagnostics, ego, health, mode


def test_traces_and_trail_are_downsampled_and_bounded() -> None:
    st = Store(StoreSettings(trace_s=1.0, trace_dt_s=0.1, trail_s=0.5, trail_dt_s=0.05))
    st.on_diagnostics(diagnostics(0.0))
    for i in range(400):  # 2 s at 200 Hz
        st.on_ego(ego(0.005 * i))
    s = st.snapshot()
    assert len(s.traces) == 10 and len(s.trail) == 10
    assert np.allclose(np.diff([p.t for p in s.traces]), 0.1, atol=0.006)
    assert s.traces[-1].eta_env == 0.7 and s.t == s.ego.header.stamp  # type: ignore[union-attr]


def test_a_clock_that_goes_back_starts_the_traces_anew() -> None:
    st = Store()
    for i in range(50):
        st.on_ego(ego(10.0 + 0.1 * i))
    st.on_ego(ego(0.0))
    assert [p.t for p in st.snapshot().traces] == [0.0]


def test_only_changes_of_mode_are_recorded() -> None:
    st = Store()
    for t, m in (
        (0.0, Mode.emergency_stop),
        (0.1, Mode.emergency_stop),
        (0.2, Mode.normal),
        (0.3, Mode.normal),
        (0.4, Mode.degradation),
    ):
        st.on_mode(mode(t, m))
    ch = st.snapshot().mode_changes
    assert [(c.previous, c.mode, c.t) for c in ch] == [
        (None, Mode.emergency_stop, 0.0),
        (Mode.emergency_stop, Mode.normal, 0.2),
        (Mode.normal, Mode.degradation, 0.4),
    ]


def test_services_age_out_in_wall_time() -> None:
    now = [100.0]
    st = Store(StoreSettings(health_timeout_s=3.0), wall=lambda: now[0])
    st.on_health(health("planner"))
    seen = st.snapshot().services["planner"]
    assert st.alive(seen)
    now[0] += 3.5
    assert not st.alive(seen) and st.age_s(seen) == 3.5


def test_an_invalid_envelope_is_counted_not_kept() -> None:
    st = Store()
    bad = EnvelopeMsg(
        speeds=np.array([1.0, 0.5]),
        a_x_max_acc=np.ones(2),
        a_x_max_dec=np.ones(2),
        a_y_max=np.ones(2),
        c=np.full(2, 2.0),
        rho_e=np.ones(3),
    )
    st.on_envelope(bad)
    assert st.envelope_errors == 1 and st.snapshot().envelope is None


def test_readers_and_writers_on_threads() -> None:
    st = Store()
    stop = threading.Event()

    def write() -> None:
        i = 0
        while not stop.is_set():
            st.on_ego(ego(0.005 * i))
            i += 1

    w = threading.Thread(target=write)
    w.start()
    try:
        for _ in range(300):
            s = st.snapshot()
            assert len(s.traces) <= st.settings.trace_s / st.settings.trace_dt_s
    finally:
        stop.set()
        w.join()


def test_a_standby_is_listed_beside_the_active_instance_until_promoted() -> None:
    from schemas import Health

    clock = [0.0]
    st = Store(wall=lambda: clock[0])

    def health(instance: str, role: str) -> Health:
        return Health(
            service="controller", version=f"0.1.0+{instance}", instance=instance,
            uptime_s=1.0, loop_hz=50.0, handler_p50_ms=1.0, handler_p99_ms=2.0, role=role,
        )  # fmt: skip

    st.on_health(health("cilqr", "active"))
    st.on_health(health("osqp", "standby"))
    assert set(st.snapshot().services) == {"controller", "controller#osqp"}
    st.on_health(health("osqp", "active"))  # the swap
    st.on_health(health("cilqr", "standby"))  # the old one, retiring
    s = st.snapshot().services
    assert s["controller"].health.instance == "osqp" and set(s) == {
        "controller",
        "controller#cilqr",
    }
    clock[0] = 100.0
    st.on_health(health("osqp", "active"))
    assert set(st.snapshot().services) == {"controller"}  # the retired one is forgotten
