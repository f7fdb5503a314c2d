"""The recorder: every sample of the car's keys, exactly as published, on LocalBus and as a
real process over real Zenoh; SIGTERM closes the file, SIGKILL loses only the last flush."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from schemas import Clock, Imu, SafetyMode, decode, encode, key
from services.nodes.recorder import RecorderNode, RecorderSettings
from services.recording.files import RotationSettings, read_recording, recording_files
from services.runtime import LocalBus, Node
from tests.services.runtime.test_zenoh_bus import alive, wait_for


class Talker(Node):
    name = "talker"

    def __init__(self, **kw: Any) -> None:
        super().__init__(**kw)
        self.imu = self.publisher("sensors/imu")
        self.mode = self.publisher("safety/mode")
        self.timer(100.0, self.tick)
        self.n = 0

    def tick(self) -> None:
        self.n += 1
        self.imu.put(Imu(t_meas=self.now(), acc=[0.0, 0.0, 9.81], gyro=[0.0, 0.0, 0.1]))
        if self.n % 10 == 0:
            self.mode.put(SafetyMode(mode=0))


def test_on_local_bus_every_published_sample_is_in_the_file(tmp_path: Path) -> None:
    bus = LocalBus(seed=3)
    rec = RecorderNode(RecorderSettings(out=str(tmp_path)), RotationSettings())
    talker = Talker()
    bus.add(rec)
    bus.add(talker)
    bus.run_for(2.0)
    bus.stop()
    got: dict[str, list[bytes]] = {}
    for m in read_recording(rec.writer.path):  # type: ignore[union-attr]
        got.setdefault(m.topic, []).append(m.payload)
    for name in ("sensors/imu", "safety/mode", "fleet/health/talker"):
        published = talker.counters.get(name).published
        assert published > 0
        assert len(got[key(name)]) == published, name
        assert rec.counters.get(name).received == published
    seqs = [decode(p, Imu).header.seq for p in got[key("sensors/imu")]]
    assert seqs == list(range(len(seqs)))  # in order, none missing


def _start_recorder(endpoint: str, out: Path, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services",
            "run",
            "recorder",
            "--out",
            str(out),
            "--connect",
            endpoint,
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def _publish(session: Any, n: int, hz: float) -> list[bytes]:
    """``n`` clock and IMU samples at ``hz``, as a simulator would send them."""
    imu_pub = session.declare_publisher(key("sensors/imu"))
    clock_pub = session.declare_publisher(key("sim/clock"))
    sent = []
    t0 = time.monotonic()
    for i in range(n):
        m = Imu(t_meas=i / hz, acc=[0.0, 0.0, 9.81], gyro=[0.0, 0.0, 0.0])
        m.header.seq, m.header.stamp, m.header.source = i, i / hz, "sim_bridge@test"
        p = encode(m)
        sent.append(p)
        imu_pub.put(p)
        if i % 10 == 0:
            c = Clock(rate=1.0, running=True)
            c.header.stamp = i / hz
            clock_pub.put(encode(c))
        wait = t0 + (i + 1) / hz - time.monotonic()
        if wait > 0:
            time.sleep(wait)
    imu_pub.undeclare()
    clock_pub.undeclare()
    return sent


@pytest.mark.fleet
def test_over_zenoh_nothing_is_lost_and_sigterm_closes_the_file(
    router_endpoint: str, client_session: Any, tmp_path: Path
) -> None:
    proc = _start_recorder(router_endpoint, tmp_path, "--no-views")
    try:
        wait_for(lambda: alive(client_session, "recorder"), 30, "the recorder's token")
        time.sleep(0.5)  # its subscription reaches the router with the token
        sent = _publish(client_session, 600, 200.0)
        time.sleep(0.5)
    finally:
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0, out
    (path,) = recording_files([tmp_path])
    got = [
        m.payload for m in read_recording(path, topics=["sensors/imu"], on_truncated=pytest.fail)
    ]
    assert got == sent
    assert any(m.topic == key("fleet/health/recorder") for m in read_recording(path))


@pytest.mark.fleet
def test_a_killed_recorder_loses_only_the_unflushed_tail(
    router_endpoint: str, client_session: Any, tmp_path: Path
) -> None:
    proc = _start_recorder(router_endpoint, tmp_path, "--no-views", "--flush-s", "0.5")
    try:
        wait_for(lambda: alive(client_session, "recorder"), 30, "the recorder's token")
        time.sleep(0.5)
        sent = _publish(client_session, 600, 200.0)  # 3 s
        time.sleep(1.5)  # ≥ two flushes after the last sample
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    (path,) = recording_files([tmp_path])
    notes: list[str] = []
    got = [
        m.payload for m in read_recording(path, topics=["sensors/imu"], on_truncated=notes.append)
    ]
    assert notes, "a file without its summary reads as cut short"
    assert got == sent  # everything older than the last flush is there
