"""The dashboard service: options, the node on LocalBus beside the safety monitor, and the
page in headless chromium (playwright) with a real fleet over Zenoh."""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from racing.safety import SafetySettings
from racing.track import load_track
from schemas import Candidates, EgoState, Mode, SafetyMode, decode, encode, key
from services.harness.browser import CHROMIUM, launch_chromium
from services.harness.synthetic import fan_candidates
from services.nodes.dashboard import DashboardNode, DashboardSettings, parser
from services.nodes.safety_monitor import SafetyMonitorNode, SafetyServiceSettings
from services.runtime import LocalBus, Node
from services.runtime.settings import settings_from_args
from tests.conftest import REPO, free_port

TOKEN = "dashboard-fleet-token"
SCREENSHOT = REPO / "docs" / "img" / "dashboard.png"


def test_cli_options() -> None:
    a = parser().parse_args(["--http-port", "9000", "--viser-port", "0", "--operator", "bob"])
    assert (a.http_port, a.viser_port, a.operator, a.http_host) == (9000, 0, "bob", "127.0.0.1")
    with pytest.raises(ValueError):
        DashboardSettings(http_port=70000)
    with pytest.raises(ValueError):
        DashboardSettings(scene_hz=0.1)
    a = parser().parse_args(["--cors-origins", "https://pit.example", "--http-post-hz", "5"])
    st = settings_from_args(DashboardSettings, a)
    g = st.http_guard()
    assert g.cors_origins == ("https://pit.example",) and g.post_hz == 5.0
    assert DashboardSettings().http_guard().cors_origins == ()  # CORS closed by default
    for bad in ({"cors_origins": ("*",)}, {"http_post_burst": 0}, {"http_max_body_kib": 0}):
        with pytest.raises(ValueError):
            DashboardSettings(**bad)  # type: ignore[arg-type]


def test_the_rest_api_is_served_behind_the_guards() -> None:
    """The app as ``on_start`` serves it (``HttpServer`` with the settings' guard): bodies
    over 64 KiB are 413, POSTs past the burst of 40 are 429 with Retry-After (the fake clock
    stands still), reads are not limited, and a cross-origin preflight gets no CORS header."""
    from fastapi.testclient import TestClient

    from dashboard import OperatorDesk, Store, create_app
    from services.runtime.http_guard import protect

    sent: list[Any] = []
    desk = OperatorDesk(TOKEN, "op", now=lambda: 1.0, publish=lambda r, t: sent.append(r))
    app = protect(create_app(Store(), desk), DashboardSettings().http_guard(), clock=lambda: 5.0)
    c = TestClient(app)
    bearer = {"Authorization": f"Bearer {TOKEN}"}
    big = c.post("/api/safety/mode", content=b" " * (64 * 1024 + 1), headers=bearer)
    assert big.status_code == 413 and sent == []
    codes = [
        c.post("/api/safety/mode", json={"mode": "degradation"}, headers=bearer).status_code
        for _ in range(39)  # the 413 took the first token
    ]
    assert codes == [202] * 39 and len(sent) == 39
    r = c.post("/api/safety/mode", json={"mode": "emergency_stop"}, headers=bearer)
    assert r.status_code == 429 and int(r.headers["retry-after"]) >= 1 and len(sent) == 39
    assert c.get("/api/state").status_code == 200
    pre = c.options(
        "/api/safety/mode",
        headers={"Origin": "https://evil.example", "Access-Control-Request-Method": "POST"},
    )
    assert "access-control-allow-origin" not in pre.headers and pre.status_code < 500


def test_without_a_token_one_is_made(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("LIMITRACE_TOKEN", raising=False)
    a = DashboardNode(DashboardSettings(http_port=0, viser_port=0))
    b = DashboardNode(DashboardSettings(http_port=0, viser_port=0))
    assert len(a.desk.token) >= 20 and a.desk.token != b.desk.token
    monkeypatch.setenv("LIMITRACE_TOKEN", "from-env")
    assert DashboardNode(DashboardSettings(http_port=0, viser_port=0)).desk.token == "from-env"


class _Feed(Node):
    name = "feed"

    def __init__(self) -> None:
        super().__init__()
        self.ego = self.publisher("state/ego")
        self.modes: list[SafetyMode] = []
        self.subscribe("safety/mode", self.modes.append)


def test_on_localbus_the_store_fills_and_requests_reach_the_monitor() -> None:
    """The node's handlers feed the store; a request the desk signs is accepted by the real
    monitor node (same token), one signed with another token is refused."""
    bus = LocalBus()
    monitor = bus.add(SafetyMonitorNode(SafetyServiceSettings(), SafetySettings(), token=TOKEN))
    dash = bus.add(DashboardNode(DashboardSettings(http_port=0, viser_port=0), token=TOKEN))
    rogue = bus.add(
        DashboardNode(DashboardSettings(http_port=0, viser_port=0, operator="x"), token="other")
    )
    feed = bus.add(_Feed())
    for i in range(20):
        bus.call_at(
            0.05 * i,
            lambda: feed.ego.put(
                EgoState(x=1.0, y=2.0, psi=0.0, vx=30.0, vy=0.0, r=0.0, cov=np.eye(6))
            ),
        )
    bus.run_until(1.0)
    s = dash.store.snapshot()
    assert s.ego is not None and s.ego.vx == 30.0 and len(s.traces) >= 5
    assert s.mode is not None and s.mode.mode == Mode.emergency_stop  # no sensors: not armed
    bus.call_at(1.0, lambda: dash.desk.request("degradation", "test"))
    bus.call_at(1.0, lambda: rogue.desk.request("degradation", "rogue"))
    bus.run_until(1.2)
    assert monitor.monitor.requests_refused == 1  # type: ignore[attr-defined]
    assert feed.modes[-1].operator == Mode.degradation
    assert dash.store.snapshot().mode.operator == Mode.degradation  # type: ignore[union-attr]


# ---- the browser test --------------------------------------------------------------------------
class _Bus:
    """A test-side Zenoh session: records safety/mode with its wall arrival time."""

    def __init__(self, endpoint: str) -> None:
        import zenoh

        from services.runtime import ZenohSettings, zenoh_config

        self.session = zenoh.open(zenoh_config(ZenohSettings(connect=(endpoint,))))
        self.modes: list[tuple[float, SafetyMode]] = []
        self.lock = threading.Lock()
        self.sub = self.session.declare_subscriber(key("safety/mode"), self._on_mode)
        self.candidates = self.session.declare_publisher(key("plan/candidates"))

    def _on_mode(self, sample: Any) -> None:
        msg = decode(bytes(sample.payload.to_bytes()), SafetyMode)
        with self.lock:
            self.modes.append((time.time(), msg))  # wall clock, comparable with the page's

    def mode(self) -> Mode | None:
        with self.lock:
            return self.modes[-1][1].mode if self.modes else None

    def first(self, mode: Mode, after: float) -> SafetyMode | None:
        """The first safety/mode after ``after`` that carries the operator's ``mode`` and is at
        least that conservative (the automatic checks may demand more on a busy machine)."""
        with self.lock:
            return next(
                (m for w, m in self.modes if w >= after and m.operator == mode and m.mode >= mode),
                None,
            )

    def operator_after(self, after: float) -> set[Mode | None]:
        with self.lock:
            return {m.operator for w, m in self.modes if w >= after}

    def close(self) -> None:
        self.sub.undeclare()
        self.candidates.undeclare()
        self.session.close()


def _wait(cond: Any, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def _candidates_ahead(ego: EgoState, track: Any, t: float) -> Candidates:
    """36 candidates fanned out across the track ahead of the car (the planner's shape), the
    first 6 rejected, #20 the best; one opponent future 30 m ahead."""
    here = track.to_frenet_point(ego.x, ego.y)  # the estimate's s, l need not be set
    v = max(ego.vx, 10.0)
    fut_s = here.s + 30.0 + 0.9 * v * 0.1 * np.arange(31)
    return fan_candidates(
        track,
        here.s,
        here.l,
        v,
        t,
        score=-np.abs(np.arange(36) - 20.0),
        rejected=np.arange(36) < 6,
        futures=np.stack([np.column_stack([fut_s, np.full(31, 2.0)])]),
        planner="synthetic",
    )


@pytest.fixture
def fleet(router_endpoint: str, tmp_path: Path) -> Iterator[dict[str, Any]]:
    """sim_bridge, localizer, controller and safety_monitor as processes; the dashboard node
    in this process on a ZenohBus thread (so the test can read its scene)."""
    from services.harness.processes import PRACTICE, ProcessFleet
    from services.runtime import ZenohBus, ZenohSettings

    # compose's commands; no planner here, so the controller follows the racing line
    args = {
        "sim_bridge": PRACTICE,
        "localizer": [f"--timeout-{s}=1.0" for s in ("imu", "gnss", "lidar", "wheels", "kis")],
        "world_model": ["--http-port", "0"],  # wm/envelope: E_t and E0 in the envelope panel
        "controller": ["--reference", "raceline"],
        # generous timeouts: this test is about the dashboard, and on a busy machine the
        # processes' sensors and outputs arrive late (the monitor's own tests check them)
        "safety_monitor": [
            "--no-expect-planner",
            *(f"--timeout-{s}-s=1.0" for s in ("imu", "gnss", "lidar", "wheels", "kis")),
            "--timeout-residuals-s=1.0",
            "--fleet-timeout-s=2.0",
        ],
    }
    procs = ProcessFleet(
        args,
        router_endpoint=router_endpoint,
        log_dir=tmp_path,
        env={**os.environ, "LIMITRACE_TOKEN": TOKEN},
    )
    settings = DashboardSettings(http_port=free_port(), viser_port=free_port())
    node = DashboardNode(settings, token=TOKEN)
    zbus = ZenohBus(ZenohSettings(connect=(router_endpoint,)))
    stop = threading.Event()
    runner = threading.Thread(target=zbus.run, args=(node, stop), daemon=True)
    runner.start()
    obs = _Bus(router_endpoint)
    try:
        yield {
            "node": node,
            "obs": obs,
            "url": f"http://127.0.0.1:{settings.http_port}",
            "procs": procs.procs,
            "logs": tmp_path,
        }
    finally:
        obs.close()
        stop.set()
        runner.join(timeout=10)
        zbus.close()
        procs.stop()


@pytest.mark.fleet
@pytest.mark.browser
@pytest.mark.slow
def test_the_page_in_chromium_shows_the_fleet_and_switches_the_mode(
    fleet: dict[str, Any],
) -> None:
    if not CHROMIUM.exists():
        pytest.skip("no Debian chromium at /usr/bin/chromium (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    node: DashboardNode = fleet["node"]
    obs: _Bus = fleet["obs"]
    url: str = fleet["url"]
    logs: Path = fleet["logs"]

    def why() -> str:
        return "; ".join(f"{p.name}: {p.read_text()[-300:]}" for p in logs.glob("*.log"))

    _wait(lambda: obs.mode() == Mode.normal, 90, f"the monitor in Normal ({obs.mode()}) {why()}")
    track = load_track("yas_north")

    def publish_candidates() -> None:
        ego = node.store.snapshot().ego
        assert ego is not None
        obs.candidates.put(encode(_candidates_ahead(ego, track, ego.header.stamp)))

    with sync_playwright() as pw:
        browser = launch_chromium(pw)
        try:
            page = browser.new_page(viewport={"width": 1500, "height": 900})
            page.goto(url + "/")
            page.wait_for_function("document.getElementById('mode').dataset.mode", timeout=30_000)
            # the page and the scene receive candidates: published until they are drawn, as
            # the first ones may go out before the router has matched the dashboard's subscriber
            drawn = "Number(document.getElementById('candidates-count').dataset.drawn) >= 1"
            deadline = time.monotonic() + 30
            while not page.evaluate(drawn):
                assert time.monotonic() < deadline, "no candidates drawn in 30 s"
                publish_candidates()
                page.wait_for_timeout(300)
            assert node.scene_info.candidates_drawn >= 1
            assert "candidates 36 (6 rejected)" in page.inner_text("#candidates-count")
            assert page.eval_on_selector("#scene", "e => e.src").endswith(
                f":{node.scene_info.port}/"
            )
            assert page.inner_text("#services").count("1.") >= 1  # versions shown
            # the screenshot for the README, with the scene drawn around the car, preferably
            # in Normal (a busy machine may have the monitor stop the car for late sensors)
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline and obs.mode() != Mode.normal:
                time.sleep(0.2)
            # viser's "software WebGL" notice (headless chromium has no GPU) would cover the
            # scene in the picture
            for frame in page.frames:
                if frame.url.endswith(f":{node.scene_info.port}/"):
                    frame.add_style_tag(content=".mantine-Notification-root{display:none}")
            # fresh candidates for the moving car, as the planner would send them at 10 Hz
            for _ in range(8):
                publish_candidates()
                page.wait_for_timeout(200)
            SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(SCREENSHOT))

            # without the token: refused (401), no operator request reaches safety/mode
            page.fill("#token", "")
            t0 = time.time()
            page.click("#btn-estop")
            page.wait_for_function(
                "document.getElementById('request-status').dataset.last === '401'",
                timeout=5_000,
            )
            time.sleep(0.5)
            assert obs.operator_after(t0) == {None}  # no operator request took effect
            assert node.desk.sent == []

            # with the token: Degradation, then Emergency stop, each taken by the monitor and
            # on the bus as the mode, in that order (how fast is `limitrace bench dashboard`'s
            # "operator press → request"; a busy machine decides nothing here). The scene is
            # unloaded first: headless chromium renders viser's WebGL in software on the same
            # two cores as the fleet, which a race engineer's browser does not.
            page.eval_on_selector("#scene", "e => { e.src = 'about:blank'; }")
            page.fill("#token", TOKEN)
            for button, mode in (
                ("#btn-degradation", Mode.degradation),
                ("#btn-estop", Mode.emergency_stop),
            ):
                # from the press as the page handled it (its wall clock, like time.time() below):
                # page.click itself first waits for the button to be "stable", which takes
                # seconds while chromium repaints the viser scene in software
                page.click(button)
                t_click = page.evaluate("Number(document.body.dataset.lastClick)") / 1000.0
                _wait(lambda m=mode, t=t_click: obs.first(m, t) is not None, 10, mode.name)
                msg = obs.first(mode, t_click)
                assert msg is not None and msg.source in ("operator", "both"), msg
            page.wait_for_function(
                "document.getElementById('mode').dataset.mode === 'emergency_stop'", timeout=5_000
            )
        finally:
            browser.close()
    assert [r.mode for r in node.desk.sent] == [Mode.degradation, Mode.emergency_stop]
