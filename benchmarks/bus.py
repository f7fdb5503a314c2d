"""Bus benchmark: one-way latency and throughput between two processes through a router.

The parent embeds a Zenoh router on its own port and starts a receiver process
(a real :class:`~services.runtime.Node` on a :class:`ZenohBus`, so the path
measured includes the executor queue, decoding and validation) and a sender
process (encodes real messages and publishes them). Latency is the receiver's
``time.monotonic()`` at its handler minus the sender's at encode time; both
processes share the system-wide monotonic clock.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.report import ReportSettings, format_table, write_json
from schemas import EgoState, LidarScan, Message, encode, key
from services.runtime import Node, ZenohBus, ZenohSettings, zenoh_config
from services.runtime.settings import add_settings_args, settings_from_args

__all__ = ["BusBenchSettings", "add_arguments", "main", "make_message"]

PAYLOADS = ("ego_state", "lidar_30k")
TOPIC = {"ego_state": "state/ego", "lidar_30k": "sensors/lidar"}


def make_message(kind: str, rng: np.random.Generator) -> Message:
    if kind == "ego_state":
        return EgoState(x=10.0, y=-3.0, psi=0.3, vx=62.0, vy=0.4, r=0.05, cov=np.eye(6) * 0.01)
    pts = rng.normal(size=(30_000, 4)).astype(np.float32)
    return LidarScan(t_meas=0.0, points=pts, mount=np.array([1.5, 0.0, 1.0, 0.0]))


@dataclass(frozen=True)
class BusBenchSettings(ReportSettings):
    n: int = 2000  # messages per latency run (ego state)
    n_lidar: int = 200  # messages per latency run (LiDAR)
    rate: float = 200.0  # [Hz] ego-state latency run rate
    rate_lidar: float = 20.0  # [Hz] LiDAR latency run rate
    throughput_s: float = 3.0  # [s] length of each flood run
    port: int = 7457  # router port for the benchmark

    def __post_init__(self) -> None:
        if self.n < 1 or self.n_lidar < 1:
            raise ValueError(f"--n and --n-lidar must be >= 1, not {self.n}, {self.n_lidar}")
        if not (self.rate > 0 and self.rate_lidar > 0 and self.throughput_s > 0):
            raise ValueError("--rate, --rate-lidar and --throughput-s must be > 0")
        if not 0 < self.port < 65536:
            raise ValueError(f"--port must be in 1..65535, not {self.port}")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_settings_args(p, BusBenchSettings)


# ---- child processes ---------------------------------------------------------------------
class _Receiver(Node):
    name = "bench_recv"

    def __init__(self, topic: str, expect: int, **kw: Any) -> None:
        super().__init__(**kw)
        self.expect = expect
        self.lat: list[float] = []
        self.first = self.last = 0.0
        self.subscribe(topic, self.on_msg)

    def on_msg(self, msg: Message) -> None:
        now = time.monotonic()
        if not self.lat:
            self.first = now
        self.last = now
        self.lat.append(now - msg.header.stamp)
        if len(self.lat) >= self.expect:
            self.request_stop()


def _recv(args: argparse.Namespace) -> int:
    bus = ZenohBus(ZenohSettings(connect=(args.endpoint,)), clock="wall")
    node = _Receiver(TOPIC[args.payload], args.count)
    stop = threading.Event()
    threading.Timer(args.timeout, stop.set).start()
    Path(args.ready).touch()
    try:
        bus.run(node, stop)
    finally:
        bus.close()
    out = {"lat": node.lat, "first": node.first, "last": node.last}
    Path(args.out).write_text(json.dumps(out))
    os._exit(0)  # the timer thread may still be waiting


def _send(args: argparse.Namespace) -> int:
    import zenoh

    sess = zenoh.open(zenoh_config(ZenohSettings(connect=(args.endpoint,))))
    pub = sess.declare_publisher(key(TOPIC[args.payload]))
    msg = make_message(args.payload, np.random.default_rng(0))
    time.sleep(0.5)  # let the subscription propagate through the router
    period = 1.0 / args.rate if args.rate > 0 else 0.0
    t_next = time.monotonic()
    for i in range(args.count):
        if period:
            t_next += period
            while time.monotonic() < t_next:
                time.sleep(max(t_next - time.monotonic() - 2e-4, 0.0))
        msg.header.seq = i
        msg.header.stamp = time.monotonic()
        pub.put(encode(msg))
    time.sleep(0.5)
    sess.close()
    return 0


# ---- orchestration -----------------------------------------------------------------------
def _run_pair(
    endpoint: str, payload: str, count: int, rate: float, timeout: float
) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        out, ready = Path(tmp) / "out.json", Path(tmp) / "ready"
        base = [
            sys.executable,
            "-m",
            "benchmarks.bus",
            "--endpoint",
            endpoint,
            "--payload",
            payload,
            "--count",
            str(count),
        ]
        recv = subprocess.Popen(
            [
                *base,
                "--role",
                "recv",
                "--out",
                str(out),
                "--ready",
                str(ready),
                "--timeout",
                str(timeout),
            ]
        )
        deadline = time.monotonic() + 20
        while not ready.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.3)
        send = subprocess.run([*base, "--role", "send", "--rate", str(rate)], check=True)
        del send
        recv.wait(timeout=timeout + 10)
        return json.loads(out.read_text())


def _stats(res: dict[str, Any], sent: int) -> dict[str, float]:
    lat = np.asarray(res["lat"]) * 1e3
    span = res["last"] - res["first"]
    return {
        "p50_ms": float(np.percentile(lat, 50)) if lat.size else float("nan"),
        "p95_ms": float(np.percentile(lat, 95)) if lat.size else float("nan"),
        "p99_ms": float(np.percentile(lat, 99)) if lat.size else float("nan"),
        "max_ms": float(lat.max()) if lat.size else float("nan"),
        "received": float(lat.size),
        "lost": float(sent - lat.size),
        "msgs_per_s": float((lat.size - 1) / span) if span > 0 else float("nan"),
    }


def main(args: argparse.Namespace) -> int:
    import zenoh

    st = settings_from_args(BusBenchSettings, args)
    endpoint = f"tcp/127.0.0.1:{st.port}"
    router = zenoh.open(zenoh_config(ZenohSettings(mode="router", listen=(endpoint,))))
    summary: dict[str, float] = {}
    rows = []
    try:
        for payload, n, rate in (
            ("ego_state", st.n, st.rate),
            ("lidar_30k", st.n_lidar, st.rate_lidar),
        ):
            lat = _stats(_run_pair(endpoint, payload, n, rate, timeout=n / rate + 30), n)
            n_flood = int(st.throughput_s * (20000 if payload == "ego_state" else 200))
            flood = _stats(_run_pair(endpoint, payload, n_flood, 0.0, timeout=60), n_flood)
            size = len(encode(make_message(payload, np.random.default_rng(0))))
            summary.update(
                {
                    f"{payload}_bytes": size,
                    f"{payload}_latency_p50_ms": lat["p50_ms"],
                    f"{payload}_latency_p95_ms": lat["p95_ms"],
                    f"{payload}_latency_p99_ms": lat["p99_ms"],
                    f"{payload}_latency_max_ms": lat["max_ms"],
                    f"{payload}_lost_at_rate": lat["lost"],
                    f"{payload}_flood_msgs_per_s": flood["msgs_per_s"],
                    f"{payload}_flood_mb_per_s": flood["msgs_per_s"] * size / 1e6,
                    f"{payload}_flood_lost": flood["lost"],
                }
            )
            rows.append(
                [
                    payload,
                    size,
                    f"{n} @ {rate:g} Hz",
                    lat["p50_ms"],
                    lat["p95_ms"],
                    lat["p99_ms"],
                    lat["max_ms"],
                    int(lat["lost"]),
                    flood["msgs_per_s"],
                    flood["msgs_per_s"] * size / 1e6,
                ]
            )
    finally:
        router.close()
    table = format_table(
        [
            "payload",
            "bytes",
            "latency run",
            "p50 ms",
            "p95 ms",
            "p99 ms",
            "max ms",
            "lost",
            "flood msg/s",
            "flood MB/s",
        ],
        rows,
    )
    print(table)
    if st.json:
        write_json(st.json, summary)
    if st.doc:
        from benchmarks.report import update_doc_section

        update_doc_section(
            st.doc,
            "bus_latency",
            "## Bus: one hop through the Zenoh router\n\n"
            "Two processes (sender, receiver node on ZenohBus) through an embedded "
            "router on loopback; latency = receiver handler time − sender encode "
            "time, so it includes encoding, both TCP hops, the executor queue, "
            "decoding and validation.\n\n" + table + "\n\nCommand: `limitrace bench bus`",
        )
    return 0


def _child_main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--role", choices=["send", "recv"], required=True)
    p.add_argument("--endpoint", required=True)
    p.add_argument("--payload", choices=PAYLOADS, required=True)
    p.add_argument("--count", type=int, required=True)
    p.add_argument("--rate", type=float, default=0.0)
    p.add_argument("--out")
    p.add_argument("--ready")
    p.add_argument("--timeout", type=float, default=60.0)
    a = p.parse_args()
    return _recv(a) if a.role == "recv" else _send(a)


if __name__ == "__main__":
    from benchmarks.report import script

    # the benchmark spawns this module with --role for its sender and receiver processes
    sys.exit(_child_main() if "--role" in sys.argv else script(add_arguments, main, __doc__))
