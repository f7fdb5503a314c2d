"""The scenario generator: reproducible from a seed and within the protocol's ranges (S8.3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from racing.sim.opponents import BEHAVIOURS
from racing.sim.scenario import ScenarioSettings, generate_scenario, practice
from racing.track import load_track


@pytest.fixture(scope="module")
def track():  # type: ignore[no-untyped-def]
    return load_track("yas_north")


def test_same_seed_same_scenario(track) -> None:  # type: ignore[no-untyped-def]
    assert generate_scenario(11, track) == generate_scenario(11, track)
    assert generate_scenario(11, track) != generate_scenario(12, track)


def test_scenarios_stay_within_the_protocol(track) -> None:  # type: ignore[no-untyped-def]
    st = ScenarioSettings()
    counts, behaviours, offsets = [], set(), []
    for seed in range(60):
        sc = generate_scenario(seed, track)
        counts.append(len(sc.opponents))
        assert sc.horizon_s == 20.0
        assert st.mu_range[0] <= sc.mu <= st.mu_range[1]
        assert st.tire_temp_range[0] <= sc.tire_temp_c <= st.tire_temp_range[1]
        cars = [(0.0, sc.l0)] + [(o.ds, o.l) for o in sc.opponents]
        for o in sc.opponents:
            assert -50.0 <= o.ds <= 80.0
            smp = track.interp(sc.s0 + o.ds)
            assert -float(smp.w_right) < o.l < float(smp.w_left), "opponent starts off track"
            assert o.v > 0 and 0.8 < o.pace < 1.0
            behaviours.add(o.behaviour)
            offsets.append(o.l)
        for i, (d1, l1) in enumerate(cars):
            for d2, l2 in cars[i + 1 :]:
                assert abs(d1 - d2) >= st.min_gap_s or abs(l1 - l2) >= st.min_gap_l
    assert set(counts) == {2, 3, 4}
    assert behaviours == set(BEHAVIOURS)
    assert 1.5 < float(np.std(offsets)) < 3.0  # N(0, 2.5²), clipped to the track


def test_practice_has_no_opponents_and_no_horizon(track) -> None:  # type: ignore[no-untyped-def]
    p = practice(track)
    assert p.kind == "practice" and p.opponents == () and math.isinf(p.horizon_s)


def test_fixed_opponent_count(track) -> None:  # type: ignore[no-untyped-def]
    assert len(generate_scenario(3, track, n_opponents=4).opponents) == 4
    with pytest.raises(ValueError):
        generate_scenario(3, track, n_opponents=-1)
