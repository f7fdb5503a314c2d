"""Flying laps (benchmarks/lap.py): the per-corner tire slips of Fig. 4b."""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmarks.lap import LapRecord, corner_slips, corner_table, run_laps
from racing.track import find_corners, load_track
from racing.vehicle import VehicleParams


def test_corner_slips_take_each_axles_largest_slip_inside_the_corner() -> None:
    track = load_track("yas_north")
    corners = find_corners(track)
    c = corners[0]
    rec = LapRecord()
    # inside T1: a front-left slip angle of 0.05 rad and a rear-right slip ratio of -0.08;
    # outside every corner (and before t_from) larger values that must not count
    for t, s, sx, al in (
        (1.0, c.s_apex, (0.0, 0.0, 0.0, -0.08), (0.05, 0.01, 0.02, 0.03)),
        (1.1, c.s_apex, (0.01, 0.02, 0.03, 0.04), (-0.02, 0.0, 0.0, 0.0)),
        (0.5, c.s_apex, (0.5, 0.5, 0.5, 0.5), (0.5, 0.5, 0.5, 0.5)),  # before t_from
        (1.2, 0.5 * (c.s_end + corners[1].s_start), (0.9,) * 4, (0.9,) * 4),  # a straight
    ):
        rec.t.append(t)
        rec.s.append(s)
        rec.slip_ratio.append(sx)
        rec.slip_angle.append(al)
    out = corner_slips(rec, track, t_from=0.9)
    assert [x.name for x in out] == ["T1"]  # the other corners have no samples
    t1 = out[0]
    assert t1.s_x == pytest.approx((0.02, 0.08))
    assert t1.alpha_deg == pytest.approx((math.degrees(0.05), math.degrees(0.03)))
    p = VehicleParams()
    assert t1.alpha_use[0] == pytest.approx(0.05 / p.alpha_peak)
    assert t1.s_x_use[1] == pytest.approx(0.08 / p.s_x_peak)
    assert "T1" in corner_table(out)


def test_a_flying_lap_records_the_slips_of_every_corner() -> None:
    rec, laps, sim, _ = run_laps("cilqr", 1, max_s=140.0)
    assert len(laps) >= 2 and len(rec.slip_angle) == len(rec.t)
    out = corner_slips(rec, sim.track, sim.sim.t0 + laps[0])
    assert [c.name for c in out] == [f"T{i}" for i in range(1, 9)]  # Yas North: T1-T8
    for c in out:
        assert 0.0 < c.alpha_deg[1] < 15.0 and np.all(np.isfinite(c.s_x))
