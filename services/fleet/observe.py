"""Looking at a running fleet from outside: who is alive, their health (DESIGN §5)."""

from __future__ import annotations

import signal
import socket
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import zenoh

from schemas import DEFAULT_CAR, PREFIX, DecodeError, Health, decode
from services.runtime.zenoh_bus import ZenohSettings, zenoh_config

__all__ = [
    "AliveService",
    "FleetView",
    "free_port",
    "observe_fleet",
    "stop_process",
    "wait_listening",
    "wait_until",
]


def stop_process(proc: subprocess.Popen[bytes], timeout_s: float = 30.0) -> None:
    """SIGTERM, then SIGKILL after ``timeout_s``: how a bench ends the fleet it started."""
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def wait_until(cond: Callable[[], bool], timeout_s: float, poll_s: float = 0.05) -> bool:
    """Poll ``cond`` every ``poll_s`` [s] until it holds (True) or ``timeout_s`` [s] of wall
    time pass (False): how a bench or a test waits on a fleet it watches."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(poll_s)
    return bool(cond())


def wait_listening(port: int, proc: subprocess.Popen[bytes], timeout_s: float = 60.0) -> None:
    """Until something accepts TCP on 127.0.0.1:``port``: the embedded router of the launcher
    ``proc`` just started (its start takes from under a second to several on a busy
    machine). Raises ``RuntimeError`` if ``proc`` exits first, ``TimeoutError`` after
    ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        if proc.poll() is not None:
            raise RuntimeError(f"the launcher exited with code {proc.returncode}")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=1.0):
                return
        except OSError:
            if time.monotonic() > deadline:
                raise TimeoutError(
                    f"nothing listens on port {port} after {timeout_s:g} s"
                ) from None
            time.sleep(0.1)


def free_port() -> int:
    """A TCP port on loopback that was free a moment ago (for a process about to bind it)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass(frozen=True)
class AliveService:
    """One liveliness token: ``fleet/alive/{service}/{version}/{instance}``."""

    service: str
    version: str
    instance: str


@dataclass
class FleetView:
    alive: list[AliveService]
    health: dict[tuple[str, str], Health]  # (service, instance) → latest health

    def health_of(self, a: AliveService) -> Health | None:
        return self.health.get((a.service, a.instance))


def parse_alive_key(key_expr: str) -> AliveService | None:
    parts = key_expr.split("/")
    # limitrace/{car}/fleet/alive/{service}/{version}/{instance}
    if len(parts) != 7 or parts[0] != PREFIX or parts[2:4] != ["fleet", "alive"]:
        return None
    return AliveService(parts[4], parts[5], parts[6])


def observe_fleet(
    *,
    car: str = DEFAULT_CAR,
    settings: ZenohSettings | None = None,
    wait_s: float = 1.5,
    session: zenoh.Session | None = None,
) -> FleetView:
    """Liveliness tokens now, and the health messages that arrive within ``wait_s``."""
    own = session is None
    sess = session or zenoh.open(zenoh_config(settings or ZenohSettings.from_env()))
    health: dict[tuple[str, str], Health] = {}
    lock = threading.Lock()

    def on_health(sample: zenoh.Sample) -> None:
        try:
            h = decode(bytes(sample.payload.to_bytes()), Health)
        except DecodeError:
            return
        with lock:
            health[(h.service, h.instance)] = h

    sub = sess.declare_subscriber(f"{PREFIX}/{car}/fleet/health/*", on_health)
    try:
        alive: list[AliveService] = []
        for reply in sess.liveliness().get(f"{PREFIX}/{car}/fleet/alive/**", timeout=wait_s):
            if reply.ok is not None:
                a = parse_alive_key(str(reply.ok.key_expr))
                if a is not None:
                    alive.append(a)
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            with lock:
                if alive and all((a.service, a.instance) in health for a in alive):
                    break
            time.sleep(0.05)
    finally:
        sub.undeclare()
        if own:
            sess.close()
    alive.sort(key=lambda a: (a.service, a.version, a.instance))
    with lock:
        return FleetView(alive, dict(health))
