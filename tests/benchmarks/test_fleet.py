"""limitrace bench fleet: its analysis on a known record, and the whole fleet on one core."""

from __future__ import annotations

import shutil

import pytest

from benchmarks.fleet import FleetRecord, _reason_kind, analyse, measure_fleet, service_of
from schemas import EpisodeStatus, Mode


def test_mode_shares_reasons_and_dropout_estops_from_a_known_record() -> None:
    rec = FleetRecord()
    # 0–4 s Normal, 4–4.9 s E-stop for an IMU dropout, silence until 6 s (the last mode
    # holds SILENT_S, then "no mode"), 6–10 s Degradation
    dropout = ("dropout: imu (silent 0.07 s)",)
    velocity = ("velocity: e_kw 8.1 m/s > 7",)
    rec.modes += [(0.1 * k, Mode.normal, ()) for k in range(40)]
    rec.modes += [(4.0 + 0.1 * k, Mode.emergency_stop, dropout) for k in range(10)]
    rec.modes += [(6.0 + 0.1 * k, Mode.degradation, velocity) for k in range(40)]
    # a new episode: the monitor arms anew, with the localizer's sensors not yet up
    rec.modes += [(10.0, Mode.emergency_stop, ("waiting for sensors", "dropout: imu (x)"))]
    out = analyse(rec, 0.0, 10.0)
    assert out["normal_frac"] == pytest.approx(0.4, abs=1e-6)
    assert out["estop_frac"] == pytest.approx(0.14, abs=1e-6)  # 0.9 s + 0.5 s held
    assert out["degradation_frac"] == pytest.approx(0.4, abs=1e-6)
    assert out["nomode_frac"] == pytest.approx(0.06, abs=1e-6)
    assert out["estops_dropout"] == 1
    assert out["estops_dropout"] == 1  # the arming E-stop at 10 s is not a dropout's
    assert set(out["reasons_s"]) == {
        "estop: dropout: imu",
        "degradation: velocity: e_kw",
        "estop: waiting for sensors",
    }


def test_the_monitor_re_arming_after_a_new_episode_is_counted_apart() -> None:
    """0–6 s Normal, 6–8 s the start-up E-stop of a new episode, 8–10 s Normal, then a
    dropout E-stop: Normal is 0.7 of the wall time and 0.875 of the armed time."""
    rec = FleetRecord()
    arming = ("waiting for sensors", "dropout: imu (never seen)")
    rec.modes += [(0.1 * k, Mode.normal, ()) for k in range(60)]
    rec.modes += [(6.0 + 0.1 * k, Mode.emergency_stop, arming) for k in range(20)]
    rec.modes += [(8.0 + 0.1 * k, Mode.normal, ()) for k in range(10)]
    rec.modes += [(9.0 + 0.1 * k, Mode.emergency_stop, ("dropout: imu (silent 0.07 s)",))
                  for k in range(10)]  # fmt: skip
    out = analyse(rec, 0.0, 10.0)
    assert out["normal_frac"] == pytest.approx(0.7, abs=1e-6)
    assert out["arming_frac"] == pytest.approx(0.2, abs=1e-6)
    assert out["normal_frac_armed"] == pytest.approx(0.7 / 0.8, abs=1e-6)
    assert out["estops_dropout"] == 1  # the one at 9 s; the arming one is not


def test_a_slowed_clock_spaces_the_heartbeat_without_counting_as_no_mode() -> None:
    rec = FleetRecord()
    # the clock at 0.1: 1 simulated second per 10 wall seconds; the monitor's 10 Hz
    # heartbeat (simulated) arrives once a wall second, then falls silent for 1 s simulated
    rec.clock = [(0.2 * k, 0.02 * k) for k in range(151)]  # 0–30 s wall
    rec.modes += [(float(k), Mode.normal, ()) for k in range(20)]  # 0–19 s
    rec.modes += [(29.0, Mode.normal, ())]  # silent 19–29 s: 1 s simulated
    out = analyse(rec, 0.0, 30.0)
    # 19 wall seconds of heartbeats, then 5 s held (SILENT_S = 0.5 s simulated) of the
    # 10 s silence, and the last second
    assert out["normal_frac"] == pytest.approx(25.0 / 30.0, abs=1e-3)
    assert out["nomode_frac"] == pytest.approx(5.0 / 30.0, abs=1e-3)
    # a clock that stops: the silence is "no mode" after SILENT_WALL_S whatever it did
    rec.clock = [(0.0, 0.0), (30.0, 0.0)]
    out = analyse(rec, 0.0, 30.0)
    assert out["nomode_frac"] == pytest.approx(5.0 / 30.0, abs=1e-3)


def test_missed_cycles_count_gaps_over_one_and_a_half_periods_within_an_episode() -> None:
    rec = FleetRecord()
    stamps = [0.02 * k for k in range(100)]
    stamps.remove(0.02 * 50)  # one 40 ms gap: a miss
    stamps += [0.02 * k for k in range(20)]  # a new episode: the clock went back, no miss
    rec.stamps["control/command"] = [(0.01 * i, s) for i, s in enumerate(stamps)]
    rec.stamps["plan/trajectory"] = [(0.1 * k, 0.1 * k) for k in range(10)]
    rec.clock = [(0.01 * k, 0.005 * k) for k in range(120)]  # half real time
    rec.episodes = {1: (0.5, EpisodeStatus.success, ""), 2: (0.9, EpisodeStatus.collision, "")}
    out = analyse(rec, 0.0, 1.2)
    assert out["control_missed"] == 1 and out["plan_missed"] == 0
    assert out["rtf"] == pytest.approx(0.5, abs=0.01)
    assert out["episodes"] == 2 and out["success_rate"] == 0.5


def test_reasons_lose_their_numbers_and_processes_are_named_by_service() -> None:
    assert _reason_kind("hold: degradation for 1.0 s more") == "hold: degradation"
    assert _reason_kind("residual: gnss_pos critical, |r| 2.3 m") == "residual: gnss_pos critical"
    assert service_of("/x/python -m services run localizer --foo") == "localizer"
    assert service_of("/x/python -m services up --router-port 1") == "launcher"
    assert service_of("/usr/lib/chromium/chromium --type=renderer") == "browser"
    assert service_of("bash") is None


@pytest.mark.fleet
@pytest.mark.slow
@pytest.mark.timeout(420)
@pytest.mark.skipif(shutil.which("taskset") is None, reason="needs taskset (util-linux)")
def test_the_whole_fleet_pinned_to_one_core_races_in_normal_at_the_rate_it_can_hold() -> None:
    """DESIGN §5 "Time": on a machine too small for the fleet, ``--rate auto`` slows the
    simulated clock so every deadline still holds: the car races, mostly in Normal.

    Normal is counted over the time the monitor is armed: each new episode of the scenario
    loop places the car anew and the monitor re-arms ("waiting for sensors"); on a slowed
    clock that took 7.2 s of a 60 s window in one CI run. That share is bounded on its own,
    so a monitor that never arms fails."""
    run = measure_fleet(seconds=60.0, warmup_s=45.0, prefix=("taskset", "-c", "0"), progress=False)
    r = run.result
    where = f"(fleet log {run.log})"
    why = f"{r['normal_frac_armed']:.2f} Normal while armed, {r['reasons_s']} {where}"
    assert r["normal_frac_armed"] >= 0.9, why
    assert r["arming_frac"] <= 0.25, f"re-arming {r['arming_frac']:.2f} of the time {where}"
    assert 0.05 < r["rtf"] <= 1.05, where
    assert r["mean_speed_mps"] > 5.0, where  # it races, however slowly the clock runs
    assert r["control_messages"] > 100, where
