"""Emergency stop: brakes at the envelope's limit and holds the heading."""

from __future__ import annotations

import math

import pytest

from racing.control.emergency import EmergencyStop

from .envelopes import linear_envelope


def test_brakes_at_the_limit_straight_ahead() -> None:
    e = EmergencyStop()
    a_x, delta = e.command(psi=0.3, vx=40.0, r=0.0, a_y=0.0, envelope=linear_envelope())
    assert a_x == pytest.approx(-0.9 * 25.0)  # margin × a_x,dec(40) with no lateral use
    assert delta == pytest.approx(0.0)


def test_less_braking_while_turning_and_heading_is_held() -> None:
    env = linear_envelope()
    e = EmergencyStop()
    e.command(psi=0.0, vx=40.0, r=0.0, a_y=0.0, envelope=env)  # the stop begins at ψ = 0
    a_x, delta = e.command(psi=0.1, vx=40.0, r=0.0, a_y=15.0, envelope=env)
    lim = env.limits(40.0)
    expect = 0.9 * float(lim.a_x_dec) * (1 - (15.0 / float(lim.a_y)) ** 2) ** 0.5
    assert a_x == pytest.approx(-expect)
    assert delta < 0.0  # turned left of the held heading: steer right


def test_follows_a_path_heading_when_given() -> None:
    e = EmergencyStop()
    _, delta = e.command(
        psi=0.0, vx=30.0, r=0.3, a_y=9.0, envelope=linear_envelope(), psi_path=0.0, kappa_path=0.01
    )
    assert delta == pytest.approx(math.atan(0.03) - 0.12 * (0.3 - 0.3), abs=1e-9)


def test_standstill_holds_the_brake() -> None:
    assert EmergencyStop().command(psi=0, vx=0.1, r=0, a_y=0, envelope=linear_envelope()) == (
        -3.0,
        0.0,
    )
