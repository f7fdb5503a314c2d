"""Closed-loop solve times of the tracking controllers (``docs/mpc_osqp.md``).

For each horizon H, step dt and lateral acceleration a_lat of the reference, drives the
single-track model (Euler, 5 ms) around a circuit with the named controller (registry:
``osqp_mpc`` or ``cilqr``) and prints solve time, iterations, convergence and tracking
error::

    python -m benchmarks.mpc_osqp [--seconds 40] [--track yas_north] [--controller cilqr]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from racing.control import make_controller
from racing.control.reference import Path, build_problem
from racing.sim.opponents import OpponentSettings, speed_profile
from racing.track import DEFAULT_TRACK, load_track
from racing.vehicle import Envelope, EnvelopeGrid, SingleTrackParams, step


def _bench_case(
    H: int, dt: float, a_lat: float, seconds: float, track_name: str, controller: str
) -> dict[str, float]:
    """Closed loop on a circuit: the single-track model (Euler, 5 ms) as the plant, the
    reference from :func:`racing.control.reference.build_problem` along the centerline at a
    speed profile of lateral acceleration ``a_lat``, under E_t = (8, 15, 15 m/s², c = 2)."""
    track = load_track(track_name)
    v = np.array(speed_profile(track, OpponentSettings(a_lat=a_lat, a_brake=a_lat, v_max=60.0)))
    a_x = np.gradient(0.5 * v**2, track.s)
    pts = np.column_stack(
        (np.zeros_like(v), track.x, track.y, track.psi, v, a_x, track.kappa, track.s, 0 * v)
    )
    path = Path.from_points(pts, track_length=track.L, closed=True)
    ones = np.ones(2)
    env = Envelope(EnvelopeGrid(np.array([0.0, 100.0]), 8 * ones, 15 * ones, 15 * ones, 2 * ones))
    p = SingleTrackParams.from_vehicle()
    ctrl = make_controller(controller, p)
    x = np.array([track.x[0], track.y[0], track.psi[0], v[0], 0.0, 0.0])
    u_prev, hint = np.zeros(2), None
    ms, its, conv, e_y = [], [], [], []
    for _ in range(round(seconds / dt)):
        prob, proj = build_problem(
            path, track, x, u_prev, env, H=H, dt=dt, wheelbase=p.l_f + p.l_r, hint=hint
        )
        hint = proj.index
        sol = ctrl.solve(prob)
        ms.append(sol.solve_ms)
        its.append(sol.iterations)
        conv.append(sol.converged)
        e_y.append(proj.e_y)
        u_prev = sol.u[0]
        for _ in range(round(dt / 0.005)):
            x = step(x, u_prev, p, 0.005)
    t, n = np.array(ms), np.array(its)
    return {
        "p50": float(np.percentile(t, 50)),
        "p95": float(np.percentile(t, 95)),
        "max": float(t.max()),
        "it50": float(np.percentile(n, 50)),
        "it95": float(np.percentile(n, 95)),
        "conv": float(np.mean(conv)),
        "ey": float(np.sqrt(np.mean(np.square(e_y)))),
    }


def main(argv: list[str] | None = None) -> int:
    """``python -m benchmarks.mpc_osqp [--seconds 40] [--track yas_north]
    [--controller osqp_mpc]``: closed-loop solve times (docs/mpc_osqp.md)."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.mpc_osqp", description=main.__doc__)
    ap.add_argument("--seconds", type=float, default=40.0, help="closed-loop time per case [s]")
    ap.add_argument("--track", default=DEFAULT_TRACK, help="circuit")
    ap.add_argument("--controller", default="osqp_mpc", help="cilqr | osqp_mpc (registry)")
    args = ap.parse_args(argv)
    lines = [
        "| H | dt [s] | a_lat [m/s²] | solve p50 / p95 / max [ms] | iterations p50 / p95 "
        "| converged | e_y rms [m] |",  # iterations: ADMM (osqp_mpc) or outer (cilqr)
        "|---|---|---|---|---|---|---|",
    ]
    for H, dt in ((20, 0.05), (25, 0.05), (30, 0.05), (20, 0.1), (30, 0.1)):
        for a_lat in (12.0, 15.0):
            r = _bench_case(H, dt, a_lat, args.seconds, args.track, args.controller)
            lines.append(
                f"| {H} | {dt} | {a_lat:.0f} | {r['p50']:.1f} / {r['p95']:.1f} / {r['max']:.1f} "
                f"| {r['it50']:.0f} / {r['it95']:.0f} | {100 * r['conv']:.0f} % | {r['ey']:.3f} |"
            )
            sys.stdout.write(lines[-1] + "\n")
            sys.stdout.flush()
    sys.stdout.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
