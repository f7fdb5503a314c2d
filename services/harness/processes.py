"""Fleet services as local processes, with the commands and environments of the compose file.

compose is the one description of the fleet: a test or a benchmark that wants some of its
services as real processes takes them from there, adds the options it needs (argparse
keeps the last value of an option given twice, so an extra option overrides compose's)
and points them at its own router. Each process writes its output into a log file.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import IO

from services.fleet.compose import (
    DEFAULT_COMPOSE,
    REPO,
    load_compose,
    local_command,
    local_environment,
)
from services.fleet.observe import stop_process

__all__ = ["PRACTICE", "ProcessFleet"]

#: sim_bridge on top of compose's command for a test or a bench: the car in free practice
#: (no scenario loop) at real time, no point clouds, the truth at 50 Hz
PRACTICE: tuple[str, ...] = (
    "--rate", "1.0", "--mode", "practice", "--no-point-clouds", "--truth-hz", "50",
)  # fmt: skip


class ProcessFleet:
    """Start ``services`` (name → extra options) of ``compose`` as processes that connect
    to ``router_endpoint``; :meth:`stop` (or leaving the ``with`` block) ends them.

    Raises ComposeError for a service the compose file does not have.
    """

    def __init__(
        self,
        services: Mapping[str, Sequence[str]],
        *,
        router_endpoint: str,
        log_dir: Path,
        env: Mapping[str, str] | None = None,
        compose: str | Path = DEFAULT_COMPOSE,
    ) -> None:
        base = dict(os.environ if env is None else env)
        base["LIMITRACE_ZENOH_CONNECT"] = router_endpoint
        fleet = load_compose(compose, env=base)
        fleet = dataclasses.replace(fleet, router_endpoint=router_endpoint)
        specs = [fleet.spec(name) for name in services]  # every name checked before a start
        log_dir.mkdir(parents=True, exist_ok=True)
        self.log_dir = log_dir
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self._logs: list[IO[bytes]] = []
        try:
            for spec in specs:
                log = open(log_dir / f"{spec.name}.log", "wb")  # noqa: SIM115 - closed in stop()
                self._logs.append(log)
                self.procs[spec.name] = subprocess.Popen(
                    [*local_command(spec), *services[spec.name]],
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    env=local_environment(spec, fleet, base),
                    cwd=REPO,
                )
        except BaseException:
            self.stop()
            raise

    def __enter__(self) -> ProcessFleet:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    def log_tails(self, lines: int = 6) -> str:
        """The last ``lines`` lines of each service's log, for an error message."""
        for log in self._logs:
            log.flush()
        out = []
        for name, proc in self.procs.items():
            rc = proc.poll()
            text = (self.log_dir / f"{name}.log").read_text(errors="replace").splitlines()
            out.append(f"--- {name} ({'running' if rc is None else f'exited {rc}'}):")
            out.extend(text[-lines:])
        return "\n".join(out)

    def stop(self, timeout_s: float = 10.0) -> None:
        """SIGTERM every process, SIGKILL what is left after ``timeout_s``; close the logs."""
        for p in self.procs.values():
            if p.poll() is None:
                p.terminate()
        for p in self.procs.values():
            stop_process(p, timeout_s=timeout_s)
        for log in self._logs:
            log.close()
        self._logs.clear()
