"""The envelope E_t = ρ_a ρ_e ⊙ E0 (S4.3) and its utilisation η_env (S3.2)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from racing.vehicle.envelope import Envelope, EnvelopeGrid
from schemas import Envelope as EnvelopeMsg
from schemas import decode, encode


def grid() -> EnvelopeGrid:
    return EnvelopeGrid(
        speeds=np.array([0.0, 40.0, 80.0]),
        a_x_max_acc=np.array([10.0, 8.0, 2.0]),
        a_x_max_dec=np.array([15.0, 22.0, 30.0]),
        a_y_max=np.array([14.0, 20.0, 28.0]),
        c=np.array([2.0, 1.8, 1.6]),
    )


def test_limits_interpolate_and_scale() -> None:
    env = Envelope(grid(), rho_a=0.9, rho_e=(1.0, 1.1, 1.2))
    lim = env.limits(20.0)
    assert float(lim.a_x_acc) == pytest.approx(0.9 * 1.1 * 9.0)
    assert float(lim.a_x_dec) == pytest.approx(0.9 * 1.0 * 18.5)
    assert float(lim.a_y) == pytest.approx(0.9 * 1.2 * 17.0)
    assert float(lim.c) == pytest.approx(1.9)
    assert float(env.limits(200.0).a_y) == pytest.approx(0.9 * 1.2 * 28.0)  # clamped
    degraded = env.scaled(mode_scale=0.5)
    assert float(degraded.limits(20.0).a_y) == pytest.approx(0.5 * float(lim.a_y))


def test_eta_is_one_on_the_boundary() -> None:
    env = Envelope(grid())
    assert float(env.eta(0.0, 20.0, 40.0)) == pytest.approx(1.0)
    assert float(env.eta(8.0, 0.0, 40.0)) == pytest.approx(1.0)
    assert float(env.eta(-22.0, 0.0, 40.0)) == pytest.approx(1.0)
    assert float(env.eta(0.0, 0.0, 40.0)) == 0.0
    # eq. supp_eta_env_explicit at a combined point
    assert float(env.eta(-11.0, 10.0, 40.0)) == pytest.approx(0.5**1.8 + 0.5**1.8)


@given(st.floats(-40, 15), st.floats(0, 80))
@settings(max_examples=200, deadline=None)
def test_available_accelerations_lie_on_the_boundary(a_x: float, v: float) -> None:
    env = Envelope(grid(), rho_a=0.95)
    lim = env.limits(v)
    a_y = float(env.a_y_available(a_x, v))
    inside = -float(lim.a_x_dec) < a_x < float(lim.a_x_acc)
    if inside:
        assert float(env.eta(a_x, a_y, v)) == pytest.approx(1.0, abs=1e-9)
    else:
        assert a_y == 0.0  # no lateral acceleration is left beyond the longitudinal limit
    for braking, sign in ((True, -1.0), (False, 1.0)):
        a = float(env.a_x_available(a_y, v, braking=braking))
        assert float(env.eta(sign * a, a_y, v)) == pytest.approx(1.0, abs=1e-6) or a == 0.0


def test_message_round_trip() -> None:
    env = Envelope(grid(), rho_a=0.8, rho_e=(1.05, 1.0, 1.1), mode_scale=0.7, mu=0.85)
    msg = decode(encode(env.to_message()), EnvelopeMsg)
    back = Envelope.from_message(msg)
    assert back.rho_a == 0.8 and back.rho_e == (1.05, 1.0, 1.1) and back.mode_scale == 0.7
    assert np.array_equal(back.E0.a_y_max, env.E0.a_y_max)
    assert float(back.limits(33.0).a_x_dec) == pytest.approx(float(env.limits(33.0).a_x_dec))


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"speeds": np.array([0.0, 0.0, 1.0])}, "increase"),
        ({"a_y_max": np.array([1.0, -1.0, 1.0])}, "positive"),
        ({"c": np.array([0.5, 1.0, 1.0])}, "exponent"),
        ({"a_x_max_acc": np.array([1.0, 2.0])}, "shape"),
    ],
)
def test_invalid_grids_are_refused(change: dict, message: str) -> None:  # type: ignore[type-arg]
    g = grid()
    kw = {k: getattr(g, k) for k in ("speeds", "a_x_max_acc", "a_x_max_dec", "a_y_max", "c")}
    kw.update(change)
    with pytest.raises(ValueError, match=message):
        EnvelopeGrid(**kw)
    with pytest.raises(ValueError, match="rho_a"):
        Envelope(grid(), rho_a=0.0)
