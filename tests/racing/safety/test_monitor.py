"""SafetyMonitor end to end over a deterministic feed (S9; DESIGN §6)."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

from racing.safety import SafetyDecision, SafetyMonitor, SafetySettings, sign_request
from schemas import (
    Gnss,
    GnssFix,
    Header,
    Mode,
    OpticalSpeed,
    ResidualChannel,
    SafetyMode,
    SafetyRequest,
    WheelSpeeds,
)
from schemas.codec import decode, encode

from .drive import RADIUS, Drive, modes

E, D, N = Mode.emergency_stop, Mode.degradation, Mode.normal
TOKEN = "tok"
SERVICES = [("localizer", E), ("controller", E), ("planner", D)]  # fleet defaults


def racing(**settings: object) -> Drive:
    """A car at 50 m/s, every check clear and the monitor armed (t = 1.5 s)."""
    drive = Drive(SafetyMonitor(SafetySettings(**settings)))  # type: ignore[arg-type]
    out = drive.run(1.5)
    assert out[-1].mode == N and out[-1].armed
    return drive


def starts_with(decision: SafetyDecision, prefix: str) -> bool:
    return any(r.startswith(prefix) for r in decision.reasons)


# ---- start-up ---------------------------------------------------------------------------


def test_before_any_data_the_mode_is_emergency_stop_waiting_for_sensors() -> None:
    d = SafetyMonitor().evaluate(0.0)
    assert d.mode == E and not d.armed
    assert d.reasons[0] == "waiting for sensors"
    assert "dropout: imu (never seen)" in d.reasons
    assert "fleet: localizer missing (never seen)" in d.reasons
    assert d.source == "automatic" and d.since == 0.0


def test_start_up_arms_once_everything_is_seen_then_races() -> None:
    drive = Drive()
    out = drive.run(3.0)
    first_normal = modes(out).index(N)
    assert set(modes(out)[:first_normal]) == {E}
    assert set(modes(out)[first_normal:]) == {N}
    # the services are first seen at t = 0.1 s (10 Hz outputs), then arm_hold_s = 0.2 s
    assert out[first_normal].t == pytest.approx(0.3)
    assert out[-1].reasons == () and out[-1].source == "none"


def test_a_new_episode_rearms_at_once_and_keeps_sensors_services_and_the_operator() -> None:
    """After a teleport the windows and the arbiter start again, but nothing went silent:
    the restarted monitor arms after arm_hold_s alone, not after every sensor's first
    sample; an operator's standing request survives."""
    drive = racing()
    assert drive.monitor.on_request(drive.t, request(D, drive.t, "n1"), verified=True)
    drive.monitor = drive.monitor.restarted()
    out = drive.run(1.0)
    assert out[0].mode == E and not out[0].armed  # it arms anew
    assert all("never seen" not in r for d in out for r in d.reasons)
    armed = next(d for d in out if d.armed)
    assert armed.t - out[0].t <= drive.monitor.settings.arm_hold_s + 0.03
    assert out[-1].mode == D and out[-1].source == "operator"  # the request still stands


def test_decision_becomes_a_safety_mode_message() -> None:
    d = racing().run(0.02)[-1]
    msg = d.to_message()
    assert isinstance(msg, SafetyMode) and msg.header.stamp == d.t
    assert decode(encode(msg), SafetyMode).mode == N
    assert d.message_fields().keys() == {
        "mode",
        "reasons",
        "source",
        "since",
        "automatic",
        "operator",
    }


# ---- S9.1 dropout -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("sensor", "expect"),
    [("imu", E), ("wheels", E), ("optical_speed", D), ("gnss", N), ("lidar_pose", N)],
)
def test_one_sensor_silent(sensor: str, expect: Mode) -> None:
    drive = racing()
    drive.silent.add(sensor)
    out = drive.run(1.0)
    assert out[-1].dropout.mode == expect
    assert out[-1].automatic == expect
    assert starts_with(out[-1], f"dropout: {sensor} (silent")


def test_gnss_alone_failing_is_no_emergency_stop_but_both_positions_are() -> None:
    drive = racing()
    drive.silent.add("gnss")
    assert max(modes(drive.run(2.0))) <= D
    drive.silent.add("lidar_pose")
    d = drive.run(1.0)[-1]
    assert d.mode == E and not d.availability.s_pos


def test_silence_is_detected_within_the_timeout() -> None:
    drive = racing()
    t0 = drive.t
    drive.loc_reports_all = True  # only the monitor's own timeout
    drive.silent.add("imu")
    out = drive.run(0.3)
    t_stop = next(d.t for d in out if d.mode == E)
    # last IMU sample at t0, evaluated at 50 Hz
    timeout = drive.monitor.settings.timeout_imu_s
    assert timeout < t_stop - t0 <= timeout + 0.02 + 1e-9


def test_dropout_is_derived_from_arrivals_even_if_the_localizer_says_all_is_well() -> None:
    drive = racing()
    drive.loc_reports_all = True
    drive.silent.add("wheels")
    assert drive.run(0.5)[-1].mode == E


def test_dead_localizer_stops_the_car_quickly() -> None:
    drive = racing()
    drive.localizer = False
    out = drive.run(0.5)
    d = next(d for d in out if d.mode == E)
    timeout = drive.monitor.settings.timeout_residuals_s
    assert d.t - 1.5 <= timeout + 0.02 + 1e-9  # the residuals' timeout
    assert starts_with(d, "residual: no state/residuals for")


def test_the_localizer_flags_are_anded_in() -> None:
    drive = racing()
    drive.loc_unavailable.add("kis")
    d = drive.run(0.1)[-1]
    assert d.mode == D
    assert "dropout: optical_speed (localizer reports unavailable)" in d.reasons
    drive = Drive(SafetyMonitor(SafetySettings(use_localizer_availability=False)))
    drive.loc_unavailable.add("kis")
    assert set(modes(drive.run(3.0)[-50:])) == {N}


def test_invalid_messages_do_not_count_as_arrivals() -> None:
    mon = SafetyMonitor()
    no_fix = Gnss(t_meas=0.0, p=np.zeros(3), sigma=np.ones(3), fix=GnssFix.none)
    mon.on_sensor("gnss", 0.0, no_fix)
    nan_wheels = WheelSpeeds(t_meas=0.0, omega=np.array([np.nan, 1, 1, 1.0]), radius=RADIUS)
    mon.on_sensor("wheels", 0.0, nan_wheels)
    d = mon.evaluate(0.01)
    assert "dropout: gnss (never seen)" in d.reasons
    assert "dropout: wheels (never seen)" in d.reasons


def test_late_messages_count_as_silent() -> None:
    mon = SafetyMonitor()
    mon.on_sensor("optical_speed", 1.0, OpticalSpeed(t_meas=0.5, vx=1.0, vy=0.0))
    assert not mon.evaluate(1.0).availability.s_kis  # 0.5 s old on arrival > 0.1 s


def test_unknown_sensor_names_fail_loudly() -> None:
    with pytest.raises(ValueError, match="unknown sensor 'gps'"):
        SafetyMonitor().on_sensor("gps", 0.0)


# ---- S9.2 velocity ------------------------------------------------------------------------


def test_sustained_wheel_mismatch_stops() -> None:
    drive = racing()
    drive.bias["wheels"] = 10.0  # > δ_kw = 7 m/s
    d = drive.run(0.5)[-1]
    assert d.velocity.mode == E and d.mode == E
    assert starts_with(d, "velocity: e_kw ")


def test_sustained_estimator_mismatch_stops() -> None:
    drive = racing()
    drive.bias["est"] = 3.0  # > δ_ke = 2 m/s
    d = drive.run(0.5)[-1]
    assert d.velocity.mode == E
    assert re.fullmatch(r"velocity: e_ke [23]\.\d\d m/s > 2 \(100% of 0\.3 s\)", d.reasons[0])


def test_wheel_mismatch_below_the_threshold_is_tolerated() -> None:
    drive = racing()
    drive.bias["wheels"] = -5.0  # the front-wheel slip of hard ABS braking at 70 m/s
    assert set(modes(drive.run(1.0))) == {N}


def speeds(mon: SafetyMonitor, t: float, v_whl: float, vx: float, dt_kis: float = 0.0) -> None:
    """Wheel speeds (all four at v_whl) and the optical speed vx, both arriving at t."""
    mon.on_sensor("wheels", t, WheelSpeeds(t_meas=t, omega=np.full(4, v_whl), radius=1.0))
    mon.on_sensor("optical_speed", t, OpticalSpeed(t_meas=t + dt_kis, vx=vx, vy=0.0))


def test_isolated_speed_spikes_are_ignored_sustained_ones_are_not() -> None:
    mon = SafetyMonitor()
    for k in range(1, 301):  # 100 Hz; every 5th optical sample is off by 20 m/s
        speeds(mon, k / 100, 30.0, 50.0 if k % 5 == 0 else 30.0)
        assert mon.evaluate(k / 100).velocity.mode == N
    for k in range(301, 331):  # then it stays off
        speeds(mon, k / 100, 30.0, 50.0)
    assert mon.evaluate(3.3).velocity.mode == E


def test_speeds_far_apart_in_time_are_not_compared() -> None:
    mon = SafetyMonitor()
    for k in range(50):  # optical measured 50 ms before the newest wheel speeds: no pair
        speeds(mon, k / 100, 30.0, 0.0, dt_kis=-0.05)
    assert mon.evaluate(0.5).velocity.mode == N


# ---- S9.3 residuals -----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("biases", "expect", "reason"),
    [
        ({"gnss_pos": 3.0}, D, "residual: gnss_pos critical"),  # one position source: backup
        ({"lidar_pos": 4.0}, D, "residual: lidar_pos critical"),
        ({"gnss_pos": 3.0, "lidar_pos": 4.0}, E, "residual: lidar_pos critical"),
        ({"optical_v": 2.0}, E, "residual: optical_v critical"),
        ({"lidar_pos": 2.0}, D, "residual: lidar_pos degraded"),
        ({"wheels_vx": 20.0}, D, "residual: wheels_vx degraded"),  # wheels: no critical set
        ({"gnss_psi": 0.1}, D, "residual: gnss_psi degraded"),
    ],
)
def test_sustained_residuals(biases: dict[str, float], expect: Mode, reason: str) -> None:
    drive = racing()
    drive.residual_bias.update(biases)
    d = drive.run(1.0)[-1]
    assert d.residual.mode == expect and d.mode == expect
    assert starts_with(d, reason)


def test_heading_residuals_are_wrapped() -> None:
    drive = racing()
    drive.residual_bias["lidar_psi"] = 2 * np.pi  # a full turn is no error
    assert set(modes(drive.run(1.0))) == {N}


def test_isolated_position_outliers_are_ignored() -> None:
    drive = racing()
    for _ in range(20):  # one GNSS sample in four is 5 m off
        drive.residual_bias["gnss_pos"] = 5.0
        out = drive.run(0.05)
        drive.residual_bias["gnss_pos"] = 0.0
        out += drive.run(0.15)
        assert set(modes(out)) == {N}


def test_unknown_channels_are_listed_not_checked() -> None:
    drive = racing()
    ch = ResidualChannel(
        name="radar_v",
        group="radar",
        t_meas=0.0,
        innovation=np.array([99.0]),
        nis=1.0,
        huber_weight=np.ones(1),
    )
    drive.extra_channels.append(ch)
    assert drive.run(0.5)[-1].mode == N
    assert drive.monitor.unchecked_channels == {"radar_v"}


def test_a_residual_toggling_around_its_threshold_does_not_flap() -> None:
    drive = racing()
    out = []
    for _ in range(10):
        drive.residual_bias["lidar_pos"] = 1.7  # just above δ_d = 1.5 m
        out += drive.run(0.4)
        drive.residual_bias["lidar_pos"] = 1.3  # just below
        out += drive.run(0.4)
    m = modes(out)
    first = m.index(D)
    assert set(m[first:]) == {D}


# ---- fleet --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("service", "expect"), [("localizer", E), ("controller", E), ("planner", D)]
)
def test_missing_service(service: str, expect: Mode) -> None:
    drive = racing()
    drive.services[service] = None  # goes silent at t = 1.5 s (last sign of life: 1.5 s)
    out = drive.run(3.0)
    assert out[-1].fleet.mode == expect
    assert starts_with(out[-1], f"fleet: {service} missing (silent")
    t_first = next(d.t for d in out if d.fleet.mode == expect)
    timeout = drive.monitor.settings.fleet_timeout_s
    assert 1.5 + timeout - 1e-9 <= t_first <= 1.5 + timeout + 0.02 + 1e-9  # next evaluation


@pytest.mark.parametrize(
    ("service", "expect"), [("localizer", E), ("controller", E), ("planner", D)]
)
def test_unhealthy_or_lost_service(service: str, expect: Mode) -> None:
    drive = racing()
    drive.services[service] = False
    assert drive.run(1.0)[-1].fleet.reasons == (f"fleet: {service} unhealthy",)
    drive.services[service] = True
    drive.run(1.0)
    drive.monitor.on_service_lost(service, drive.t)
    d = drive.run(0.02)[-1]
    assert d.fleet.mode == expect
    assert d.fleet.reasons == (f"fleet: {service} missing (liveliness lost)",)


# ---- operator -----------------------------------------------------------------------------


def request(mode: Mode | None, stamp: float, nonce: str, reason: str = "") -> SafetyRequest:
    return SafetyRequest(
        header=Header(stamp=stamp),
        mode=mode,
        operator="alice",
        reason=reason,
        nonce=nonce,
        signature=sign_request(mode, "alice", nonce, stamp, TOKEN),
    )


def test_operator_escalates_immediately() -> None:
    drive = racing()
    mon = drive.monitor
    assert mon.on_request(drive.t, request(E, drive.t, "a", "debris at T3"), verified=True)
    d = mon.evaluate(drive.t)
    assert (d.mode, d.source, d.operator, d.automatic) == (E, "operator", E, N)
    assert "operator: alice: debris at T3" in d.reasons


def test_unverified_requests_change_nothing() -> None:
    drive = racing()
    assert not drive.monitor.on_request(drive.t, request(E, drive.t, "a"), verified=False)
    assert drive.monitor.evaluate(drive.t).mode == N
    assert drive.monitor.requests_refused == 1


def test_clearing_returns_only_when_the_automatic_checks_allow() -> None:
    drive = racing()
    mon = drive.monitor
    mon.on_request(drive.t, request(D, drive.t, "a"), verified=True)
    drive.silent.add("optical_speed")  # automatic: Degradation as well
    d = drive.run(2.0)[-1]
    assert (d.mode, d.source) == (D, "both")
    assert "operator: alice: requested degradation" in d.reasons
    mon.on_request(drive.t, request(None, drive.t, "b"), verified=True)  # cleared
    out = drive.run(2.0)
    assert set(modes(out)) == {D}  # the optical speed is still missing
    assert out[-1].operator is None and out[-1].source == "automatic"
    drive.silent.clear()
    out = drive.run(1.5)
    assert modes(out)[-1] == N  # relax_hold_s after the checks cleared
    assert modes(out)[:40] == [D] * 40


def test_a_normal_request_cannot_override_the_checks() -> None:
    drive = racing()
    drive.silent.add("optical_speed")
    drive.run(0.5)
    drive.monitor.on_request(drive.t, request(N, drive.t, "a"), verified=True)
    assert set(modes(drive.run(2.0))) == {D}


def test_operator_emergency_stop_at_speed_ends_only_at_standstill() -> None:
    drive = racing()
    mon = drive.monitor
    mon.on_request(drive.t, request(E, drive.t, "a"), verified=True)
    drive.run(0.5)
    mon.on_request(drive.t, request(None, drive.t, "b"), verified=True)
    out = drive.run(3.0)
    assert set(modes(out)) == {E}
    assert out[-1].reasons == ("hold: emergency_stop until standstill (speed 50.0 m/s)",)
    assert out[-1].source == "operator"  # the one who demanded it last
    drive.v = 0.0
    out = drive.run(2.5)
    assert modes(out)[-1] == N and D in modes(out)


def test_an_older_request_does_not_replace_a_newer_one() -> None:
    drive = racing()
    mon = drive.monitor
    mon.on_request(drive.t, request(D, drive.t, "new"), verified=True)
    assert not mon.on_request(drive.t, request(None, drive.t - 0.5, "old"), verified=True)
    assert mon.evaluate(drive.t).operator == D


def test_settings_are_carried_not_copied() -> None:
    st = SafetySettings(relax_hold_s=0.5)
    assert SafetyMonitor(st).settings is st
    assert dataclasses.replace(st, relax_hold_s=0.25).relax_hold_s == 0.25
