"""Dashboard benchmark: scene redraw cost and rate, store handler time, REST latency.

The dashboard's parts run as in the service — the :class:`~dashboard.Store`, the viser
:class:`~dashboard.scene.Scene` on its thread at ``--scene-hz`` and the REST API on uvicorn —
fed by a thread that publishes what a race produces: the ego car driving the Yas North
racing line at 100 Hz, four opponents at 50 Hz, 36 × 30 candidates with opponent futures at
10 Hz and (``--lidar``) a 30k-point sweep at 10 Hz. A headless chromium (when
``/usr/bin/chromium`` exists) opens the page, so the scene has a real client to send to and
the page polls the API as it would for an engineer.

Measured: the time of each scene redraw, the achieved redraw rate, the time each store
handler takes (what the node's bus executor would spend; it must not wait for the scene or
the HTTP readers) and the latency of ``GET /api/state`` and ``GET /api/scene`` while all of
it runs.
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from typing import Any

import numpy as np

from benchmarks.report import format_table, progress_bar, update_doc_section, write_json
from dashboard import OperatorDesk, SceneInfo, Store, create_app
from racing.planning import racing_line
from racing.track import DEFAULT_TRACK, Track, load_track
from racing.vehicle import car_envelope
from schemas import Candidates, EgoState, GroundTruth, LidarScan, VehicleTruth
from services.fleet.observe import free_port
from services.harness.browser import CHROMIUM, launch_chromium

__all__ = ["add_arguments", "fan_candidates", "main"]

K, H = 36, 30  # the planner's candidates × steps
SPEED = 50.0  # [m/s] the synthetic car's speed along the racing line


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seconds", type=float, default=20.0, help="[s] length of the run")
    p.add_argument("--scene-hz", type=float, default=10.0, help="[Hz] scene redraw rate")
    p.add_argument("--lidar", action="store_true", help="draw a 30k-point sweep at 10 Hz too")
    p.add_argument("--no-browser", action="store_true", help="no chromium client")
    p.add_argument("--json", default=None, help="write the summary here (flat JSON)")
    p.add_argument("--doc", default=None, help="update this Markdown file's dashboard section")


def fan_candidates(
    track: Track,
    s0: float,
    l0: float,
    v: float,
    t: float,
    *,
    score: np.ndarray,
    rejected: np.ndarray,
    futures: np.ndarray,
    planner: str,
) -> Candidates:
    """K × H candidates fanned ±4 m across the track from (s0, l0) [m] at speed v [m/s], the
    planner's shape; the best kept one is selected; ``futures`` (J, H+1, 2) [s, l]."""
    tt = 0.1 * np.arange(1, H + 1)
    s = s0 + v * tt
    pts = np.zeros((K, H, 9))
    for k in range(K):
        lk = l0 + (k / (K - 1) - 0.5) * 8.0 * tt / tt[-1]
        p = track.to_cartesian(s, lk)
        pts[k] = np.column_stack(
            [tt, p.x, p.y, p.psi, np.full(H, v), np.zeros(H), np.zeros(H), s, lk]
        )
    m = Candidates(
        points=pts, score=score, s_safety=score, s_speed=score, s_violation=np.zeros(K),
        rho_track=np.zeros(K), rho_opponent=np.zeros(K), eta_lim_max=np.full(K, 0.8),
        rejected=rejected, reasons=["track" if r else "" for r in rejected],
        selected=int(np.argmax(np.where(rejected, -np.inf, score))),
        opponent_futures=futures, planner=planner,
    )  # fmt: skip
    m.header.stamp = t
    return m


class _Race:
    """Messages of a car driving the racing line with four opponents ahead of it."""

    def __init__(self, seed: int = 0) -> None:
        self.track = load_track(DEFAULT_TRACK)
        line = racing_line(self.track, car_envelope())
        self.s_line = np.asarray(line.s, dtype=np.float64)
        self.l_line = np.asarray(line.l, dtype=np.float64)
        self.rng = np.random.default_rng(seed)
        self.L = self.track.L

    def _pose(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        l = np.interp(np.mod(s, self.L), self.s_line, self.l_line, period=self.L)  # noqa: E741
        p = self.track.to_cartesian(s, l)
        return np.asarray(p.x), np.asarray(p.y), np.asarray(p.psi)

    def ego(self, t: float) -> EgoState:
        x, y, psi = self._pose(np.array([SPEED * t]))
        m = EgoState(
            x=float(x[0]), y=float(y[0]), psi=float(psi[0]), vx=SPEED, vy=0.0, r=0.0,
            a_x=float(self.rng.normal(0, 3)), a_y=float(self.rng.normal(0, 8)),
            s=SPEED * t % self.L, l=0.0, cov=np.eye(6),
        )  # fmt: skip
        m.header.stamp = t
        return m

    def truth(self, t: float) -> GroundTruth:
        s = SPEED * t + np.array([0.0, 30.0, 55.0, 80.0, 120.0])
        x, y, psi = self._pose(s)
        cars = [
            VehicleTruth(id=i, x=x[i], y=y[i], psi=psi[i], vx=SPEED, vy=0.0, r=0.0)
            for i in range(5)
        ]
        m = GroundTruth(ego=cars[0], opponents=cars[1:])
        m.header.stamp = t
        return m

    def candidates(self, t: float) -> Candidates:
        score = self.rng.normal(size=K)
        fut = np.stack(
            [
                np.column_stack([SPEED * t + d + SPEED * 0.1 * np.arange(H + 1), np.zeros(H + 1)])
                for d in (30.0, 55.0, 80.0, 120.0)
            ]
        )
        return fan_candidates(
            self.track, SPEED * t, 0.0, SPEED, t,
            score=score, rejected=self.rng.random(K) < 0.2, futures=fut, planner="bench",
        )  # fmt: skip

    def lidar(self, t: float) -> LidarScan:
        pts = self.rng.uniform(-60, 60, size=(30_000, 4)).astype(np.float32)
        pts[:, 2] = self.rng.uniform(-1.5, 0.5, 30_000)
        return LidarScan(t_meas=t, points=pts, mount=np.array([1.0, 0.0, 1.5, 0.0]))


def _timed(fn: Any, times: list[float]) -> Any:
    def wrapped(msg: Any) -> None:
        t0 = time.perf_counter()
        fn(msg)
        times.append(time.perf_counter() - t0)

    return wrapped


def _feed(race: _Race, store: Store, stop: threading.Event, lidar: bool) -> dict[str, list[float]]:
    """Publish at the fleet's rates (bus time = wall time since start); time each handler."""
    times: dict[str, list[float]] = {"ego": [], "truth": [], "candidates": [], "lidar": []}
    on = {
        "ego": _timed(store.on_ego, times["ego"]),
        "truth": _timed(store.on_truth, times["truth"]),
        "candidates": _timed(store.on_candidates, times["candidates"]),
        "lidar": _timed(store.on_lidar, times["lidar"]),
    }

    def run() -> None:
        t0 = time.monotonic()
        k = 0
        while not stop.is_set():
            t = 0.01 * k
            on["ego"](race.ego(t))
            if k % 2 == 0:
                on["truth"](race.truth(t))
            if k % 10 == 0:
                on["candidates"](race.candidates(t))
                if lidar:
                    on["lidar"](race.lidar(t))
            k += 1
            time.sleep(max(0.0, t0 + 0.01 * k - time.monotonic()))

    threading.Thread(target=run, name="feed", daemon=True).start()
    return times


def _pct(xs: list[float], q: float) -> float:
    return float(np.percentile(xs, q)) * 1e3 if xs else math.nan


def main(args: argparse.Namespace) -> int:
    from dashboard.scene import Scene
    from services.nodes.world_model.http import HttpServer

    race = _Race()
    store = Store()
    info = SceneInfo()
    scene = Scene(store, info, port=free_port(), hz=args.scene_hz)
    scene.set_track(race.track, None)
    if args.lidar:
        scene.show_lidar.value = True
    frame_ms: list[float] = []
    update = scene.update

    def timed_update() -> None:
        t0 = time.perf_counter()
        update()
        frame_ms.append((time.perf_counter() - t0) * 1e3)

    scene.update = timed_update  # type: ignore[method-assign]
    desk = OperatorDesk("bench", "bench", now=time.monotonic, publish=lambda req, stamp: None)
    http_port = free_port()
    http = HttpServer(create_app(store, desk, info), "127.0.0.1", http_port).start()
    stop = threading.Event()
    handler = _feed(race, store, stop, args.lidar)
    browser_note = "no browser"
    pw = browser = None
    if not args.no_browser and CHROMIUM.exists():
        from playwright.sync_api import sync_playwright

        pw = sync_playwright().start()
        browser = launch_chromium(pw)
        page = browser.new_page(viewport={"width": 1500, "height": 900})
        page.goto(f"http://127.0.0.1:{http_port}/")
        browser_note = "headless chromium on the page (software WebGL)"
    import httpx

    rest: dict[str, list[float]] = {"/api/state": [], "/api/scene": []}
    try:
        scene.start()
        time.sleep(2.0)  # warm-up: the first frames carry the static geometry
        frame_ms.clear()
        for v in handler.values():
            v.clear()
        frames0, t_start = info.frames, time.monotonic()
        with httpx.Client(base_url=f"http://127.0.0.1:{http_port}") as client:
            while time.monotonic() - t_start < args.seconds:
                for path, xs in rest.items():
                    t0 = time.perf_counter()
                    client.get(path).raise_for_status()
                    xs.append(time.perf_counter() - t0)
                time.sleep(0.1)
                done = time.monotonic() - t_start
                progress_bar(done, args.seconds, f"{done:4.0f} / {args.seconds:.0f} s")
        print()
        rate = (info.frames - frames0) / (time.monotonic() - t_start)
    finally:
        stop.set()
        if browser is not None:
            browser.close()
        if pw is not None:
            pw.stop()
        http.stop()
        scene.stop()

    rows = [
        ["scene redraw", "ms", *(_pct([x / 1e3 for x in frame_ms], q) for q in (50, 95, 100))],
        *(
            [f"store.on_{name}", "µs", *(1e3 * _pct(xs, q) for q in (50, 95, 100))]
            for name, xs in handler.items()
            if xs
        ),
        *([f"GET {p}", "ms", *(_pct(xs, q) for q in (50, 95, 100))] for p, xs in rest.items()),
    ]
    table = format_table(["what", "unit", "p50", "p95", "max"], rows)
    head = (
        f"{args.seconds:.0f} s, scene at {args.scene_hz:g} Hz: achieved **{rate:.1f} Hz** "
        f"({len(frame_ms)} redraws); {browser_note}; LiDAR {'on' if args.lidar else 'off'}."
    )
    print(head)
    print(table)
    metrics: dict[str, float] = {"scene_rate_hz": rate}
    for r in rows:
        name = r[0].replace("GET /api/", "get_").replace("store.", "").replace(" ", "_")
        unit = "us" if r[1] == "µs" else "ms"
        for q, v in zip(("p50", "p95", "max"), r[2:], strict=True):
            metrics[f"{name}_{q}_{unit}"] = v
    if args.json:
        write_json(args.json, metrics)
    if args.doc:
        update_doc_section(
            args.doc,
            "dashboard-lidar" if args.lidar else "dashboard",
            f"### Scene, store and API{' with LiDAR' if args.lidar else ''}\n\n"
            "`limitrace bench dashboard"
            + (" --lidar" if args.lidar else "")
            + f"` (also `python -m benchmarks.dashboard`):\n\n{head}\n\n{table}\n",
        )
    return 0


if __name__ == "__main__":
    from benchmarks.report import script

    sys.exit(script(add_arguments, main, __doc__))
