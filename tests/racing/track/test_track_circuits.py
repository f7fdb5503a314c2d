"""The four shipped circuits (DESIGN §9, S10.4) and the corner rule behind their counts."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from racing.track import (
    CornerSettings,
    Track,
    centerline_crossings,
    find_corners,
    find_straights,
    load_track,
    read_track_csv,
    surface_conflicts,
    track_path,
    track_stats,
)
from racing.track.authoring import CIRCUITS, main

# name: (length [m], corners, turning number) from S10.4; the turning number is ours
TARGETS = {
    "yas_north": (3002.0, 8, 1),
    "yas_gp": (5284.0, 16, 1),
    "autonodrome": (6117.0, 16, -1),
    "suzuka": (5809.0, 18, 0),
}


@pytest.mark.parametrize("name", sorted(TARGETS))
def test_length_corners_and_direction(name: str) -> None:
    length, corners, turning = TARGETS[name]
    tr = load_track(name)
    st = track_stats(tr)
    assert abs(st.length - length) <= 0.005 * length
    assert st.corners == corners
    assert int(tr.meta["corners"]) == corners
    assert st.turning_number == turning


@pytest.mark.parametrize("name", sorted(TARGETS))
def test_widths_are_realistic(name: str) -> None:
    tr = load_track(name)
    width = tr.w_left + tr.w_right
    assert np.all(width >= 12.0) and np.all(width <= 16.0)
    assert np.all(tr.w_left > 0.0) and np.all(tr.w_right > 0.0)
    assert np.max(np.abs(np.diff(width))) < 0.1  # [m per m]: widths blend, no steps


@pytest.mark.parametrize("name", sorted(TARGETS))
def test_curvature_is_continuous(name: str) -> None:
    tr = load_track(name)
    s = np.linspace(0.0, tr.L, 20 * tr.N, endpoint=False)  # 5 cm apart
    k = tr.interp(s).kappa
    dk = np.abs(np.diff(np.r_[k, k[0]]))
    # the steepest clothoid changes kappa by < 0.003 1/m per metre; a step would be 1/R ≥ 0.02
    assert np.max(dk) / (s[1] - s[0]) < 0.005
    assert np.max(np.abs(k)) < 1.0 / 15.0


@pytest.mark.parametrize("name", sorted(TARGETS))
def test_no_overlap_except_suzukas_crossover(name: str) -> None:
    tr = load_track(name)
    crossings = centerline_crossings(tr)
    conflicts = surface_conflicts(tr, gap_m=3.0)  # parts are also ≥ 3 m apart
    if name != "suzuka":
        assert crossings.shape == (0, 2)
        assert conflicts.shape == (0, 2)
        return
    assert crossings.shape == (1, 2)
    X = crossings[0]
    assert conflicts.shape[0] > 0
    assert np.max(np.hypot(*(conflicts - X).T)) < 25.0  # only around the bridge
    # the two passes are straight there and cross at a wide angle
    near = np.flatnonzero(np.hypot(tr.x - X[0], tr.y - X[1]) < 1.5)
    i, j = near[0], near[-1]
    assert tr.delta_s(tr.s[j], tr.s[i]) > 500.0
    angle = abs(math.remainder(float(tr.psi[j] - tr.psi[i]), 2.0 * math.pi))
    assert math.radians(45.0) < angle < math.radians(135.0)
    assert abs(tr.kappa[i]) < 1e-3 and abs(tr.kappa[j]) < 1e-3


def test_yas_north_is_a_training_circuit() -> None:
    tr = load_track("yas_north")
    straights = [s.length for s in find_straights(tr)]
    assert max(straights) >= 800.0  # room for ~70 m/s (paper: 71.2 m/s)
    radii = [c.radius_min for c in find_corners(tr)]
    assert any(25.0 <= r <= 40.0 for r in radii)  # slow corners
    assert any(r >= 100.0 for r in radii)  # fast ones


def test_shipped_files_match_the_authoring_script(tmp_path: Path) -> None:
    main(["--only", "yas_north", "--out", str(tmp_path), "--plot", str(tmp_path / "t.png")])
    fresh = read_track_csv(tmp_path / "yas_north.csv")
    shipped = read_track_csv(track_path("yas_north"))
    assert fresh.N == shipped.N
    assert np.max(np.hypot(fresh.x - shipped.x, fresh.y - shipped.y)) < 1e-3
    assert np.allclose(fresh.w_left, shipped.w_left, atol=1e-3)
    assert dict(fresh.meta) == dict(shipped.meta)
    assert (tmp_path / "t.png").stat().st_size > 10_000
    assert {c.name for c in CIRCUITS} == set(TARGETS)


# ----------------------------------------------------------------------------- the corner rule
def stadium(start_frac: float = 0.0, *, radius: float = 60.0, straight: float = 300.0) -> Track:
    """Two straights joined by two half circles, anticlockwise, 1 m points."""
    half = math.pi * radius
    L = 2.0 * (straight + half)
    s = (np.arange(0.0, L, 1.0) + start_frac * L) % L
    x = np.empty_like(s)
    y = np.empty_like(s)
    for k, v in enumerate(s):
        if v < straight:
            x[k], y[k] = v, -radius
        elif v < straight + half:
            a = (v - straight) / radius - math.pi / 2
            x[k], y[k] = straight + radius * math.cos(a), radius * math.sin(a)
        elif v < 2 * straight + half:
            x[k], y[k] = straight - (v - straight - half), radius
        else:
            a = (v - 2 * straight - half) / radius + math.pi / 2
            x[k], y[k] = radius * math.cos(a), radius * math.sin(a)
    w = np.full(s.size, 6.0)
    return Track(x, y, w, w, name="stadium")


@pytest.mark.parametrize("start_frac", [0.0, 0.3, 0.95])
def test_corner_rule_on_a_stadium(start_frac: float) -> None:
    tr = stadium(start_frac)
    corners = find_corners(tr)
    assert len(corners) == 2  # also when the start line is inside a corner
    for c in corners:
        assert c.direction == "left"
        assert c.angle == pytest.approx(math.pi, abs=0.05)
        # the interpolating spline overshoots at the step in κ where arc meets straight
        assert c.radius_min == pytest.approx(60.0, rel=0.25)
    straights = find_straights(tr)
    assert [round(s.length / 10) for s in straights] == [30, 30]  # ≈ 300 m each


def test_corner_rule_thresholds() -> None:
    tr = stadium(radius=450.0, straight=100.0)  # R above 400 m: no corners at all
    assert find_corners(tr) == ()
    assert find_straights(tr)[0].length == pytest.approx(tr.L)
    assert len(find_corners(tr, CornerSettings(kappa_min=1.0 / 500.0))) == 2
    circle = stadium(radius=60.0, straight=0.5)
    assert len(find_corners(circle)) == 1  # one unbroken 360° corner
    assert len(find_corners(stadium(), CornerSettings(min_angle_deg=200.0))) == 0
