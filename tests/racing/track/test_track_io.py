"""Track files: TUM racetrack-database CSV, the limitrace format, the registry, bad input."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from racing.track import (
    DEFAULT_TRACK,
    Track,
    TrackError,
    TrackFormatError,
    UnknownTrackError,
    known_tracks,
    load_track,
    load_tum_csv,
    read_track_csv,
    track_path,
    turning_number,
    write_track_csv,
)
from racing.track.io import TUM_DIR

SHARED_TRACKS = TUM_DIR  # the shipped TUM racetrack-database circuits
# the TUM circuits and their direction of travel in file order (+1 anticlockwise)
TUM = {
    "YasMarina": 1,
    "Suzuka": 0,
    "Monza": -1,
    "Spa": -1,
    "Silverstone": -1,
    "Catalunya": -1,
    "Spielberg": -1,
    "Zandvoort": -1,
}


@pytest.fixture(scope="module")
def tum_dir() -> Path:
    return SHARED_TRACKS


# ----------------------------------------------------------------------------- TUM files
@pytest.mark.parametrize("name", sorted(TUM))
def test_tum_circuits_load_in_file_order(tum_dir: Path, name: str) -> None:
    path = tum_dir / f"{name}.csv"
    raw = np.loadtxt(path, delimiter=",", comments="#")  # x, y, w_right, w_left
    tr = load_tum_csv(path)
    assert tr.name == name
    assert 3000.0 < tr.L < 8000.0
    assert turning_number(tr) == TUM[name]
    # s grows with the row index: the file's order is the driving direction (the chord
    # length is the hint, so Suzuka's crossing point stays on its own branch)
    chord = np.r_[0.0, np.cumsum(np.hypot(*np.diff(raw[:, :2], axis=0).T))]
    f = tr.to_frenet(raw[:, 0], raw[:, 1], chord)
    steps = tr.delta_s(np.roll(f.s, -1), f.s)
    assert np.all(steps > 0.0) and np.sum(steps) == pytest.approx(tr.L, rel=1e-9)
    assert np.max(np.abs(f.l)) < 1e-3  # the centerline passes through the points
    # the first row starts the lap; its widths: right THEN left in the file
    assert float(f.s[0]) == pytest.approx(0.0, abs=1e-6) or float(f.s[0]) == pytest.approx(tr.L)
    q = tr.interp(0.0)
    assert float(q.w_left) == pytest.approx(raw[0, 3], abs=1e-9)
    assert float(q.w_right) == pytest.approx(raw[0, 2], abs=1e-9)


def test_tum_reverse_drives_the_other_way(tum_dir: Path) -> None:
    fwd = load_tum_csv(tum_dir / "YasMarina.csv")
    rev = load_tum_csv(tum_dir / "YasMarina.csv", reverse=True)
    assert turning_number(rev) == -1 and math.isclose(rev.L, fwd.L, rel_tol=1e-6)
    # a point on the left edge going forwards is on the right going backwards
    pose = fwd.to_cartesian(1000.0, 3.0)
    f = rev.to_frenet(pose.x, pose.y)
    assert float(f.l) == pytest.approx(-3.0, abs=1e-3)


def test_tum_tight_hairpins_are_clipped_not_rejected(tum_dir: Path) -> None:
    # Spa's La Source: the measured inner width reaches the spline's radius
    spa = load_tum_csv(tum_dir / "Spa.csv")
    assert spa.widths_clipped > 0
    inner = np.where(spa.kappa > 0, spa.w_left, spa.w_right) * np.abs(spa.kappa)
    assert np.max(inner) <= spa.settings.max_w_kappa + 1e-12
    with pytest.raises(TrackFormatError, match=r"Spa\.csv: .*self-contradicting widths"):
        load_tum_csv(tum_dir / "Spa.csv", clip_widths=False)


def test_load_track_reads_a_tum_path(tum_dir: Path) -> None:
    tr = load_track(tum_dir / "Monza.csv")
    assert tr.name == "Monza" and tr.meta["format"] == "tum"
    assert math.isclose(load_track(str(tum_dir / "Monza.csv")).L, tr.L)


def test_tum_header_names_decide_the_columns(tmp_path: Path) -> None:
    th = np.linspace(0.0, 2.0 * np.pi, 60, endpoint=False)
    rows = [f"{100 * np.cos(t):.6f},{100 * np.sin(t):.6f},4.0,6.0" for t in th]
    plain = tmp_path / "plain.csv"
    plain.write_text("# x_m,y_m,w_tr_right_m,w_tr_left_m\n" + "\n".join(rows) + "\n")
    swapped = tmp_path / "swapped.csv"
    swapped.write_text("# x_m,y_m,w_tr_left_m,w_tr_right_m\n" + "\n".join(rows) + "\n")
    bare = tmp_path / "bare.csv"
    bare.write_text("\n".join(rows) + "\n")
    a, b, c = load_tum_csv(plain), load_tum_csv(swapped), load_tum_csv(bare)
    assert np.allclose(a.w_left, 6.0) and np.allclose(a.w_right, 4.0)
    assert np.allclose(b.w_left, 4.0) and np.allclose(b.w_right, 6.0)
    assert np.allclose(c.w_left, 6.0)  # no header: the TUM order


# ----------------------------------------------------------------------------- own format
@pytest.mark.parametrize("name", ["yas_north", "yas_gp", "autonodrome", "suzuka"])
def test_shipped_tracks_load_by_name_and_path(name: str) -> None:
    tr = load_track(name)
    assert tr.name == name and tr.meta["corners"]
    assert load_track(name) is tr  # cached: a Track is immutable
    again = load_track(track_path(name))
    assert math.isclose(again.L, tr.L) and again is not tr


def test_registry() -> None:
    assert known_tracks() == (
        "yas_north", "yas_gp", "autonodrome", "suzuka", "catalunya", "monza", "silverstone",
        "spa", "spielberg", "suzuka_tum", "yas_marina", "zandvoort",
    )  # fmt: skip
    for name in known_tracks():
        assert track_path(name).is_file(), name
    assert DEFAULT_TRACK == "yas_north"
    with pytest.raises(UnknownTrackError) as e:
        load_track("yas_south")
    msg = str(e.value)
    assert "'yas_south'" in msg and "yas_north, yas_gp, autonodrome, suzuka" in msg


def test_write_read_round_trip(tmp_path: Path) -> None:
    tr = load_track("suzuka")
    path = tmp_path / "copy.csv"
    write_track_csv(path, tr, meta={"title": "copy", "source": "a test, with commas: and colons"})
    text = path.read_text()
    assert text.startswith("# limitrace track v1\n# name: suzuka\n")
    back = read_track_csv(path)
    assert back.name == "suzuka" and back.meta["source"] == "a test, with commas: and colons"
    assert abs(back.L - tr.L) < 0.01
    s = np.linspace(0.0, tr.L, 500, endpoint=False)
    a, b = tr.interp(s), back.interp(s)
    assert np.max(np.hypot(a.x - b.x, a.y - b.y)) < 0.01
    assert np.allclose(a.w_left, b.w_left, atol=1e-3)
    assert math.isclose(load_track(path).L, back.L)  # recognised by its first line


# ----------------------------------------------------------------------------- bad input
def _own(path: Path, rows: list[str], header: str = "x_m,y_m,w_left_m,w_right_m") -> Path:
    path.write_text("# limitrace track v1\n# name: bad\n" + header + "\n" + "\n".join(rows) + "\n")
    return path


def _ring(n: int = 40, r: float = 100.0, w: str = "6.0,6.0") -> list[str]:
    th = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return [f"{r * np.cos(t):.6f},{r * np.sin(t):.6f},{w}" for t in th]


def test_error_too_few_points(tmp_path: Path) -> None:
    with pytest.raises(TrackFormatError, match=r"few\.csv: .*at least 8 distinct points, got 5"):
        read_track_csv(_own(tmp_path / "few.csv", _ring(5)))


def test_error_nan(tmp_path: Path) -> None:
    rows = _ring()
    rows[6] = "nan,1.0,6.0,6.0"
    with pytest.raises(TrackFormatError, match=r"nan\.csv:10: value 'nan' is not finite"):
        read_track_csv(_own(tmp_path / "nan.csv", rows))


def test_error_non_positive_width(tmp_path: Path) -> None:
    rows = _ring()
    rows[3] = rows[3].rsplit(",", 1)[0] + ",0.0"
    with pytest.raises(TrackFormatError, match=r"w\.csv:7: w_right must be > 0 \[m\], got 0\.0"):
        read_track_csv(_own(tmp_path / "w.csv", rows))


def test_error_self_contradicting_widths(tmp_path: Path) -> None:
    # a 20 m radius ring, anticlockwise: a 20 m left width reaches the centre
    rows = _ring(60, r=20.0, w="20.0,5.0")
    with pytest.raises(TrackFormatError, match=r"self-contradicting widths .* left width 20\.00"):
        read_track_csv(_own(tmp_path / "fold.csv", rows))


def test_error_header_length_contradicts_centerline(tmp_path: Path) -> None:
    p = tmp_path / "len.csv"
    p.write_text("# limitrace track v1\n# length_m: 1000\nx_m,y_m,w_left_m,w_right_m\n")
    p.write_text(p.read_text() + "\n".join(_ring()) + "\n")
    with pytest.raises(TrackFormatError, match=r"length_m 1000\.0 but the centerline is 628"):
        read_track_csv(p)


def test_error_malformed_rows(tmp_path: Path) -> None:
    rows = _ring()
    rows[2] = "1.0,2.0,3.0"
    with pytest.raises(TrackFormatError, match=r"cols\.csv:6: expected 4 comma-separated values"):
        read_track_csv(_own(tmp_path / "cols.csv", rows))
    rows = _ring()
    rows[2] = "1.0,abc,3.0,3.0"
    with pytest.raises(TrackFormatError, match=r"num\.csv:6: cannot read 'abc' as a number"):
        read_track_csv(_own(tmp_path / "num.csv", rows))
    with pytest.raises(TrackFormatError, match=r"has no column w_left_m"):
        read_track_csv(_own(tmp_path / "hdr.csv", _ring(), header="x_m,y_m,a,b"))
    p = tmp_path / "tum.csv"
    p.write_text("\n".join(_ring()) + "\n")
    with pytest.raises(TrackFormatError, match="not a limitrace track file"):
        read_track_csv(p)
    p.write_text("# x_m,y_m,w_tr_right_m,w_tr_left_m\n")
    with pytest.raises(TrackFormatError, match="no data rows"):
        load_tum_csv(p)


def test_error_missing_file(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        load_track(tmp_path / "nowhere.csv")


def test_track_constructor_errors() -> None:
    th = np.linspace(0.0, 2.0 * np.pi, 20, endpoint=False)
    x, y, w = 50 * np.cos(th), 50 * np.sin(th), np.full(20, 5.0)
    with pytest.raises(TrackError, match="same length"):
        Track(x, y[:-1], w, w)
    with pytest.raises(TrackError, match=r"w_left is not finite .* at point 0"):
        Track(x, y, np.r_[np.nan, w[1:]], w)
    with pytest.raises(TrackError, match=r"w_right must be > 0 \[m\], got -1\.0 at point 4"):
        Track(x, y, w, np.where(np.arange(20) == 4, -1.0, 5.0))
    with pytest.raises(TrackError, match="points 3 and 4 coincide"):
        Track(np.r_[x[:4], x[3:]], np.r_[y[:4], y[3:]], np.r_[w, 5.0], np.r_[w, 5.0])
    with pytest.raises(TrackError, match="one-dimensional"):
        Track(x[:, None], y, w, w)
    # a repeated first point at the end is accepted and dropped
    closed = Track(np.r_[x, x[0]], np.r_[y, y[0]], np.r_[w, 5.0], np.r_[w, 5.0])
    assert math.isclose(closed.L, Track(x, y, w, w).L)


def test_bad_files_get_a_clear_error(tmp_path: Path) -> None:
    """Non-numeric values, a negative width and an open loop each name what is wrong."""
    import math

    from racing.track import TrackError

    def circle(n: int = 120, r: float = 150.0, arc: float = 2 * math.pi) -> list[list[float]]:
        return [[r * math.cos(arc * k / n), r * math.sin(arc * k / n), 5.0, 5.0] for k in range(n)]

    def write(rows: list[list[float | str]], name: str) -> Path:
        p = tmp_path / name
        body = "\n".join(",".join(str(v) for v in r) for r in rows)
        p.write_text("# x_m,y_m,w_tr_right_m,w_tr_left_m\n" + body + "\n")
        return p

    rows: list[list[float | str]] = [list(r) for r in circle()]
    rows[7][1] = "abc"
    with pytest.raises(TrackFormatError, match=r"bad\.csv:9: cannot read 'abc' as a number"):
        load_track(write(rows, "bad.csv"))
    rows = [list(r) for r in circle()]
    rows[3][2] = -1.0
    with pytest.raises(TrackError, match="must be > 0"):
        load_track(write(rows, "negative.csv"))
    with pytest.raises(TrackError, match="not a closed loop"):
        load_track(write([list(r) for r in circle(arc=1.5 * math.pi)], "open.csv"))
    assert (
        pytest.approx(2 * math.pi * 150.0, rel=1e-3)
        == load_track(write([list(r) for r in circle()], "ok.csv")).L
    )


def test_a_crossing_centerline_must_be_declared(tmp_path: Path) -> None:
    """A figure-8 (Gerono's lemniscate, one crossing at the origin) is rejected as a
    self-intersection unless the file declares it; a wrong count is an error too."""
    t = np.linspace(0.0, 2.0 * math.pi, 400, endpoint=False)
    rows = "\n".join(
        f"{300.0 * math.cos(a):.4f},{300.0 * math.sin(a) * math.cos(a):.4f},5,5" for a in t
    )

    def write(header: str, name: str) -> Path:
        p = tmp_path / name
        p.write_text(header + "# x_m,y_m,w_tr_right_m,w_tr_left_m\n" + rows + "\n")
        return p

    with pytest.raises(
        TrackFormatError, match=r"crosses itself 1 times \(at x, y = \(0\.0, 0\.0\)"
    ):
        load_track(write("", "eight.csv"))
    with pytest.raises(TrackFormatError, match=r"crosses itself 1 times.*declares 2"):
        load_track(write("# crossings: 2\n", "eight2.csv"))
    with pytest.raises(TrackFormatError, match="'one' is not a whole number"):
        load_track(write("# crossings: one\n", "eight_one.csv"))
    eight = load_track(write("# crossings: 1\n", "eight1.csv"))
    assert eight.L > 1000.0
    # the shipped figure-8s declare theirs
    assert load_track("suzuka").meta["crossings"] == "1" and load_track("suzuka_tum").L > 5000
