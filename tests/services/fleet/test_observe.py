"""services.fleet.observe: waiting for a launcher's router to listen."""

from __future__ import annotations

import socket
import subprocess
import sys

import pytest

from services.fleet.observe import free_port, stop_process, wait_listening


def _sleeper() -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])


def test_wait_listening_returns_once_the_port_accepts_and_raises_otherwise() -> None:
    proc = _sleeper()
    try:
        with socket.socket() as srv:
            srv.bind(("127.0.0.1", 0))
            srv.listen()
            wait_listening(srv.getsockname()[1], proc, timeout_s=5.0)
        with pytest.raises(TimeoutError, match="nothing listens"):
            wait_listening(free_port(), proc, timeout_s=0.3)
    finally:
        stop_process(proc, timeout_s=5.0)
    done = subprocess.Popen([sys.executable, "-c", "raise SystemExit(3)"])
    done.wait()
    with pytest.raises(RuntimeError, match="exited with code 3"):
        wait_listening(free_port(), done, timeout_s=5.0)
