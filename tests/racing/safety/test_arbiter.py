"""Mode_final with hysteresis: escalate at once, relax slowly, latch a stop at speed."""

from __future__ import annotations

from dataclasses import dataclass

from racing.safety import Arbitration, ModeArbiter
from schemas import Mode

E, D, N = Mode.emergency_stop, Mode.degradation, Mode.normal
DT = 2.0**-6  # [s] timer period (≈ 64 Hz, a binary fraction so hold times are exact)


@dataclass
class Feed:
    """Calls the arbiter once per tick of DT from tick 0 on."""

    arb: ModeArbiter
    k: int = -1

    def run(
        self,
        ticks: int,
        automatic: Mode,
        operator: Mode | None = None,
        speed: float | None = 0.0,
    ) -> list[Arbitration]:
        out = []
        for _ in range(ticks):
            self.k += 1
            out.append(self.arb.update(self.k * DT, automatic, operator, speed))
        return out


def armed(**kw: object) -> Feed:
    """An arbiter past start-up, in Normal at tick 0, relax_hold_s = 1 s = 64 ticks."""
    settings: dict[str, object] = {"relax_hold_s": 1.0, "arm_hold_s": 0.0}
    settings.update(kw)
    feed = Feed(ModeArbiter(**settings))  # type: ignore[arg-type]
    assert feed.run(1, N)[0].mode == N
    return feed


def test_start_up_is_an_emergency_stop_until_the_checks_pass_for_arm_hold() -> None:
    feed = Feed(ModeArbiter(relax_hold_s=1.0, arm_hold_s=0.25))
    first = feed.run(1, E, speed=50.0)[0]
    assert (first.mode, first.armed, first.source, first.since) == (E, False, "automatic", 0.0)
    out = feed.run(40, N, speed=50.0)  # clear from tick 1 on, the car rolling
    modes = [a.mode for a in out]
    assert modes[:16] == [E] * 16  # clear for less than 0.25 s
    assert modes[16:] == [N] * 24  # armed: no standstill latch, straight to the target
    assert out[16].armed and out[16].since == 17 * DT
    assert out[-1].source == "none" and out[-1].hold is None


def test_start_up_arms_into_degradation_directly() -> None:
    feed = Feed(ModeArbiter(relax_hold_s=1.0, arm_hold_s=0.0))
    assert feed.run(1, D, speed=30.0)[0].mode == D


def test_escalation_is_immediate_for_either_source() -> None:
    feed = armed()
    assert feed.run(1, D, speed=40.0)[0].mode == D
    a = feed.run(1, D, E, speed=40.0)[0]
    assert (a.mode, a.source, a.since) == (E, "operator", 2 * DT)


def test_relaxation_waits_relax_hold_and_goes_one_level_at_a_time() -> None:
    feed = armed()
    feed.run(1, E)
    out = feed.run(192, N, speed=0.0)
    modes = [a.mode for a in out]
    # clear from out[0]: 64 ticks in Emergency stop, 64 in Degradation, then Normal
    assert modes[:64] == [E] * 64
    assert modes[64:128] == [D] * 64
    assert modes[128:] == [N] * 64
    assert out[0].hold == "hold: emergency_stop for 1.0 s more"
    assert out[64].source == "automatic"  # held by hysteresis: who demanded it last
    assert out[64].since == 66 * DT  # the stop began at tick 1, clear from tick 2
    assert out[128].hold is None and out[128].source == "none"


def test_an_emergency_stop_at_speed_waits_for_standstill() -> None:
    feed = armed()
    feed.run(1, E, speed=60.0)
    out = feed.run(320, N, speed=60.0)  # 5 s with the checks clear, still braking
    assert {a.mode for a in out} == {E}
    assert out[-1].hold == "hold: emergency_stop until standstill (speed 60.0 m/s)"
    unknown = feed.run(64, N, speed=None)
    assert {a.mode for a in unknown} == {E}  # speed unknown: not known to be stopped
    assert feed.run(1, N, speed=0.2)[0].mode == D  # hold long passed: relax at standstill


def test_without_the_latch_a_stop_relaxes_at_speed() -> None:
    feed = armed(estop_latch=False)
    feed.run(1, E, speed=60.0)
    assert [a.mode for a in feed.run(65, N, speed=60.0)][-2:] == [E, D]


def test_a_signal_toggling_around_a_threshold_does_not_flap() -> None:
    """The automatic result flips every 6 ticks (~0.1 s); the mode escalates once, stays."""
    feed = armed()
    out: list[Mode] = []
    for k in range(300):
        out.extend(a.mode for a in feed.run(1, D if (k // 6) % 2 == 0 else N, speed=40.0))
    assert set(out) == {D}


def test_operator_request_holds_the_mode_after_the_checks_clear() -> None:
    feed = armed()
    feed.run(5, D, operator=D)
    out = feed.run(200, N, operator=D)
    assert {a.mode for a in out} == {D}
    assert out[-1].source == "operator"
    cleared = [a.mode for a in feed.run(65, N, operator=None)]
    assert cleared[-2:] == [D, N]  # cleared: back to Normal after relax_hold_s


def test_a_normal_request_does_not_override_the_checks() -> None:
    feed = armed()
    out = feed.run(200, D, operator=N)
    assert {a.mode for a in out} == {D}
    assert out[-1].source == "automatic"


def test_source_is_both_when_both_demand_the_mode() -> None:
    assert armed().run(1, E, E)[0].source == "both"
