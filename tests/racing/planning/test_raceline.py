"""The minimum-curvature racing line and its speed profile (racing/planning/raceline.py).

Known answers (a ring: the line runs along the outer edge; the speed is the lateral
limit), properties on all twelve circuits (inside the edges with the car's half width, less
curvature than the centerline, inside the envelope at every point, periodic), a sanity
comparison with TUM's own lines, the cache across processes, and the errors.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

import racing.planning.raceline as rl
from racing.planning import (
    LineGeometry,
    RacelineError,
    RacelineSettings,
    RacingLine,
    clear_memory_cache,
    line_from_offsets,
    min_curvature_offsets,
    raceline_cache_dir,
    racing_line,
    speed_profile,
)
from racing.track import Track, load_track
from racing.track.io import TUM_DIR
from racing.vehicle import Envelope, EnvelopeGrid

REPO = Path(__file__).resolve().parents[3]
SHARED_TRACKS = TUM_DIR  # the shipped TUM racetrack-database circuits
TUM = ("Catalunya", "Monza", "Silverstone", "Spa", "Spielberg", "Suzuka", "YasMarina", "Zandvoort")
SHIPPED = ("yas_north", "yas_gp", "autonodrome", "suzuka")
CIRCUITS = SHIPPED + TUM

# An A2RL-like E0: ~10 m/s² traction at low speed falling to ~1 at 70 m/s (power), braking
# up to ~29 m/s² and lateral 17 → 28 m/s² with downforce.
A2RL = {
    "speeds": [10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0],
    "a_x_max_acc": [10.0, 9.5, 8.5, 7.0, 5.0, 3.0, 1.0],
    "a_x_max_dec": [16.0, 18.0, 20.5, 23.0, 25.5, 27.5, 29.0],
    "a_y_max": [17.0, 18.0, 19.5, 21.5, 23.5, 26.0, 28.0],
    "c": [1.6, 1.7, 1.8, 1.8, 1.9, 2.0, 2.0],
}
ENV = Envelope(EnvelopeGrid(**{k: np.array(v) for k, v in A2RL.items()}))  # type: ignore[arg-type]
HALF = 0.5 * RacelineSettings().w_car


def flat_envelope(a_acc: float, a_dec: float, a_y: float, c: float = 2.0) -> Envelope:
    """Limits that do not change with speed."""
    one = np.ones(2)
    return Envelope(
        EnvelopeGrid(
            speeds=np.array([0.0, 100.0]),
            a_x_max_acc=a_acc * one,
            a_x_max_dec=a_dec * one,
            a_y_max=a_y * one,
            c=c * one,
        )
    )


def ring(radius: float, w_left: float, w_right: float, *, clockwise: bool = False) -> Track:
    """A circular track of constant widths, about 1 m between points."""
    n = round(2 * math.pi * radius)
    th = 2 * math.pi * np.arange(n) / n
    if clockwise:
        th = -th
    return Track(
        radius * np.cos(th),
        radius * np.sin(th),
        np.full(n, w_left),
        np.full(n, w_right),
        name="ring",
    )


def stadium(radius: float = 15.0, straight: float = 200.0, w: float = 6.0) -> Track:
    """Two straights joined by two semicircles (a hairpin at each end), anticlockwise."""
    xs = np.arange(round(straight)) * (straight / round(straight))
    m = round(math.pi * radius)
    th = np.arange(m) * math.pi / m
    p = np.vstack(
        [
            np.column_stack([xs, np.full(xs.size, -radius)]),
            np.column_stack([straight + radius * np.sin(th), -radius * np.cos(th)]),
            np.column_stack([straight - xs, np.full(xs.size, radius)]),
            np.column_stack([-radius * np.sin(th), radius * np.cos(th)]),
        ]
    )
    n = p.shape[0]
    return Track(p[:, 0], p[:, 1], np.full(n, w), np.full(n, w), name="stadium")


def circuit(name: str) -> Track:
    if name in SHIPPED:
        return load_track(name)
    path = SHARED_TRACKS / f"{name}.csv"
    if not path.is_file():
        pytest.skip(f"real circuit data not found at {path.resolve()}")
    return load_track(path)


@functools.cache
def solved(name: str) -> tuple[Track, rl.MinCurvatureResult, RacingLine]:
    """Each circuit solved once per test session (no cache files)."""
    tr = circuit(name)
    mc = min_curvature_offsets(tr)
    cfg = RacelineSettings()
    return tr, mc, rl._assemble(tr, mc, speed_profile(mc.geometry, ENV.nominal, cfg), cfg)


@pytest.fixture(autouse=True)
def private_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """Every test gets its own cache directory and an empty memory cache."""
    monkeypatch.setenv("LIMITRACE_CACHE", str(tmp_path / "cache"))
    clear_memory_cache()
    yield tmp_path / "cache" / "racelines"
    clear_memory_cache()


# --------------------------------------------------------------------------- known answers
@pytest.mark.parametrize(
    ("w_left", "w_right", "clockwise", "expected"),
    [
        (7.0, 7.0, False, -(7.0 - HALF - 0.5)),  # left turn: the outer edge is on the right
        (3.0, 9.0, False, -(9.0 - HALF - 0.5)),
        (7.0, 7.0, True, 7.0 - HALF - 0.5),  # right turn: outer is left
    ],
)
def test_ring_line_runs_along_the_outer_edge(
    w_left: float, w_right: float, clockwise: bool, expected: float
) -> None:
    # ∫κ² ds of a circle of radius ρ is 2π/ρ: the largest radius available wins.
    R = 100.0
    tr = ring(R, w_left, w_right, clockwise=clockwise)
    mc = min_curvature_offsets(tr)
    assert mc.converged
    np.testing.assert_allclose(mc.alpha, expected, atol=1e-6)
    geo = mc.geometry
    rho = R - expected if not clockwise else R + expected
    np.testing.assert_allclose(geo.l, expected, atol=1e-3)
    np.testing.assert_allclose(np.abs(geo.kappa), 1.0 / rho, rtol=1e-4)
    assert np.all(np.sign(geo.kappa) == (-1.0 if clockwise else 1.0))
    assert geo.length == pytest.approx(2 * math.pi * rho, rel=1e-6)
    assert np.max(np.abs(np.diff(geo.s) - geo.ds)) < 1e-9
    assert mc.cost < mc.cost_center


def test_speed_on_a_ring_is_the_lateral_limit() -> None:
    tr = ring(100.0, 7.0, 7.0)
    env = flat_envelope(a_acc=5.0, a_dec=10.0, a_y=15.0)
    line = racing_line(tr, env, cache=False)
    rho = 100.0 + 7.0 - HALF - 0.5
    v = math.sqrt(15.0 * rho)  # v²/ρ = a_y,max
    # (the ring is a spline through points: its curvature wiggles by ~3e-5 relative)
    np.testing.assert_allclose(line.v, v, rtol=1e-4)
    np.testing.assert_allclose(line.a_x, 0.0, atol=1e-2)
    assert line.lap_time == pytest.approx(line.length / v, rel=1e-4)


def test_speed_cap() -> None:
    tr = ring(300.0, 7.0, 7.0)  # lateral limit sqrt(40 * 305) ≈ 110 m/s
    line = racing_line(tr, flat_envelope(5.0, 10.0, 40.0), RacelineSettings(v_max=42.0))
    np.testing.assert_allclose(line.v, 42.0)


def test_curvature_limit_binds_on_a_hairpin() -> None:
    # Reversing direction inside a strip of width D needs |κ| >= 2/D somewhere: here the
    # outer edges of the two straights are D = 2 (15 + 6 - HALF - 0.5) = 39.1 m apart.
    tr = stadium()
    free = min_curvature_offsets(tr)
    k_free = float(np.max(np.abs(free.kappa)))
    k_floor = 2.0 / 39.1
    assert k_floor < k_free
    k_lim = 0.5 * (k_floor + k_free)
    limited = min_curvature_offsets(tr, RacelineSettings(kappa_max=k_lim))
    assert limited.converged
    assert np.max(np.abs(limited.kappa)) <= k_lim * (1 + 1e-3)
    assert np.max(np.abs(limited.geometry.kappa)) <= k_lim * 1.1  # the spline between points
    assert limited.cost > free.cost  # the limit costs curvature elsewhere
    with pytest.raises(RacelineError, match="kappa_max"):
        min_curvature_offsets(tr, RacelineSettings(kappa_max=0.9 * k_floor))


def test_deterministic() -> None:
    tr = load_track("yas_north")
    a, b = min_curvature_offsets(tr), min_curvature_offsets(tr)
    np.testing.assert_array_equal(a.alpha, b.alpha)
    np.testing.assert_array_equal(a.geometry.x, b.geometry.x)


# --------------------------------------------------------------------------- all circuits
@pytest.mark.parametrize("name", CIRCUITS)
def test_line_stays_inside_the_track(name: str) -> None:
    tr, mc, line = solved(name)
    # on the optimisation grid: the bounds, margin included, exactly
    assert np.all(mc.alpha >= mc.alpha_min - 1e-9)
    assert np.all(mc.alpha <= mc.alpha_max + 1e-9)
    # the resampled line (a spline between the grid points) keeps the car's half width
    q = tr.interp(line.s_center)
    assert np.all(line.l <= q.w_left - HALF)
    assert np.all(line.l >= -q.w_right + HALF)
    # and its Frenet coordinates are those of its points
    pose = tr.to_cartesian(line.s_center, line.l)
    assert np.max(np.hypot(pose.x - line.x, pose.y - line.y)) < 0.01


@pytest.mark.parametrize("name", CIRCUITS)
def test_less_curvature_than_the_centerline(name: str) -> None:
    tr, mc, line = solved(name)
    assert mc.cost < 0.9 * mc.cost_center
    # independent of the QP's discretisation: ∫κ² ds of both splines
    assert np.sum(line.kappa**2) * line.ds < np.sum(tr.kappa**2) * tr.ds
    assert np.max(np.abs(line.kappa)) <= RacelineSettings().kappa_max


@pytest.mark.parametrize("name", CIRCUITS)
def test_speed_profile_respects_the_envelope(name: str) -> None:
    _, _, line = solved(name)
    cfg = line.settings
    assert np.all(line.v > 0.0)
    assert np.all(line.v <= cfg.v_max + 1e-9)
    eta = ENV.eta(line.a_x, line.a_y, line.v)
    assert np.max(eta) <= 1.0 + 1e-6
    # a_x is the constant acceleration to the next point, across the start line too
    v_next = np.roll(line.v, -1)
    np.testing.assert_allclose(line.a_x, (v_next**2 - line.v**2) / (2 * line.ds), atol=1e-9)
    dt = 2 * line.ds / (line.v + v_next)
    assert line.lap_time == pytest.approx(float(np.sum(dt)), rel=1e-12)


@pytest.mark.parametrize("name", SHIPPED)
def test_speed_profile_is_at_a_limit_everywhere(name: str) -> None:
    # minimum time: every segment is at the envelope's edge (full traction, full braking or
    # cornering at the limit) or ends at the next point's cap, except the one segment where
    # full traction switches to full braking (the switch falls between two points)
    _, mc, _ = solved(name)
    cfg = RacelineSettings()
    prof = speed_profile(mc.geometry, ENV, cfg)
    eta = ENV.eta(prof.a_x, prof.a_y, prof.v)
    cap_next = np.roll(np.minimum(prof.v_lateral, cfg.v_max), -1)
    at_limit = (eta >= 1.0 - 1e-6) | (np.roll(prof.v, -1) >= cap_next - 1e-9)
    i = np.flatnonzero(~at_limit)
    n = at_limit.size
    before, after = (i - 1) % n, (i + 1) % n
    switch = at_limit[before] & at_limit[after] & (prof.a_x[before] >= 0) & (prof.a_x[after] < 0)
    assert np.all(switch), i[~switch][:10]
    assert i.size < 0.02 * n


@pytest.mark.parametrize("name", ["yas_north", "suzuka"])
def test_speed_profile_is_periodic(name: str) -> None:
    # the closed-lap iteration does not depend on where the line starts
    _, mc, line = solved(name)
    geo = mc.geometry
    k = geo.N // 3
    rolled = dataclasses.replace(
        geo,
        **{f: np.roll(getattr(geo, f), -k) for f in ("x", "y", "psi", "kappa", "l", "s_center")},
    )
    a = speed_profile(geo, ENV)
    b = speed_profile(rolled, ENV)
    np.testing.assert_allclose(np.roll(a.v, -k), b.v, rtol=1e-9)
    assert a.lap_time == pytest.approx(b.lap_time, rel=1e-9)
    assert line.at(0.0).v == pytest.approx(float(line.at(line.length).v))
    assert line.at(0.0).v == pytest.approx(float(line.v[0]))


@pytest.mark.parametrize("name", TUM)
def test_close_to_tum_racelines(name: str) -> None:
    tr, _, line = solved(name)
    path = SHARED_TRACKS / "racelines" / f"{name}.csv"
    if not path.is_file():
        pytest.skip(f"TUM raceline not found at {path.resolve()}")
    xy = np.loadtxt(path, delimiter=",", comments="#")
    fr = tr.to_frenet(xy[:, 0], xy[:, 1])
    order = np.argsort(line.s_center)
    l_ours = np.interp(fr.s, line.s_center[order], line.l[order], period=tr.L)
    # a sanity check, not a match: TUM's car, margins and discretisation differ
    assert float(np.mean(np.abs(fr.l - l_ours))) < 2.5


# --------------------------------------------------------------------------- the result
def test_racing_line_arrays_and_interpolation() -> None:
    _, _, line = solved("yas_north")
    arr = line.to_array()
    assert arr.shape == (line.N, 7)
    np.testing.assert_array_equal(arr[:, 5], line.v)
    np.testing.assert_array_equal(arr[:, 0], line.s)
    assert line.s[0] == 0.0
    assert line.length == pytest.approx(line.N * line.ds)
    assert line.length < line.track_length  # the line cuts the corners
    assert np.all((line.s_center >= 0) & (line.s_center < line.track_length))
    # at the points, at() returns the arrays; it wraps; psi stays in (-π, π]
    p = line.at(line.s[:50])
    np.testing.assert_allclose(p.x, line.x[:50])
    np.testing.assert_allclose(p.s_center, line.s_center[:50], atol=1e-9)
    s = np.linspace(-line.length, 2 * line.length, 1001)
    a, b = line.at(s), line.at(s + line.length)
    np.testing.assert_allclose(a.x, b.x, atol=1e-6)
    np.testing.assert_allclose(a.v, b.v, atol=1e-9)
    assert np.all((a.psi > -np.pi) & (a.psi <= np.pi))
    mid = line.at(0.5 * (line.s[10] + line.s[11]))
    assert float(mid.v) == pytest.approx(0.5 * (line.v[10] + line.v[11]))
    with pytest.raises(ValueError, match="read-only"):
        line.v[0] = 0.0
    assert line.a_y.shape == (line.N,)


def test_line_from_offsets_of_the_centerline() -> None:
    tr = load_track("yas_gp")
    geo = line_from_offsets(tr, tr.s, np.zeros(tr.N))
    assert isinstance(geo, LineGeometry)
    assert geo.length == pytest.approx(tr.L, rel=1e-6)
    assert np.max(np.abs(geo.l)) < 1e-6
    np.testing.assert_allclose(geo.s_center, tr.wrap_s(geo.s), atol=1e-4)


# --------------------------------------------------------------------------- the cache
def test_memory_and_disk_cache(private_cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    tr = load_track("yas_north")
    assert raceline_cache_dir() == private_cache
    first = racing_line(tr, ENV)
    assert racing_line(tr, ENV) is first  # memory
    files = list(private_cache.glob("yas_north-*.npz"))
    assert len(files) == 1

    def no_solving(*args: object) -> RacingLine:
        raise AssertionError("solved again instead of reading the cache")

    monkeypatch.setattr(rl, "_compute", no_solving)
    clear_memory_cache()
    again = racing_line(tr, ENV)  # disk
    assert again is not first
    np.testing.assert_array_equal(again.to_array(), first.to_array())
    np.testing.assert_array_equal(again.s_center, first.s_center)
    assert again.lap_time == first.lap_time
    assert again.settings == first.settings
    # E_t of the same E0 plans the same line (use_nominal), with no new file
    assert racing_line(tr, ENV.scaled(rho_a=0.8)) is again
    # other settings or another E0 are other entries
    with pytest.raises(AssertionError, match="solved again"):
        racing_line(tr, ENV, RacelineSettings(margin=0.4))
    with pytest.raises(AssertionError, match="solved again"):
        racing_line(tr, ENV.scaled(rho_a=0.8), RacelineSettings(use_nominal=False))


def test_cache_directory_argument_and_corrupt_file(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    tr = ring(100.0, 7.0, 7.0)
    env = flat_envelope(5.0, 10.0, 15.0)
    first = racing_line(tr, env, cache_dir=tmp_path / "mine")
    (path,) = (tmp_path / "mine").glob("ring-*.npz")
    path.write_bytes(b"not an npz file")
    clear_memory_cache()
    again = racing_line(tr, env, cache_dir=tmp_path / "mine")  # recomputed, rewritten
    np.testing.assert_array_equal(again.v, first.v)
    assert "ignoring unreadable racing-line cache file" in caplog.text
    clear_memory_cache()
    assert racing_line(tr, env, cache_dir=tmp_path / "mine").lap_time == first.lap_time


def test_a_second_process_reads_the_cache(
    private_cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    code = (
        "import numpy as np\n"
        "from racing.planning import racing_line\n"
        "from racing.track import load_track\n"
        "from racing.vehicle import Envelope, EnvelopeGrid\n"
        f"g = EnvelopeGrid(**{{k: np.array(v) for k, v in {A2RL!r}.items()}})\n"
        "print(repr(racing_line(load_track('yas_north'), Envelope(g)).lap_time))\n"
    )
    env = {**os.environ, "LIMITRACE_CACHE": str(private_cache.parent)}
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, cwd=REPO, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr
    monkeypatch.setattr(rl, "_compute", lambda *a: pytest.fail("not read from the cache"))
    line = racing_line(load_track("yas_north"), ENV)
    assert line.lap_time == float(out.stdout.strip())


# --------------------------------------------------------------------------- errors
@pytest.mark.parametrize(
    "changes",
    [
        {"margin": -0.1},
        {"w_car": 0.0},
        {"kappa_max": float("nan")},
        {"ds_opt": -1.0},
        {"max_iterations": 0},
        {"step_factors": (2.0, 0.5)},
        {"v_max": float("inf")},
    ],
)
def test_bad_settings(changes: dict[str, object]) -> None:
    with pytest.raises(ValueError, match="RacelineSettings"):
        RacelineSettings(**changes)  # type: ignore[arg-type]


def test_bad_inputs() -> None:
    narrow = ring(100.0, 1.2, 1.2)  # 2.4 m < 1.9 + 2 * 0.5
    with pytest.raises(RacelineError, match=r"too narrow for the car at s=.* width 2\.40 m"):
        min_curvature_offsets(narrow)
    assert min_curvature_offsets(narrow, RacelineSettings(margin=0.2)).converged
    tr = load_track("yas_north")
    with pytest.raises(RacelineError, match="Track"):
        racing_line("yas_north", ENV)  # type: ignore[arg-type]
    with pytest.raises(RacelineError, match="Envelope"):
        racing_line(tr, ENV.E0)  # type: ignore[arg-type]
    with pytest.raises(RacelineError, match="RacelineSettings"):
        racing_line(tr, ENV, {"margin": 0.3})  # type: ignore[arg-type]
    with pytest.raises(RacelineError, match=r"\(n,\) arrays"):
        line_from_offsets(tr, tr.s, np.zeros(3))
    with pytest.raises(RacelineError, match="increase"):
        line_from_offsets(tr, tr.s[::-1], np.zeros(tr.N))
    with pytest.raises(RacelineError, match="LineGeometry"):
        speed_profile(tr, ENV)  # type: ignore[arg-type]
