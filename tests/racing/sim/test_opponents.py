"""The rule opponents' behaviours (S8.3) on constructed observations."""

from __future__ import annotations

import pytest

from racing.sim.opponents import OpponentObservation, OpponentSettings, RuleOpponentPolicy


def _obs(ds: float, ego_l: float, l: float = 0.0, behaviour: str = "defend") -> OpponentObservation:  # noqa: E741
    """One opponent at s = 100 m, lateral ``l``, 40 m/s; the ego ``ds`` behind it."""
    return OpponentObservation(
        s=(100.0,),
        l=(l,),
        v=(40.0,),
        ego_s=100.0 - ds,
        ego_l=ego_l,
        ego_v=45.0,
        line_l=(0.0,),
        v_line=(40.0,),
        behaviour=(behaviour,),
        w_left=(7.0,),
        w_right=(7.0,),
        length=5.0,
    )


def test_a_defender_covers_the_side_of_a_car_behind() -> None:
    st = OpponentSettings()
    pol = RuleOpponentPolicy(st)
    l_ref, _ = pol(_obs(ds=20.0, ego_l=3.0))
    assert l_ref[0] == pytest.approx(3.0 - 0.6 * st.width)  # moves over, short of its lane
    l_ref, _ = pol(_obs(ds=20.0, ego_l=-3.0))
    assert l_ref[0] == pytest.approx(-3.0 + 0.6 * st.width)


def test_a_defender_does_not_move_on_a_car_alongside() -> None:
    """Once the ego's nose is past the defender's tail, moving across would hit it (the
    FIA rule: no move on a car alongside): the defender holds its lateral place."""
    st = OpponentSettings()
    pol = RuleOpponentPolicy(st)
    for ds in (0.5, 3.0, st.length + st.alongside_m - 0.1):
        l_ref, v_ref = pol(_obs(ds=ds, ego_l=2.2, l=-0.3))
        assert l_ref[0] == pytest.approx(-0.3)
        assert v_ref[0] == pytest.approx(40.0)
    # farther back it covers again
    l_ref, _ = pol(_obs(ds=st.length + st.alongside_m + 0.1, ego_l=2.2, l=-0.3))
    assert l_ref[0] == pytest.approx(2.2 - 0.6 * st.width)
