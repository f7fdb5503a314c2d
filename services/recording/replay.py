"""``limitrace replay FILE``: a recording back onto the bus, with its original timing.

Every bus channel of the file (message encoding ``msgpack``; the Foxglove views are not bus
traffic and stay in the file) is published on its key at its recorded arrival time, scaled
by ``--rate``. The recording's ``sim/clock`` then drives the fleet's clock, so the dashboard
or any service runs against it as it ran against the car: run the replay into a fleet
without ``sim_bridge`` (``limitrace run dashboard`` alone, say), or the two simulations mix.
A file cut short is replayed up to its last valid record, with a warning; a file that is not
MCAP is refused with exit code 2.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from .files import MSGPACK, RecordingError, read_recording, relative_topic

__all__ = ["ReplayStats", "SessionPublisher", "add_arguments", "main", "replay"]

log = logging.getLogger("limitrace.replay")

MAX_LATE_S = 0.5  # [s] a replay further behind its schedule than this says so once


@dataclass
class ReplayStats:
    published: int = 0
    skipped: int = 0  # not bus traffic (views, foreign encodings)
    span_s: float = 0.0  # [s] recorded time covered
    loops: int = 0
    truncated: str = ""  # why the file ended early, if it did
    late_s: float = 0.0  # [s] the furthest behind its schedule the replay fell


class SessionPublisher:
    """``publish(key, payload)`` on a Zenoh session, declaring one publisher per key on
    first use (what :func:`replay` publishes through); :meth:`close` undeclares them."""

    def __init__(self, session: Any) -> None:
        self.session = session
        self._pubs: dict[str, Any] = {}

    def __call__(self, key_expr: str, payload: bytes) -> None:
        pub = self._pubs.get(key_expr)
        if pub is None:
            pub = self._pubs[key_expr] = self.session.declare_publisher(key_expr)
        pub.put(payload)

    def close(self) -> None:
        for pub in self._pubs.values():
            pub.undeclare()
        self._pubs.clear()


def replay(
    path: str,
    publish: Callable[[str, bytes], None],
    *,
    rate: float = 1.0,
    topics: Iterable[str] | None = None,
    start_s: float = 0.0,
    loop: bool = False,
    stop: threading.Event | None = None,
    sleep: Callable[[float], None] = time.sleep,
    clock: Callable[[], float] = time.monotonic,
    on_progress: Callable[[ReplayStats], None] | None = None,
) -> ReplayStats:
    """Publish the bus channels of ``path`` through ``publish(key, payload)`` with the
    recorded spacing divided by ``rate``; ``start_s`` [s] skips the first seconds of the
    recording; ``on_progress(stats)`` is called about once a second of wall time. Raises
    :class:`RecordingError` for a file that is not MCAP."""
    if not rate > 0:
        raise ValueError(f"--rate must be > 0, got {rate}")
    if start_s < 0:
        raise ValueError(f"--start must be ≥ 0 s, got {start_s}")
    wanted = list(topics) if topics else None
    stats = ReplayStats()
    stop = stop or threading.Event()
    first = next(iter(read_recording(path, on_truncated=lambda _d: None)), None)
    if first is None:
        raise RecordingError(f"{path}: holds no message")
    t_first = first.log_time
    start_ns = t_first + round(start_s * 1e9)

    def truncated(detail: str) -> None:
        if not stats.truncated:
            log.warning("%s; replaying what was valid", detail)
        stats.truncated = detail

    next_report = clock() + 1.0
    while not stop.is_set():
        w0: float | None = None
        t0 = start_ns
        for m in read_recording(path, topics=wanted, start_ns=start_ns, on_truncated=truncated):
            if stop.is_set():
                break
            if m.encoding != MSGPACK or relative_topic(m.topic) is None:
                stats.skipped += 1
                continue
            if w0 is None:
                w0, t0 = clock(), m.log_time
            due = w0 + (m.log_time - t0) / 1e9 / rate
            wait = due - clock()
            if wait > 0:
                sleep(wait)
            elif -wait > stats.late_s:
                if -wait > MAX_LATE_S >= stats.late_s:
                    log.warning("replay is %.2f s behind the recording's timing", -wait)
                stats.late_s = -wait
            publish(m.topic, m.payload)
            stats.published += 1
            stats.span_s = max(stats.span_s, (m.log_time - t0) / 1e9)
            if on_progress is not None and clock() >= next_report:
                next_report = clock() + 1.0
                on_progress(stats)
        stats.loops += 1
        if not loop or w0 is None:
            break
    return stats


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="an MCAP recording (runs/recordings/*.mcap)")
    p.add_argument("--rate", type=float, default=1.0, help="× the recorded speed (default 1)")
    p.add_argument(
        "--topics",
        nargs="+",
        default=None,
        help="only these topics (relative, such as state/ego, or full keys; default: all)",
    )
    p.add_argument(
        "--start", type=float, default=0.0, help="skip this many seconds of the recording"
    )
    p.add_argument("--loop", action="store_true", help="start again at the end, until Ctrl-C")
    p.add_argument(
        "--connect",
        default=None,
        help="Zenoh endpoints, comma separated (env LIMITRACE_ZENOH_CONNECT; "
        "default tcp/127.0.0.1:7447)",
    )
    p.add_argument("--log-level", default="INFO", help="logging level")


def main(args: argparse.Namespace) -> int:
    import signal

    import zenoh

    from services.fleet.security import ADMIN, tool_settings
    from services.runtime import setup_logging
    from services.runtime.zenoh_bus import zenoh_config

    setup_logging(args.log_level)
    try:  # a replay puts every key, as only the admin identity may
        session = zenoh.open(zenoh_config(tool_settings(args, ADMIN)))
    except zenoh.ZError as exc:
        print(f"limitrace replay: cannot join the fleet: {exc}", file=sys.stderr)
        return 1
    publish = SessionPublisher(session)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        stats = replay(
            args.file,
            publish,
            rate=args.rate,
            topics=args.topics,
            start_s=args.start,
            loop=args.loop,
            stop=stop,
            sleep=lambda s: stop.wait(s),
            on_progress=lambda st: print(
                f"\rreplaying: {st.span_s:7.1f} s of the recording, {st.published} messages"
                f"{f', pass {st.loops + 1}' if args.loop else ''}",
                end="",
                flush=True,
            ),
        )
        print()
    except (RecordingError, ValueError) as exc:
        print(f"limitrace replay: {exc}", file=sys.stderr)
        return 2
    finally:
        publish.close()
        session.close()
    print(
        f"replayed {stats.published} messages over {stats.span_s:.1f} s of the recording "
        f"({stats.loops} pass(es), at most {stats.late_s * 1e3:.0f} ms behind schedule)"
        + (f"; {stats.truncated}" if stats.truncated else "")
    )
    return 0
