"""Hot swap on a real fleet (``limitrace up`` of a compose file with a controller swap slot,
processes over Zenoh): a swap while the car drives, a version that fails to start (the old one
stays active), killing the active instance (the safety reaction); and the swap protocol's
pieces (signatures, versions, the consumer replay the hot-swap benchmark uses)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from racing.safety import NonceMemory
from schemas import Mode, SafetyMode, SwapRequest, decode, key
from services.fleet.observe import wait_listening
from services.fleet.swap import (
    MAX_AGE_S,
    FleetWatch,
    ask_launcher,
    matches_version,
    output_topics,
    sign_swap,
    signed_request,
    variant_of,
    verify_swap,
)
from services.harness.swap_watch import Observer, analyse
from tests.conftest import REPO, free_port

TOKEN = "swap-test-token"


# ---- protocol pieces ---------------------------------------------------------------------
def test_a_request_is_refused_unsigned_stale_or_replayed() -> None:
    seen = NonceMemory(MAX_AGE_S)
    req = signed_request("controller", "osqp_mpc", TOKEN, operator="t", timeout_s=5.0)
    assert verify_swap(req, TOKEN, req.wall_stamp + 1.0, seen) == ""
    assert "used before" in verify_swap(req, TOKEN, req.wall_stamp + 1.0, seen)
    other = signed_request("controller", "osqp_mpc", "other", operator="t", timeout_s=5.0)
    assert "signature" in verify_swap(other, TOKEN, other.wall_stamp, seen)
    assert "old" in verify_swap(
        signed_request("planner", "rule", TOKEN, operator="t", timeout_s=5.0),
        TOKEN,
        time.time() + 120.0,
        seen,
    )
    forged = SwapRequest(**{**req.model_dump(exclude={"header"}), "to": "bogus", "nonce": "n2"})
    assert "signature" in verify_swap(forged, TOKEN, req.wall_stamp, seen)
    assert "no operator token" in verify_swap(req, "", req.wall_stamp, seen)
    assert sign_swap("a", "b", "c", "d", 1.0, TOKEN) != sign_swap("a", "b", "c", "d", 2.0, TOKEN)


def test_versions_and_outputs() -> None:
    assert matches_version("0.1.0+osqp_mpc", "osqp_mpc")
    assert matches_version("0.1.0+osqp_mpc", "controller@0.1.0+osqp_mpc")
    assert not matches_version("0.1.0+cilqr", "osqp_mpc")
    for to in ("osqp_mpc", "0.1.0+osqp_mpc", "controller@0.1.0+osqp_mpc"):
        assert variant_of(to) == "osqp_mpc"
    assert set(output_topics("controller")) == {"control/command", "control/diagnostics"}
    assert "plan/trajectory" in output_topics("planner")


# ---- the fleet ----------------------------------------------------------------------------
COMPOSE = """
services:
  router:
    image: eclipse/zenoh
    x-limitrace: {{role: router, port: 7447}}
  sim_bridge:
    command: ["limitrace", "run", "sim_bridge", "--mode", "practice", "--no-point-clouds",
              "--truth-hz", "50", "--wait-for-driver"]
    restart: on-failure
  localizer:
    command: ["limitrace", "run", "localizer"]
    restart: on-failure
  controller:
    command: ["limitrace", "run", "controller", "--controller", "${{LIMITRACE_CONTROLLER:-cilqr}}",
              "--reference", "raceline", "--state-source", "estimate"]
    restart: on-failure
    environment: {{LIMITRACE_INSTANCE: first}}  # the kill test finds its process by it
    x-limitrace: {{variant_env: LIMITRACE_CONTROLLER}}
  controller_b:
    command: ["limitrace", "run", "controller", "--controller",
              "${{LIMITRACE_CONTROLLER_B:-osqp_mpc}}",
              "--reference", "raceline", "--state-source", "estimate"]
    restart: on-failure
    profiles: ["swap"]
    environment: {{LIMITRACE_STANDBY: "1"}}
    x-limitrace: {{slot_of: controller, variant_env: LIMITRACE_CONTROLLER_B}}
  safety_monitor:
    command: ["limitrace", "run", "safety_monitor", {timeouts}]
    restart: on-failure
"""
# generous sensor timeouts: this file is about swapping, not about a busy machine's late
# samples (the safety monitor's own tests check those)
TIMEOUTS = ", ".join(
    f'"--timeout-{s}-s=1.0"' for s in ("imu", "gnss", "lidar", "wheels", "kis", "residuals")
)


class _Obs(Observer):
    """The hot-swap benchmark's observer, plus safety/mode with arrival times."""

    def __init__(self, endpoint: str) -> None:
        super().__init__(endpoint)
        self.lock = self.record.lock
        self.modes: list[SafetyMode] = []

        def on_mode(sample: Any) -> None:
            m = decode(bytes(sample.payload.to_bytes()), SafetyMode)
            m.header.stamp = time.monotonic()  # arrival, comparable with the test's clock
            with self.lock:
                self.modes.append(m)

        self.subs.append(self.session.declare_subscriber(key("safety/mode"), on_mode))

    @property
    def events(self) -> list[tuple[str, Any]]:
        return self.record.events

    def senders_since(self, t: float) -> set[str]:
        with self.lock:
            return {s.instance for n, s in self.events if n == "control/command" and s.wall >= t}

    def blaming_the_controller(self, since: float) -> list[SafetyMode]:
        """Modes since ``since`` with a reason about the controller (missing, stale)."""
        with self.lock:
            return [
                m
                for m in self.modes
                if m.header.stamp >= since and any("controller" in r for r in m.reasons)
            ]

    def mode(self) -> SafetyMode | None:
        with self.lock:
            return self.modes[-1] if self.modes else None


def _wait(cond: Any, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def _pid_of(instance: str) -> int:
    """The process whose LIMITRACE_INSTANCE, or whose fleet/alive token, is ``instance``."""
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes()
            env = (d / "environ").read_bytes()
        except OSError:
            continue
        if b"run\x00controller" in cmd and f"LIMITRACE_INSTANCE={instance}".encode() in env:
            return int(d.name)
    raise AssertionError(f"no controller process with instance {instance}")


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    tmp = tmp_path_factory.mktemp("swap")
    compose = tmp / "compose.yaml"
    compose.write_text(textwrap.dedent(COMPOSE.format(timeouts=TIMEOUTS)))
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    log = open(tmp / "fleet.log", "wb")  # noqa: SIM115 - closed below
    env = {**os.environ, "LIMITRACE_TOKEN": TOKEN}
    proc = subprocess.Popen(
        [
            *(sys.executable, "-m", "services", "up"),
            "--compose",
            str(compose),
            "--router-port",
            str(port),
        ],
        stdout=log,
        stderr=subprocess.STDOUT,
        env=env,
        cwd=REPO,
    )
    wait_listening(port, proc)  # the launcher's router
    obs = _Obs(endpoint)
    try:
        _wait(lambda: (m := obs.mode()) is not None and m.mode == Mode.normal, 90, "Normal")
        yield {"obs": obs, "log": tmp / "fleet.log"}
    finally:
        obs.close()
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()


def _swap(obs: _Obs, to: str, timeout_s: float = 40.0) -> Any:
    req = signed_request("controller", to, TOKEN, operator="test", timeout_s=timeout_s)
    return ask_launcher(obs.session, req, "ego")


@pytest.mark.fleet
@pytest.mark.slow
def test_a_swap_while_the_car_drives(fleet: dict[str, Any]) -> None:
    obs: _Obs = fleet["obs"]
    watch = FleetWatch(obs.session, "controller", "ego")
    try:
        old = watch.wait_active(5.0)
        assert old is not None and old.version.endswith("+cilqr")
        t_swap = time.monotonic()
        reply = _swap(obs, "osqp_mpc")
        assert reply.ok, f"{reply.reason}\n{fleet['log'].read_text()[-3000:]}"
        assert reply.old_instance == old.instance and reply.new_version.endswith("+osqp_mpc")
        t_after = time.monotonic() + 1.0
        time.sleep(2.0)
        assert obs.senders_since(t_after) == {reply.new_instance}  # the old one has stopped
        assert not watch.alive(old.instance)
        with obs.lock:
            events = list(obs.events)
        st = analyse(events)["control/command"]
        assert st.interleaved == 0 and st.accepted > 100
        # the monitor never saw the controller missing or late (a busy machine may still
        # have it stop the car for late sensors while the new process starts)
        assert obs.blaming_the_controller(t_swap) == []
    finally:
        watch.close()


@pytest.mark.fleet
@pytest.mark.slow
def test_a_version_that_fails_to_start_leaves_the_old_one_active(fleet: dict[str, Any]) -> None:
    obs: _Obs = fleet["obs"]
    watch = FleetWatch(obs.session, "controller", "ego")
    try:
        before = watch.wait_active(5.0)
        assert before is not None
        reply = _swap(obs, "no_such_controller", timeout_s=20.0)
        assert not reply.ok
        assert "exited with code 2" in reply.reason and "stays active" in reply.reason
        time.sleep(1.0)
        after = watch.wait_active(5.0)
        assert after is not None and after.instance == before.instance
        assert obs.senders_since(time.monotonic() - 0.5) == {before.instance}
    finally:
        watch.close()


@pytest.mark.fleet
@pytest.mark.slow
def test_killing_the_active_instance_stops_the_car(fleet: dict[str, Any]) -> None:
    """SIGKILL of the active controller: the safety monitor sees it missing (S9) and demands
    an Emergency stop (docs/safety.md)."""
    obs: _Obs = fleet["obs"]
    watch = FleetWatch(obs.session, "controller", "ego")
    try:
        active = watch.wait_active(5.0)
        assert active is not None
        os.kill(_pid_of(active.instance), signal.SIGKILL)
        t_kill = time.monotonic()

        def stopped_for_it() -> bool:
            return any(m.mode == Mode.emergency_stop for m in obs.blaming_the_controller(t_kill))

        _wait(stopped_for_it, 15, "an Emergency stop for the missing controller")
    finally:
        watch.close()
