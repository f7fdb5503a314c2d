"""Track files: the TUM racetrack-database CSV, the project's own format, and the registry.

Formats (``docs/tracks.md``):

- TUM racetrack-database: ``# x_m,y_m,w_tr_right_m,w_tr_left_m`` — the RIGHT width comes
  before the left one. Closed loop in driving order, the last point does not repeat the
  first, about 5 m spacing. Columns are taken by the header's names when present.
- limitrace (``racing/data/tracks/<name>.csv``): a ``# limitrace track v1`` line, a block
  of ``# key: value`` comment lines (name, title, length_m, corners, source, …), a
  column header ``x_m,y_m,w_left_m,w_right_m`` (left THEN right) and one row per
  centerline point, in driving order, not repeating the first point.

In both, file order is the driving direction: ``s`` grows with the row index and
``w_left`` lies to the left of that direction (DESIGN §9, ``docs/conventions.md``).
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path

import numpy as np
import numpy.typing as npt

from racing.track.track import Track, TrackError, TrackSettings

FORMAT_MAGIC = "limitrace track v1"
TRACKS_DIR = Path(__file__).resolve().parent.parent / "data" / "tracks"
#: circuits the project authored (limitrace format, ``racing/data/tracks/<name>.csv``)
AUTHORED_TRACKS: tuple[str, ...] = ("yas_north", "yas_gp", "autonodrome", "suzuka")
#: real circuits from the TUM racetrack-database (LGPL-3.0, ``racing/data/tracks/tum/``):
#: name → file. ``suzuka_tum`` is the measured Suzuka beside the authored ``suzuka``.
TUM_DIR = TRACKS_DIR / "tum"
TUM_TRACKS: dict[str, str] = {
    "catalunya": "Catalunya.csv",
    "monza": "Monza.csv",
    "silverstone": "Silverstone.csv",
    "spa": "Spa.csv",
    "spielberg": "Spielberg.csv",
    "suzuka_tum": "Suzuka.csv",
    "yas_marina": "YasMarina.csv",
    "zandvoort": "Zandvoort.csv",
}
#: the real circuits whose centerline crosses itself (Suzuka's bridge), as the database's
#: files carry no header to say so
TUM_CROSSINGS: dict[str, int] = {"suzuka_tum": 1}
SHIPPED_TRACKS: tuple[str, ...] = (*AUTHORED_TRACKS, *TUM_TRACKS)
DEFAULT_TRACK = "yas_north"  # the training circuit (S10.4)

_X = ("x_m",)
_Y = ("y_m",)
_W_LEFT = ("w_left_m", "w_tr_left_m")
_W_RIGHT = ("w_right_m", "w_tr_right_m")
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_TUM_COLUMNS = ("x_m", "y_m", "w_tr_right_m", "w_tr_left_m")
_OWN_COLUMNS = ("x_m", "y_m", "w_left_m", "w_right_m")


class TrackFormatError(TrackError):
    """A track file that cannot be read; the message names the file and the line."""


class UnknownTrackError(LookupError):
    """A track name that is neither a shipped track nor a file."""


@dataclass(frozen=True, slots=True)
class _Table:
    meta: dict[str, str]  # `# key: value` lines
    magic: bool  # the file starts with `# limitrace track v1`
    columns: tuple[str, ...] | None  # column names from the header, if any
    rows: npt.NDArray[np.float64]  # (N, 4)
    lines: tuple[int, ...]  # 1-based line number of each row


def _parse(path: Path) -> _Table:
    text = path.read_text(encoding="utf-8")
    meta: dict[str, str] = {}
    magic = False
    columns: tuple[str, ...] | None = None
    rows: list[list[float]] = []
    lines: list[int] = []
    for no, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            body = line.lstrip("#").strip()
            if no == 1 and body == FORMAT_MAGIC:
                magic = True
            elif ":" in body:
                key, _, value = body.partition(":")
                meta[key.strip()] = value.strip()
            elif columns is None and not rows and _is_header(body):
                columns = tuple(c.strip() for c in body.split(","))
            continue
        cells = [c.strip() for c in line.split(",")]
        if not rows and columns is None and _is_header(line):
            columns = tuple(cells)
            continue
        if len(cells) != 4:
            raise TrackFormatError(
                f"{path}:{no}: expected 4 comma-separated values, got {len(cells)}: {raw!r}"
            )
        values = []
        for c in cells:
            try:
                v = float(c)
            except ValueError:
                raise TrackFormatError(f"{path}:{no}: cannot read {c!r} as a number") from None
            if not math.isfinite(v):
                raise TrackFormatError(f"{path}:{no}: value {c!r} is not finite")
            values.append(v)
        rows.append(values)
        lines.append(no)
    if not rows:
        raise TrackFormatError(f"{path}: no data rows")
    return _Table(meta, magic, columns, np.asarray(rows, dtype=np.float64), tuple(lines))


def _is_header(line: str) -> bool:
    """A comma-separated list of at least two column names (identifiers)."""
    cells = [c.strip() for c in line.split(",")]
    return len(cells) >= 2 and all(_NAME.fullmatch(c) for c in cells)


def _column(table: _Table, path: Path, names: tuple[str, ...], order: tuple[str, ...]) -> int:
    if table.columns is None:
        return next(order.index(n) for n in names if n in order)
    if len(table.columns) != 4:
        raise TrackFormatError(f"{path}: header names {len(table.columns)} columns, expected 4")
    for n in names:
        if n in table.columns:
            return table.columns.index(n)
    raise TrackFormatError(
        f"{path}: header {','.join(table.columns)} has no column {' or '.join(names)}"
    )


def _columns(table: _Table, path: Path, order: tuple[str, ...]) -> npt.NDArray[np.float64]:
    """(N, 4) columns x, y, w_left, w_right; ``order`` is the layout when there is no header."""
    idx = [_column(table, path, names, order) for names in (_X, _Y, _W_LEFT, _W_RIGHT)]
    if len(set(idx)) != 4:
        raise TrackFormatError(f"{path}: header names a column twice: {table.columns}")
    data = table.rows[:, idx]
    for j, label in ((2, "w_left"), (3, "w_right")):
        bad = np.flatnonzero(data[:, j] <= 0.0)
        if bad.size:
            i = int(bad[0])
            raise TrackFormatError(
                f"{path}:{table.lines[i]}: {label} must be > 0 [m], got {data[i, j]}"
            )
    return data


def _declared_crossings(path: Path, meta: Mapping[str, str]) -> int:
    text = meta.get("crossings", "0")
    try:
        n = int(text)
    except ValueError:
        n = -1
    if n < 0:
        raise TrackFormatError(f"{path}: crossings {text!r} is not a whole number ≥ 0")
    return n


def _build(
    path: Path,
    data: npt.NDArray[np.float64],
    *,
    name: str,
    meta: Mapping[str, str],
    settings: TrackSettings | None,
    crossings: int | None = None,
) -> Track:
    """The track of a file's rows, with the file named in every error. The centerline may
    cross itself only as often as the file declares (``# crossings: K``, default 0; or
    ``crossings``): a figure-8 on a bridge says so, a mistyped point does not."""
    from racing.track.analysis import centerline_crossings

    try:
        track = Track(
            data[:, 0],
            data[:, 1],
            data[:, 2],
            data[:, 3],
            name=name,
            meta=meta,
            settings=settings,
        )
    except TrackFormatError:
        raise
    except TrackError as e:
        raise TrackFormatError(f"{path}: {e}") from None
    declared = _declared_crossings(path, meta) if crossings is None else crossings
    found = centerline_crossings(track)
    if found.shape[0] != declared:
        where = ", ".join(f"({round(x, 1) + 0.0}, {round(y, 1) + 0.0})" for x, y in found[:3])
        raise TrackFormatError(
            f"{path}: the centerline crosses itself {found.shape[0]} times"
            + (f" (at x, y = {where} m)" if where else "")
            + f", the file declares {declared}: a circuit that crosses itself on a bridge "
            "says so with a '# crossings: K' line at the top of the file"
        )
    return track


def load_tum_csv(
    path: str | os.PathLike[str],
    *,
    name: str | None = None,
    reverse: bool = False,
    clip_widths: bool = True,
    settings: TrackSettings | None = None,
    crossings: int | None = None,
) -> Track:
    """Read a TUM racetrack-database file (``# x_m,y_m,w_tr_right_m,w_tr_left_m``).

    The track runs in file order (the database's driving direction): ``s`` grows with the
    row index, whatever the loop's orientation (clockwise, anticlockwise or a figure-8).
    ``reverse=True`` drives it the other way (rows reversed, left and right swapped).
    ``name`` defaults to the file's stem. ``clip_widths`` (default on for this measured
    data) cuts the few inner widths that reach the centerline's radius of curvature in
    the tightest hairpins (Spa's La Source, Yas Marina's hairpin) instead of rejecting the
    file; ``Track.widths_clipped`` counts them. ``crossings``: how often the centerline
    crosses itself (default: a ``# crossings: K`` line of the file, else what
    :data:`TUM_CROSSINGS` says of a shipped file, else 0).
    """
    p = Path(path)
    table = _parse(p)
    data = _columns(table, p, _TUM_COLUMNS)
    if crossings is None and "crossings" in table.meta:
        crossings = _declared_crossings(p, table.meta)
    elif crossings is None:  # a shipped file is declared here, any other crosses nowhere
        shipped = {(TUM_DIR / f).resolve(): n for n, f in TUM_TRACKS.items()}
        crossings = TUM_CROSSINGS.get(shipped.get(p.resolve(), ""), 0)
    if reverse:
        data = data[::-1][:, [0, 1, 3, 2]].copy()
    meta = {"source": f"TUM racetrack-database file {p.name}", "format": "tum"}
    if reverse:
        meta["direction"] = "reversed"
    cfg = replace(settings if settings is not None else TrackSettings(), clip_widths=clip_widths)
    return _build(p, data, name=name or p.stem, meta=meta, settings=cfg, crossings=crossings)


def read_track_csv(path: str | os.PathLike[str], *, settings: TrackSettings | None = None) -> Track:
    """Read a limitrace track file (``# limitrace track v1``, see the module docstring).

    A ``length_m`` in the header must agree with the centerline within 1 %.
    """
    p = Path(path)
    table = _parse(p)
    if not table.magic:
        raise TrackFormatError(f"{p}:1: not a limitrace track file (expected '# {FORMAT_MAGIC}')")
    if table.columns is None:
        raise TrackFormatError(f"{p}: no column header (expected {','.join(_OWN_COLUMNS)})")
    data = _columns(table, p, _OWN_COLUMNS)
    track = _build(p, data, name=table.meta.get("name", p.stem), meta=table.meta, settings=settings)
    if "length_m" in table.meta:
        try:
            stated = float(table.meta["length_m"])
        except ValueError:
            raise TrackFormatError(
                f"{p}: length_m {table.meta['length_m']!r} is not a number"
            ) from None
        if abs(track.L - stated) > 0.01 * stated:
            raise TrackFormatError(
                f"{p}: the header says length_m {stated:.1f} but the centerline is "
                f"{track.L:.1f} m long"
            )
    return track


def write_track_csv(
    path: str | os.PathLike[str],
    track: Track,
    *,
    meta: Mapping[str, str] | None = None,
    decimals: int = 4,
) -> None:
    """Write ``track``'s resampled centerline and widths in the limitrace format.

    ``meta`` (default ``track.meta``) becomes the ``# key: value`` header block; ``name``,
    ``length_m`` and ``crossings`` are always written from the track. Coordinates are
    rounded to ``decimals`` digits [m].
    """
    from racing.track.analysis import centerline_crossings

    info = {"name": track.name, **(track.meta if meta is None else meta)}
    info["name"] = track.name
    info["length_m"] = f"{track.L:.2f}"
    info["crossings"] = str(centerline_crossings(track).shape[0])
    for k, v in info.items():
        if "\n" in k or "\n" in v or ":" in k:
            raise ValueError(f"meta entry {k!r}: {v!r} does not fit on one '# key: value' line")
    lines = [f"# {FORMAT_MAGIC}"]
    lines += [f"# {k}: {v}" for k, v in info.items()]
    lines.append(",".join(_OWN_COLUMNS))
    fmt = f"{{:.{decimals}f}}"
    for row in zip(track.x, track.y, track.w_left, track.w_right, strict=True):
        lines.append(",".join(fmt.format(float(v)) for v in row))
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


def known_tracks() -> tuple[str, ...]:
    """Names of the tracks shipped in ``racing/data/tracks/``: the authored ones, then the
    TUM racetrack-database's (DESIGN §9)."""
    return SHIPPED_TRACKS


def track_path(name: str) -> Path:
    """File of a shipped track; `UnknownTrackError` listing the known names otherwise."""
    if name in TUM_TRACKS:
        return TUM_DIR / TUM_TRACKS[name]
    if name not in AUTHORED_TRACKS:
        raise UnknownTrackError(
            f"unknown track {name!r}; known tracks: {', '.join(SHIPPED_TRACKS)} "
            "(or pass the path of a .csv file)"
        )
    return TRACKS_DIR / f"{name}.csv"


def _looks_like_path(name_or_path: str | os.PathLike[str]) -> bool:
    if isinstance(name_or_path, os.PathLike):
        return True
    s = str(name_or_path)
    return s.endswith(".csv") or os.sep in s or "/" in s


def load_track(
    name_or_path: str | os.PathLike[str], *, settings: TrackSettings | None = None
) -> Track:
    """A shipped track by name (``known_tracks()``) or a track file by path.

    Files in the limitrace format are recognised by their first line; any other file is
    read as TUM racetrack-database CSV. Shipped tracks are cached (a `Track` is
    immutable), files are read on every call.
    """
    if not _looks_like_path(name_or_path):
        return _load_shipped(str(name_or_path), settings)
    p = Path(name_or_path)
    with p.open(encoding="utf-8") as f:
        first = f.readline().strip()
    if first.lstrip("#").strip() == FORMAT_MAGIC:
        return read_track_csv(p, settings=settings)
    return load_tum_csv(p, settings=settings)


@lru_cache(maxsize=16)
def _load_shipped(name: str, settings: TrackSettings | None) -> Track:
    if name in TUM_TRACKS:
        return load_tum_csv(track_path(name), name=name, settings=settings)
    return read_track_csv(track_path(name), settings=settings)
