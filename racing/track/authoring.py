"""The circuits limitrace ships, authored from public facts (DESIGN §9, S10.4).

Each circuit is a sequence of straights and turns (`Straight`, `Turn`): the curvature
``kappa(s)`` is 0 on a straight and ``±1/R`` on a turn, and every change of curvature is
a linear ramp (a clothoid) centred on the element boundary, so ``kappa`` is continuous
and every turn keeps its heading change. Heading and position follow by integration
(``psi' = kappa``, ``x' = cos psi``, ``y' = sin psi``). The loop is closed exactly by
adjusting the straights' lengths and the turns' angles in a least-squares sense: the end
meets the start with the same heading (turning number ±1, or 0 for a figure-8), the lap
has the target length, and the design changes as little as possible.

The layouts are likenesses, not surveys: they keep the public facts of S10.4 — lap
length, corner count, direction of travel, the long straights, Suzuka's figure-8 — and
a plausible mix of slow and fast corners. Regenerate the files with

    python -m racing.track.authoring            # writes racing/data/tracks/*.csv
    python -m racing.track.authoring --plot docs/img/tracks.png
    python -m racing.track.authoring --check    # prints the table of docs/tracks.md
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from racing.track.analysis import (
    CornerSettings,
    TrackStats,
    find_corners,
    self_intersections,
    track_stats,
)
from racing.track.io import TRACKS_DIR, read_track_csv, write_track_csv
from racing.track.track import FloatArray, Track, TrackSettings

_H = 0.05  # [m] integration step of the authored centerline
_OUT_DS = 2.0  # [m] spacing of the points written to the track files


@dataclass(frozen=True)
class Straight:
    """A straight; the closure may change its length (unless ``fixed``)."""

    length_m: float  # [m] nominal length
    width_m: float | None = None  # [m] total track width here (None: the circuit's width)
    min_m: float = 40.0  # [m] the closure keeps it at least this long
    fixed: bool = False  # the closure leaves the length alone


@dataclass(frozen=True)
class Turn:
    """A turn of constant radius with clothoid ramps in and out."""

    angle_deg: float  # [deg] heading change, positive for a left turn
    radius_m: float  # [m] radius of the constant-curvature part (the corner's minimum)
    ramp_m: float = 30.0  # [m] length of the clothoid at each end (shortened to fit)
    width_m: float | None = None  # [m] total track width here (None: the circuit's width)
    fixed: bool = False  # the closure leaves the angle alone


Element = Straight | Turn


@dataclass(frozen=True)
class CircuitSpec:
    """One circuit: targets from S10.4 and the element list that draws it."""

    name: str  # file stem in racing/data/tracks/
    title: str
    length_m: float  # [m] target lap length (S10.4)
    corners: int  # [-] target corner count (S10.4)
    turning: int  # [-] +1 anticlockwise, -1 clockwise, 0 figure-8
    elements: tuple[Element, ...]  # in driving order, from the start line; ends on a straight
    width_m: float = 14.0  # [m] default total width
    psi0_deg: float = 0.0  # [deg] heading at the start line
    facts: str = ""  # the public facts it follows


# --------------------------------------------------------------------------- geometry
@dataclass(frozen=True, slots=True)
class _Profile:
    s: FloatArray  # (M,) node arc lengths, 0 .. L
    kappa: FloatArray  # (M,) curvature at the nodes; linear in between
    bounds: FloatArray  # (E+1,) element boundaries along s
    L: float


def _element_kappa_len(el: Element, length: float, angle: float) -> tuple[float, float]:
    if isinstance(el, Straight):
        return 0.0, length
    a = math.radians(angle)
    return math.copysign(1.0 / el.radius_m, a), abs(a) * el.radius_m


def _profile(elements: Sequence[Element], lengths: FloatArray, angles: FloatArray) -> _Profile:
    """Piecewise-linear curvature with a ramp centred on every element boundary."""
    kl = [_element_kappa_len(e, lengths[i], angles[i]) for i, e in enumerate(elements)]
    k = np.array([v[0] for v in kl])
    seg = np.array([v[1] for v in kl])
    b = np.concatenate([[0.0], np.cumsum(seg)])
    s_nodes = [0.0]
    k_nodes = [k[0]]
    for i in range(len(elements) - 1):
        e0, e1 = elements[i], elements[i + 1]
        ramps = [e.ramp_m for e in (e0, e1) if isinstance(e, Turn)]
        r = min(ramps) if ramps else 0.0
        r = min(r, 0.9 * seg[i], 0.9 * seg[i + 1])
        s_nodes += [b[i + 1] - 0.5 * r, b[i + 1] + 0.5 * r]
        k_nodes += [k[i], k[i + 1]]
    s_nodes.append(b[-1])
    k_nodes.append(k[-1])
    return _Profile(np.array(s_nodes), np.array(k_nodes), b, float(b[-1]))


def _psi(p: _Profile, s: FloatArray) -> FloatArray:
    """Heading [rad] at s (relative to the start): the integral of the linear kappa."""
    ds = np.diff(p.s)
    dk = np.diff(p.kappa)
    psi_n = np.concatenate([[0.0], np.cumsum(0.5 * (p.kappa[:-1] + p.kappa[1:]) * ds)])
    i = np.clip(np.searchsorted(p.s, s, side="right") - 1, 0, p.s.size - 2)
    t = s - p.s[i]
    slope = np.divide(dk[i], ds[i], out=np.zeros_like(t), where=ds[i] > 0.0)
    return np.asarray(psi_n[i] + p.kappa[i] * t + 0.5 * slope * t * t, dtype=np.float64)


def _integrate(p: _Profile, psi0: float, h: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """x, y, psi on a uniform grid of M+1 points over [0, L] (Simpson per step)."""
    m = max(8, math.ceil(p.L / h))
    s = np.linspace(0.0, p.L, m + 1)
    mid = 0.5 * (s[:-1] + s[1:])
    psi = psi0 + _psi(p, s)
    psi_mid = psi0 + _psi(p, mid)
    step = p.L / m
    fx = (np.cos(psi[:-1]) + 4.0 * np.cos(psi_mid) + np.cos(psi[1:])) * step / 6.0
    fy = (np.sin(psi[:-1]) + 4.0 * np.sin(psi_mid) + np.sin(psi[1:])) * step / 6.0
    x = np.concatenate([[0.0], np.cumsum(fx)])
    y = np.concatenate([[0.0], np.cumsum(fy)])
    return x, y, psi


@dataclass(frozen=True, slots=True)
class _Design:
    lengths: FloatArray  # (E,) element lengths for straights (turns: unused)
    angles: FloatArray  # (E,) heading change [deg] of turns (straights: unused)


def _nominal(spec: CircuitSpec) -> _Design:
    lengths = np.array([e.length_m if isinstance(e, Straight) else 0.0 for e in spec.elements])
    angles = np.array([e.angle_deg if isinstance(e, Turn) else 0.0 for e in spec.elements])
    return _Design(lengths, angles)


def _gap(spec: CircuitSpec, d: _Design, h: float) -> tuple[FloatArray, float]:
    """Closure residual [gap_x, gap_y, 100 m · heading gap, L - L_target] [m] and L."""
    p = _profile(spec.elements, d.lengths, d.angles)
    psi0 = math.radians(spec.psi0_deg)
    x, y, psi = _integrate(p, psi0, h)
    dpsi = psi[-1] - psi0 - 2.0 * math.pi * spec.turning
    return np.array([x[-1], y[-1], 100.0 * dpsi, p.L - spec.length_m]), p.L


def close_loop(spec: CircuitSpec) -> tuple[_Design, FloatArray]:
    """Lengths and angles that close ``spec`` exactly; returns (design, final residual)."""
    d0 = _nominal(spec)
    free_s = [i for i, e in enumerate(spec.elements) if isinstance(e, Straight) and not e.fixed]
    free_t = [i for i, e in enumerate(spec.elements) if isinstance(e, Turn) and not e.fixed]
    x0 = np.concatenate([d0.lengths[free_s], d0.angles[free_t]])
    min_m = [e.min_m for e in spec.elements if isinstance(e, Straight) and not e.fixed]
    lo = np.concatenate([min_m, [a - 0.3 * abs(a) for a in d0.angles[free_t]]])
    hi = np.concatenate([[np.inf] * len(free_s), [a + 0.3 * abs(a) for a in d0.angles[free_t]]])
    lo = np.minimum(lo, x0 - 1e-9)
    hi = np.maximum(hi, x0 + 1e-9)
    sig = np.concatenate([[max(15.0, 0.2 * d0.lengths[i]) for i in free_s], [4.0] * len(free_t)])

    def design(v: FloatArray) -> _Design:
        lengths = d0.lengths.copy()
        angles = d0.angles.copy()
        lengths[free_s] = v[: len(free_s)]
        angles[free_t] = v[len(free_s) :]
        return _Design(lengths, angles)

    def jac(v: FloatArray, r: FloatArray, h: float) -> FloatArray:
        J = np.empty((r.size, v.size))
        for j in range(v.size):
            dv = np.zeros_like(v)
            dv[j] = 1e-5 * sig[j]
            J[:, j] = (_gap(spec, design(v + dv), h)[0] - r) / dv[j]
        return J

    # Sequential quadratic programming on: min |(v - x0) / sig|² s.t. closure(v) = 0, with
    # the bounds as an active set: each step is the minimum-change correction of the
    # linearised closure, variables that hit a bound are frozen there.
    v = x0.copy()
    free = np.ones(v.size, dtype=bool)
    for h, iters in ((0.5, 30), (_H, 6)):
        for _ in range(iters):
            r, _ = _gap(spec, design(v), h)
            J = jac(v, r, h)[:, free] * sig[free]
            e = (v - x0)[free] / sig[free]  # scaled distance from the design
            y = np.linalg.solve(J @ J.T, J @ e - r)
            step = sig[free] * (J.T @ y - e)
            v_new = v.copy()
            v_new[free] = v[free] + step
            hit = (v_new < lo) | (v_new > hi)
            v = np.clip(v_new, lo, hi)
            free &= ~hit
            if np.max(np.abs(r)) < 1e-10 and np.max(np.abs(step)) < 1e-9:
                break
    r, _ = _gap(spec, design(v), _H)
    return design(v), r


def _widths(spec: CircuitSpec, p: _Profile, s: FloatArray) -> FloatArray:
    """Total width [m] at s: per element, blended over ~60 m with a periodic moving average."""
    w_el = np.array([e.width_m or spec.width_m for e in spec.elements])
    i = np.clip(np.searchsorted(p.bounds, s, side="right") - 1, 0, len(spec.elements) - 1)
    w = w_el[i]
    n = max(1, round(60.0 / float(s[1] - s[0])))
    ker = np.ones(n) / n
    ext = np.concatenate([w[-n:], w, w[:n]])
    return np.convolve(ext, ker, mode="same")[n:-n]


def build(spec: CircuitSpec) -> Track:
    """The closed, resampled `Track` of ``spec`` (DESIGN §9)."""
    d, r = close_loop(spec)
    if np.max(np.abs(r)) > 1e-6:
        raise RuntimeError(f"{spec.name}: the loop does not close (residual {r})")
    p = _profile(spec.elements, d.lengths, d.angles)
    x, y, _ = _integrate(p, math.radians(spec.psi0_deg), _H)
    s = np.linspace(0.0, p.L, x.size)
    every = max(1, round(_OUT_DS / (s[1] - s[0])))
    idx = np.arange(0, x.size - 1, every)
    w = _widths(spec, p, s[idx])
    crossings = self_intersections(np.column_stack([x[idx], y[idx]])).shape[0]
    meta = {
        "title": spec.title,
        "corners": str(spec.corners),
        "turning": str(spec.turning),
        "crossings": str(crossings),
        "source": "authored by racing.track.authoring (python -m racing.track.authoring)",
        "facts": spec.facts,
        "corner_rule": "a stretch with |kappa| >= 1/400 1/m turning >= 10 deg (analysis.py)",
        "frenet": "file order is the driving direction; l and w_left are to the left",
    }
    return Track(
        x[idx],
        y[idx],
        0.5 * w,
        0.5 * w,
        name=spec.name,
        meta=meta,
        settings=TrackSettings(ds_m=_OUT_DS),
    )


# --------------------------------------------------------------------------- circuits
S = Straight
T = Turn

YAS_NORTH = CircuitSpec(
    name="yas_north",
    title="Yas Marina North (limitrace likeness)",
    length_m=3002.0,
    corners=8,
    turning=1,
    facts="3002 m, 8 corners, anticlockwise, long straight (paper S8.1, S10.4)",
    elements=(
        S(300.0, width_m=15.0),  # start line, half of the main straight
        T(90.0, 35.0, width_m=15.0),  # T1: heavy braking, slow left
        S(150.0),
        T(-40.0, 120.0),  # T2-T3: fast esses
        S(100.0),
        T(40.0, 150.0),
        S(200.0),
        T(110.0, 30.0, width_m=15.0),  # T4: slow left onto the back straight
        S(1000.0, min_m=900.0, width_m=15.0),  # the long straight (~70 m/s)
        T(70.0, 40.0),  # T5
        S(150.0, width_m=13.0),
        T(-60.0, 60.0, width_m=13.0),  # T6-T7: infield
        S(100.0, width_m=13.0),
        T(60.0, 50.0, width_m=13.0),
        S(80.0),
        T(90.0, 60.0),  # T8: onto the main straight
        S(300.0, width_m=15.0),
    ),
)

YAS_GP = CircuitSpec(
    name="yas_gp",
    title="Yas Marina Grand Prix (limitrace likeness)",
    length_m=5284.0,
    corners=16,
    turning=1,
    facts="5284 m, 16 corners, anticlockwise, hairpin onto a ~1.2 km back straight (S10.4)",
    elements=(
        S(400.0, width_m=16.0),  # main straight
        T(90.0, 40.0, width_m=15.0),  # T1
        S(150.0),
        T(-45.0, 150.0),  # T2-T3: fast esses
        S(40.0),
        T(45.0, 130.0),
        S(200.0),
        T(-90.0, 60.0),  # T4
        S(150.0),
        T(180.0, 22.0, width_m=15.0),  # T5: the hairpin
        S(1200.0, fixed=True, width_m=15.0),  # the back straight
        T(90.0, 45.0),  # T6
        S(200.0),
        T(-45.0, 80.0),  # T7-T8
        S(150.0),
        T(45.0, 60.0),
        S(600.0),  # the second straight
        T(90.0, 35.0),  # T9: into the marina
        S(150.0),
        T(-60.0, 50.0, width_m=13.0),  # T10-T11: chicane
        S(100.0, width_m=13.0),
        T(60.0, 60.0, width_m=13.0),
        S(150.0),
        T(45.0, 80.0),  # T12-T13
        S(120.0),
        T(-45.0, 60.0),
        S(200.0, width_m=13.0),  # under the hotel
        T(-90.0, 40.0, width_m=13.0),  # T14
        S(100.0, width_m=13.0),
        T(45.0, 40.0),  # T15-T16: onto the main straight
        S(150.0),
        T(45.0, 80.0),
        S(400.0, width_m=16.0),
    ),
)

AUTONODROME = CircuitSpec(
    name="autonodrome",
    title="Autonodrome-like circuit (limitrace design)",
    length_m=6117.0,
    corners=16,
    turning=-1,
    facts="6117 m, 16 corners (S10.4); layout and clockwise direction are limitrace's choice",
    elements=(
        S(500.0, width_m=16.0),  # main straight
        T(-90.0, 30.0, width_m=15.0),  # T1: slow right
        S(300.0),
        T(40.0, 100.0),  # T2-T3
        S(100.0),
        T(-60.0, 80.0),
        S(400.0),
        T(-70.0, 45.0, width_m=15.0),  # T4: onto the long straight
        S(1000.0, min_m=850.0, width_m=15.0),
        T(-45.0, 60.0),  # T5-T6: chicane
        S(80.0),
        T(45.0, 60.0),
        S(250.0),
        T(-90.0, 90.0),  # T7
        S(300.0),
        T(60.0, 70.0),  # T8
        S(150.0),
        T(-120.0, 35.0, width_m=15.0),  # T9: slow right
        S(500.0),
        T(-60.0, 200.0),  # T10: fast right
        S(300.0),
        T(75.0, 50.0, width_m=13.0),  # T11-T15: the twisty section
        S(150.0, width_m=13.0),
        T(-90.0, 40.0, width_m=13.0),
        S(200.0, width_m=13.0),
        T(60.0, 60.0, width_m=13.0),
        S(150.0, width_m=13.0),
        T(-45.0, 80.0, width_m=13.0),
        S(150.0),
        T(90.0, 45.0),
        S(150.0),
        T(-60.0, 120.0),  # T16: onto the main straight
        S(500.0, width_m=16.0),
    ),
)

SUZUKA = CircuitSpec(
    name="suzuka",
    title="Suzuka-like figure-8 (limitrace likeness)",
    length_m=5809.0,
    corners=18,
    turning=0,
    width_m=13.0,
    facts="5809 m, 18 corners, figure-8 with one crossover (a bridge) (S10.4)",
    elements=(
        S(400.0, width_m=15.0),  # main straight
        T(-60.0, 110.0, width_m=14.0),  # T1-T2: right, tightening
        S(60.0, width_m=14.0),
        T(-100.0, 55.0, width_m=14.0),
        S(120.0),
        T(50.0, 80.0, ramp_m=20.0, width_m=12.0),  # T3-T6: the S curves
        S(40.0, width_m=12.0),
        T(-60.0, 70.0, ramp_m=20.0, width_m=12.0),
        S(40.0, width_m=12.0),
        T(60.0, 70.0, ramp_m=20.0, width_m=12.0),
        S(40.0, width_m=12.0),
        T(-60.0, 80.0, ramp_m=20.0, width_m=12.0),
        S(60.0),
        T(100.0, 110.0),  # T7: Dunlop, long left
        S(250.0),
        T(-45.0, 90.0),  # T8-T9: Degner 1 and 2
        S(80.0),
        T(-80.0, 45.0),
        S(200.0),  # under the bridge
        T(-20.0, 250.0),  # T10: kink
        S(200.0),
        T(180.0, 18.0, width_m=14.0),  # T11: the hairpin
        S(150.0),
        T(-55.0, 200.0),  # T12: long fast right
        S(150.0),
        T(90.0, 80.0, width_m=14.0),  # T13-T14: Spoon, two apexes
        S(60.0, width_m=14.0),
        T(90.0, 100.0, width_m=14.0),
        S(900.0, width_m=14.0),  # the back straight, over the bridge
        T(60.0, 130.0, width_m=14.0),  # T15: 130R
        S(150.0),
        T(-100.0, 20.0),  # T16-T17: the chicane
        S(40.0),
        T(60.0, 25.0),
        S(150.0),
        T(-110.0, 80.0, width_m=14.0),  # T18: last curve
        S(300.0, width_m=15.0),
    ),
)

CIRCUITS: tuple[CircuitSpec, ...] = (YAS_NORTH, YAS_GP, AUTONODROME, SUZUKA)


# --------------------------------------------------------------------------- command line
def plot(tracks: Sequence[Track], path: Path) -> None:
    """Draw the circuits side by side (matplotlib, Agg backend) into ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection

    n = len(tracks)
    cols = 2 if n > 1 else 1
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(6.0 * cols, 5.0 * rows), squeeze=False)
    for ax, tr in zip(axes.ravel(), tracks, strict=False):
        st = track_stats(tr)
        le, ri = tr.left_edge(), tr.right_edge()
        quads = np.stack([le, np.roll(le, -1, 0), np.roll(ri, -1, 0), ri], axis=1)
        ax.add_collection(PolyCollection(list(quads), facecolor="0.8", edgecolor="none"))
        for e in (le, ri):
            ax.plot(*np.vstack([e, e[:1]]).T, color="0.25", lw=0.5)
        ax.plot(tr.x, tr.y, color="tab:blue", lw=0.5, ls=(0, (4, 3)))
        ax.annotate(
            "",
            xy=(tr.x[60 // 2], tr.y[60 // 2]),
            xytext=(tr.x[0], tr.y[0]),
            arrowprops={"arrowstyle": "-|>", "color": "tab:red", "lw": 1.2},
        )
        ax.plot([tr.x[0]], [tr.y[0]], "o", color="tab:red", ms=3)
        for k, c in enumerate(find_corners(tr), start=1):
            q = tr.interp(c.s_apex)
            off = -math.copysign(float(q.w_left) + 30.0, c.angle)  # outside of the turn
            lab = tr.to_cartesian(c.s_apex, off)
            ax.text(float(lab.x), float(lab.y), f"T{k}", fontsize=6, ha="center", va="center")
        ax.set_title(
            f"{tr.meta.get('title', tr.name)}\n{st.length:.0f} m, {st.corners} corners, "
            f"R_min {st.radius_min:.0f} m, longest straight {st.straight_max:.0f} m",
            fontsize=9,
        )
        ax.set_aspect("equal")
        ax.autoscale_view()
        ax.margins(0.06)
        ax.grid(True, lw=0.3)
        ax.tick_params(labelsize=7)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def stats_table(tracks: Sequence[Track], settings: CornerSettings | None = None) -> str:
    """The circuits table of ``docs/tracks.md`` (markdown)."""
    rows = [
        "| circuit | length [m] | corners | direction | min radius [m] | longest straight [m] "
        "| width [m] |",
        "|---|---|---|---|---|---|---|",
    ]
    direction = {1: "anticlockwise", -1: "clockwise", 0: "figure-8"}
    for tr in tracks:
        st: TrackStats = track_stats(tr, settings)
        rows.append(
            f"| {tr.name} | {st.length:.0f} | {st.corners} "
            f"| {direction.get(st.turning_number, str(st.turning_number))} "
            f"| {st.radius_min:.0f} | {st.straight_max:.0f} "
            f"| {st.width_min:.1f}–{st.width_max:.1f} |"
        )
    return "\n".join(rows)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m racing.track.authoring", description=__doc__)
    ap.add_argument("--out", type=Path, default=TRACKS_DIR, help="folder for the track files")
    ap.add_argument("--plot", type=Path, help="also draw the circuits into this PNG")
    ap.add_argument("--check", action="store_true", help="print the table, write nothing")
    ap.add_argument("--only", nargs="*", help="circuit names (default: all)")
    args = ap.parse_args(argv)
    specs = [c for c in CIRCUITS if not args.only or c.name in args.only]
    tracks = [build(c) for c in specs]
    if not args.check:
        args.out.mkdir(parents=True, exist_ok=True)
        for tr in tracks:
            write_track_csv(args.out / f"{tr.name}.csv", tr)
        # the table and the picture show the files as every user reads them
        tracks = [read_track_csv(args.out / f"{tr.name}.csv") for tr in tracks]
    if args.plot:
        plot(tracks, args.plot)
    sys.stdout.write(stats_table(tracks) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
