"""Missing services (the fleet addition to S9) and the settings' validation."""

from __future__ import annotations

import math

import pytest

from racing.safety import ResidualThreshold, SafetySettings, ServiceSeen, fleet_check
from schemas import Mode

KW = {"timeout_s": 3.0, "critical": ("localizer", "controller"), "degrading": ("planner",)}
ALIVE = ServiceSeen(t_seen=9.0, healthy=True)


def check(**services: ServiceSeen) -> tuple[Mode, tuple[str, ...]]:
    everyone = {"localizer": ALIVE, "controller": ALIVE, "planner": ALIVE} | services
    result = fleet_check(everyone, 10.0, **KW)  # type: ignore[arg-type]
    return result.mode, result.reasons


def test_all_present_is_normal() -> None:
    assert check() == (Mode.normal, ())


def test_missing_or_unhealthy_critical_services_stop() -> None:
    assert check(localizer=ServiceSeen()) == (
        Mode.emergency_stop,
        ("fleet: localizer missing (never seen)",),
    )
    assert check(controller=ServiceSeen(6.5, True)) == (
        Mode.emergency_stop,
        ("fleet: controller missing (silent 3.5 s)",),
    )
    assert check(controller=ServiceSeen(9.0, False)) == (
        Mode.emergency_stop,
        ("fleet: controller unhealthy",),
    )
    lost = ServiceSeen(9.0, True, t_lost=9.5)
    assert check(localizer=lost)[1] == ("fleet: localizer missing (liveliness lost)",)
    back = ServiceSeen(9.8, True, t_lost=9.5)  # seen again after the token went
    assert check(localizer=back) == (Mode.normal, ())


def test_a_missing_planner_degrades() -> None:
    assert check(planner=ServiceSeen()) == (
        Mode.degradation,
        ("fleet: planner missing (never seen)",),
    )


def test_the_worst_service_wins_and_every_reason_is_kept() -> None:
    mode, reasons = check(planner=ServiceSeen(), localizer=ServiceSeen(9.0, False))
    assert mode == Mode.emergency_stop and len(reasons) == 2


def test_unlisted_services_are_not_watched() -> None:
    assert fleet_check({}, 0.0, timeout_s=1.0, critical=(), degrading=()).mode == Mode.normal


def test_default_settings_are_valid() -> None:
    st = SafetySettings()
    assert set(st.residual_thresholds) == {
        "gnss_pos",
        "gnss_psi",
        "lidar_pos",
        "lidar_psi",
        "optical_v",
        "wheels_vx",
    }
    for th in st.residual_thresholds.values():
        assert 0 < th.delta_d <= th.delta_c


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"timeout_imu_s": 0.0}, "timeout_imu_s must be > 0"),
        ({"delta_kw": math.nan}, "delta_kw must be > 0"),
        ({"rho_vel": 1.0}, r"rho_vel must be in \[0, 1\)"),
        ({"relax_hold_s": -1.0}, "relax_hold_s must be finite and >= 0"),
        ({"min_samples": 0}, "min_samples must be >= 1"),
        ({"lidar_min_fitness": 2.0}, "lidar_min_fitness"),
        ({"fleet_degrading": ("planner", "localizer")}, "in both fleet_critical"),
        ({"residual_thresholds": {"gnss_pos": (0.5, 2.0)}}, "must be a ResidualThreshold"),
    ],
)
def test_bad_settings_fail_loudly(kw: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        SafetySettings(**kw)  # type: ignore[arg-type]


def test_degradation_threshold_must_not_exceed_the_critical_one() -> None:
    with pytest.raises(ValueError, match="delta_d <= delta_c"):
        ResidualThreshold(2.0, 1.0)
