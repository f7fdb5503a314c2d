"""The racing line on the shipped circuits: the table and the pictures of ``docs/raceline.md``.

Runs :func:`racing.planning.racing_line` under a stand-in E0 (below) on each track, prints
one table row per track (against the TUM raceline where a track file has one) and draws the
first track's line and speed::

    python -m benchmarks.raceline --track yas_north --plot docs/img/raceline_yas_north.png
    python -m benchmarks.raceline --track yas_north yas_gp autonodrome suzuka
    python -m benchmarks.raceline --no-cache --track ../shared/tracks/*.csv
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from racing.planning import RacelineSettings, RacingLine, racing_line
from racing.track import DEFAULT_TRACK, Track, load_track
from racing.vehicle import Envelope, EnvelopeGrid

FloatArray = npt.NDArray[np.float64]

# A stand-in E0 for the command line and the tables in docs/raceline.md: the pure limits of
# the simulator plant's quasi-steady envelope (docs/simulator.md, racing.sim.ggv) with the
# power limit eased to 1 m/s² at 70 m/s and an elliptic-ish exponent.
_REFERENCE_E0 = EnvelopeGrid(
    speeds=np.array([10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0]),
    a_x_max_acc=np.array([10.5, 10.4, 9.8, 8.9, 6.0, 3.0, 1.0]),
    a_x_max_dec=np.array([17.3, 18.8, 21.3, 24.6, 27.4, 28.9, 29.5]),
    a_y_max=np.array([16.5, 17.4, 19.0, 21.0, 23.5, 26.4, 28.5]),
    c=np.array([1.8, 1.8, 1.9, 1.9, 2.0, 2.0, 2.0]),
)


def _tum_raceline(track_path: str) -> FloatArray | None:
    """The TUM raceline (M, 2) next to a TUM track file (``racelines/<stem>.csv``), if any."""
    p = Path(track_path)
    rl = p.parent / "racelines" / p.name
    if p.suffix != ".csv" or not rl.is_file():
        return None
    return np.loadtxt(rl, delimiter=",", comments="#", dtype=np.float64).reshape(-1, 2)


def _line_distance(track: Track, line: RacingLine, xy: npt.ArrayLike) -> tuple[float, float]:
    """Mean and max |l_line - l_other| [m] over another line's points ``xy`` (M, 2)."""
    p = np.asarray(xy, dtype=np.float64)
    fr = track.to_frenet(p[:, 0], p[:, 1])
    # our line's l as a function of the centerline s, periodic
    order = np.argsort(line.s_center)
    l_here = np.interp(fr.s, line.s_center[order], line.l[order], period=track.L)
    d = np.abs(fr.l - l_here)
    return float(np.mean(d)), float(np.max(d))


def _row(name: str, track: Track, line: RacingLine) -> str:
    al = np.abs(line.l)
    row = (
        f"| {track.name} | {track.L:.0f} | {line.length:.0f} | {line.lap_time:.2f} | "
        f"{np.max(line.v):.1f} | {np.min(line.v):.1f} | {np.mean(al):.2f} | {np.max(al):.2f} | "
        f"{line.iterations} |"
    )
    tum = _tum_raceline(name)
    if tum is not None:
        mean, mx = _line_distance(track, line, tum)
        row += f" {mean:.2f} / {mx:.2f} |"
    return row


def plot(track: Track, line: RacingLine, path: Path) -> Path:
    """Draw the line coloured by speed into ``path`` and the speed profile into
    ``<stem>_speed<suffix>`` (matplotlib, Agg backend); returns the second path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(10, 8))
    for edge in (track.left_edge(), track.right_edge()):
        e = np.vstack([edge, edge[:1]])
        ax.plot(e[:, 0], e[:, 1], color="0.35", lw=0.8)
    pts = np.column_stack([line.x, line.y])
    segs = np.stack([pts, np.roll(pts, -1, axis=0)], axis=1)
    lc = LineCollection(list(segs), cmap="plasma", linewidths=2.0)
    lc.set_array(line.v)
    ax.add_collection(lc)
    fig.colorbar(lc, ax=ax, label="v [m/s]", shrink=0.8)
    ax.plot(line.x[0], line.y[0], "k>", ms=8)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(
        f"{track.name}: minimum-curvature line, lap {line.lap_time:.2f} s, "
        f"v_max {np.max(line.v):.1f} m/s (edges grey; ▶ start)"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

    speed_path = path.with_name(f"{path.stem}_speed{path.suffix}")
    fig, (a1, a2, a3) = plt.subplots(3, 1, figsize=(11, 8), sharex=True)
    a1.plot(line.s, line.v, lw=1.2, label="v")
    a1.set_ylabel("v [m/s]")
    a1.grid(alpha=0.3)
    a1.set_title(f"{track.name}: speed profile under the reference E0 (lap {line.lap_time:.2f} s)")
    a2.plot(line.s, line.a_x, lw=1.0, label="a_x")
    a2.plot(line.s, line.a_y, lw=1.0, label="a_y = v²κ")
    a2.set_ylabel("a [m/s²]")
    a2.legend(loc="upper right")
    a2.grid(alpha=0.3)
    a3.plot(line.s, line.l, lw=1.0, label="l (line)")
    sc = line.s_center
    q = track.interp(sc)
    a3.plot(line.s, q.w_left, color="0.5", lw=0.8, label="edges")
    a3.plot(line.s, -q.w_right, color="0.5", lw=0.8)
    a3.set_ylabel("l [m]")
    a3.set_xlabel("s along the line [m]")
    a3.legend(loc="upper right")
    a3.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(speed_path, dpi=110)
    plt.close(fig)
    return speed_path


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m benchmarks.raceline",
        description="Minimum-curvature racing line and speed profile of a track.",
    )
    ap.add_argument("--track", nargs="+", default=[DEFAULT_TRACK], help="names or .csv paths")
    ap.add_argument("--plot", type=Path, help="PNG of the (first) track's line (+ _speed PNG)")
    ap.add_argument("--no-cache", action="store_true", help="solve, read and write no cache")
    ap.add_argument("--margin", type=float, help="override RacelineSettings.margin [m]")
    args = ap.parse_args(argv)
    cfg = RacelineSettings() if args.margin is None else RacelineSettings(margin=args.margin)
    env = Envelope(_REFERENCE_E0)
    head = (
        "| track | L [m] | line [m] | lap [s] | v_max [m/s] | v_min [m/s] | mean abs l [m] | "
        "max abs l [m] | iterations |"
    )
    rows = []
    for i, name in enumerate(args.track):
        track = load_track(name)
        line = racing_line(track, env, cfg, cache=not args.no_cache)
        rows.append(_row(name, track, line))
        if i == 0 and args.plot is not None:
            plot(track, line, args.plot)
    if any(r.count("|") > head.count("|") for r in rows):
        head += " vs TUM mean / max [m] |"
    sep = "|" + "---|" * (head.count("|") - 1)
    sys.stdout.write("\n".join([head, sep, *rows]) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
