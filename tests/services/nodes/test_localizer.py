"""The localizer node: on LocalBus in closed loop, and over real Zenoh beside the sim."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from typing import Any

import numpy as np
import pytest

from schemas import (
    EgoState,
    Episode,
    GroundTruth,
    Residuals,
    TrackedObjects,
    decode,
    key,
)
from services.nodes.localizer import parser
from tests.services.runtime.test_zenoh_bus import alive, wait_for


def test_cli_options() -> None:
    args = parser().parse_args(["--residuals-hz", "20", "--huber-delta", "2.5", "--form", "full"])
    assert args.residuals_hz == 20 and args.huber_delta == 2.5 and args.form == "full"


@pytest.mark.fleet
def test_localizer_and_perception_over_zenoh(router_endpoint: str, client_session: Any) -> None:
    egos: list[EgoState] = []
    truths: list[GroundTruth] = []
    residuals: list[Residuals] = []
    episodes: list[Episode] = []
    objects: list[TrackedObjects] = []
    lock = threading.Lock()

    def cb(cls: type, sink: Any) -> Any:
        def f(sample: Any) -> None:
            with lock:
                sink(decode(bytes(sample.payload.to_bytes()), cls))

        return f

    subs = [
        client_session.declare_subscriber(key("state/ego"), cb(EgoState, egos.append)),
        client_session.declare_subscriber(key("sim/ground_truth"), cb(GroundTruth, truths.append)),
        client_session.declare_subscriber(key("state/residuals"), cb(Residuals, residuals.append)),
        client_session.declare_subscriber(key("sim/episode"), cb(Episode, episodes.append)),
        client_session.declare_subscriber(key("state/objects"), cb(TrackedObjects, objects.append)),
    ]

    def current() -> tuple[float, list[EgoState], list[GroundTruth]]:
        """The latest episode's start [s, sim clock], its estimates from 1 s on and its truth.

        A new episode places the car elsewhere and the localizer starts again. The sim clock
        runs on over episodes, so the split is by stamp: Zenoh keeps no order across topics,
        and a tag taken at arrival files a message sent just before a new episode's
        ``sim/episode`` under the old one."""
        with lock:
            start = episodes[-1].header.stamp - episodes[-1].t if episodes else 0.0
            est = [e for e in egos if e.valid and e.header.stamp > start + 1.0]
            return start, est, [m for m in truths if m.header.stamp >= start]

    def settled_window() -> tuple[list[EgoState], list[GroundTruth]] | None:
        """1.5 s of settled estimates inside one episode, confirmed after a delivery margin
        (a ``sim/episode`` announcing a new episode may trail that episode's first samples)."""
        start, est, tru = current()
        if len(est) <= 150:
            return None
        time.sleep(0.5)
        if current()[0] != start:
            return None
        return est[-200:], tru

    common = ["--connect", router_endpoint]
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "services", "run", name, *common, *extra],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for name, extra in (
            ("sim_bridge", ["--scenario-seed", "3", "--truth-hz", "200"]),
            ("localizer", []),
            ("perception", []),  # on the localizer's estimate
        )
    ]
    try:
        wait_for(lambda: alive(client_session, "localizer"), 30, "the localizer's token")
        est, tru = wait_for(settled_window, 60, "1.5 s of settled estimates inside one episode")
        tru = sorted(tru, key=lambda m: m.header.stamp)
        with lock:
            last_res = residuals[-1]
        # the truth's stamps come from the sim's clock, the estimate's from the IMU samples:
        # compare at the estimate's stamps, interpolating the truth (200 Hz)
        t_true = np.array([m.header.stamp for m in tru])
        t_est = np.array([e.header.stamp for e in est])
        inside = (t_est >= t_true[0]) & (t_est <= t_true[-1])
        assert inside.sum() > 100
        x = np.interp(t_est, t_true, [m.ego.x for m in tru])
        y = np.interp(t_est, t_true, [m.ego.y for m in tru])
        err = np.hypot(x - [e.x for e in est], y - [e.y for e in est])[inside]
        # the bulk, not the worst sample: on a quiet machine the error stays under 4 cm
        # (max); a starved one (the suite beside a benchmark) delays sensor samples: the
        # worst of 200 estimates reached 0.35 m once, and beside three CPU hogs the median
        # stayed at 1 cm and p90 under 0.1 m
        p50, p90 = np.percentile(err, [50, 90])
        assert p50 < 0.05 and p90 < 0.3, f"position error p50 {p50:.3f} m, p90 {p90:.3f} m"
        assert last_res.availability.imu and last_res.availability.gnss
        assert any(e.s > 0 for e in est)  # Frenet from the sim/track queryable
        wait_for(lambda: len(objects) > 5, 20, "state/objects from the perception service")
    finally:
        for s in subs:
            s.undeclare()
        for p in procs:
            p.send_signal(signal.SIGTERM)
        outs = [p.communicate(timeout=15)[0] for p in procs]
    assert all(p.returncode == 0 for p in procs), outs


def test_state_ego_goes_out_at_ego_hz_on_the_imu_grid() -> None:
    """Every IMU sample is fused; state/ego goes out at ``ego_hz`` (50 Hz of 100 Hz IMU)."""
    from racing.estimation import LocalizerSettings
    from services.nodes.localizer import LocalizerNode, LocalizerServiceSettings
    from services.nodes.sim_bridge import SimBridge, SimBridgeSettings
    from services.runtime import LocalBus, Node

    class Stamps(Node):
        name = "stamps"
        exclusive = False

        def __init__(self) -> None:
            super().__init__()
            self.t: list[float] = []
            self.subscribe("state/ego", lambda m: self.t.append(m.header.stamp))

    bus = LocalBus(seed=1)
    bus.add(SimBridge(SimBridgeSettings(mode="practice", point_clouds=False)))
    loc = bus.add(LocalizerNode(LocalizerServiceSettings(ego_hz=50.0), LocalizerSettings()))
    rec = bus.add(Stamps())
    bus.run_until(4.0)
    gaps = np.diff(rec.t)
    assert len(rec.t) > 125 and np.allclose(gaps, 0.02, atol=1e-6)
    assert len(loc.update_ms) > 1.9 * len(rec.t)  # each IMU sample fused, every 2nd sent
    with pytest.raises(ValueError, match="ego_hz"):
        LocalizerServiceSettings(ego_hz=1.0)
