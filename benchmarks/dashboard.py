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
from dataclasses import dataclass
from typing import Any

import numpy as np

from benchmarks.report import (
    ReportSettings,
    format_table,
    progress_bar,
    update_doc_section,
    write_json,
)
from dashboard import OperatorDesk, SceneInfo, Store, create_app
from racing.planning import racing_line
from racing.track import DEFAULT_TRACK, load_track
from racing.vehicle import car_envelope
from schemas import Candidates, EgoState, GroundTruth, LidarScan, VehicleTruth
from services.fleet.observe import free_port
from services.harness.browser import CHROMIUM, launch_chromium
from services.harness.synthetic import H, K, fan_candidates
from services.runtime.settings import add_settings_args, settings_from_args

__all__ = ["DashboardBenchSettings", "add_arguments", "main"]

SPEED = 50.0  # [m/s] the synthetic car's speed along the racing line


@dataclass(frozen=True)
class DashboardBenchSettings(ReportSettings):
    seconds: float = 20.0  # [s] length of the run
    scene_hz: float = 10.0  # [Hz] scene redraw rate
    lidar: bool = False  # draw a 30k-point sweep at 10 Hz too
    browser: bool = True  # a headless chromium client on the page (--no-browser: none)

    def __post_init__(self) -> None:
        if not (self.seconds > 0 and self.scene_hz > 0):
            raise ValueError(
                f"--seconds and --scene-hz must be > 0, not {self.seconds}, {self.scene_hz}"
            )


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_settings_args(p, DashboardBenchSettings)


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


PRESSES = 10  # operator button presses timed on the page


def _presses(page: Any, published: list[float], *, n: int) -> list[float]:
    """Seconds from each press of Degradation / Emergency stop, as the page handled it (its
    ``lastClick``, wall clock), to the desk publishing the signed request: the page's
    fetch, the REST handler, signing."""
    page.fill("#token", "bench")
    out = []
    for i in range(n):
        before = len(published)
        page.click("#btn-degradation" if i % 2 == 0 else "#btn-estop")
        t_click = page.evaluate("Number(document.body.dataset.lastClick)") / 1000.0
        deadline = time.monotonic() + 5.0
        while len(published) == before and time.monotonic() < deadline:
            time.sleep(0.002)
        if len(published) > before:
            out.append(published[before] - t_click)
    return out


def main(args: argparse.Namespace) -> int:
    from dashboard.scene import Scene
    from services.nodes.world_model.http import HttpServer

    st = settings_from_args(DashboardBenchSettings, args)
    race = _Race()
    store = Store()
    info = SceneInfo()
    scene = Scene(store, info, port=free_port(), hz=st.scene_hz)
    scene.set_track(race.track, None)
    if st.lidar:
        scene.show_lidar.value = True
    frame_ms: list[float] = []
    update = scene.update

    def timed_update() -> None:
        t0 = time.perf_counter()
        update()
        frame_ms.append((time.perf_counter() - t0) * 1e3)

    scene.update = timed_update  # type: ignore[method-assign]
    published: list[float] = []  # time.time() of each operator request the desk publishes
    desk = OperatorDesk(
        "bench",
        "bench",
        now=time.monotonic,
        publish=lambda req, stamp: published.append(time.time()),
    )
    http_port = free_port()
    http = HttpServer(create_app(store, desk, info), "127.0.0.1", http_port).start()
    stop = threading.Event()
    handler = _feed(race, store, stop, st.lidar)
    browser_note = "no browser"
    pw = browser = page = None
    press_s: list[float] = []
    if st.browser and CHROMIUM.exists():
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
            while time.monotonic() - t_start < st.seconds:
                for path, xs in rest.items():
                    t0 = time.perf_counter()
                    client.get(path).raise_for_status()
                    xs.append(time.perf_counter() - t0)
                time.sleep(0.1)
                done = time.monotonic() - t_start
                progress_bar(done, st.seconds, f"{done:4.0f} / {st.seconds:.0f} s")
        print()
        rate = (info.frames - frames0) / (time.monotonic() - t_start)
        if page is not None:
            press_s = _presses(page, published, n=PRESSES)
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
        *(
            [["operator press → request", "ms", *(_pct(press_s, q) for q in (50, 95, 100))]]
            if press_s
            else []
        ),
    ]
    table = format_table(["what", "unit", "p50", "p95", "max"], rows)
    head = (
        f"{st.seconds:.0f} s, scene at {st.scene_hz:g} Hz: achieved **{rate:.1f} Hz** "
        f"({len(frame_ms)} redraws); {browser_note}; LiDAR {'on' if st.lidar else 'off'}."
    )
    print(head)
    print(table)
    metrics: dict[str, float] = {"scene_rate_hz": rate}
    for r in rows:
        name = r[0].replace("GET /api/", "get_").replace("store.", "").replace(" ", "_")
        name = name.replace("operator_press_→_request", "operator_press")
        unit = "us" if r[1] == "µs" else "ms"
        for q, v in zip(("p50", "p95", "max"), r[2:], strict=True):
            metrics[f"{name}_{q}_{unit}"] = v
    if st.json:
        write_json(st.json, metrics)
    if st.doc:
        update_doc_section(
            st.doc,
            "dashboard-lidar" if st.lidar else "dashboard",
            f"### Scene, store and API{' with LiDAR' if st.lidar else ''}\n\n"
            "`limitrace bench dashboard"
            + (" --lidar" if st.lidar else "")
            + f"` (also `python -m benchmarks.dashboard`):\n\n{head}\n\n{table}\n",
        )
    return 0


if __name__ == "__main__":
    from benchmarks.report import script

    sys.exit(script(add_arguments, main, __doc__))
