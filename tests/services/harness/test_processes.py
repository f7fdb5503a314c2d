"""services.harness.processes: compose's services as local processes, with their logs."""

from __future__ import annotations

import textwrap
from pathlib import Path

from services.harness.processes import ProcessFleet


def test_log_tails_name_each_service_its_state_and_its_last_lines(tmp_path: Path) -> None:
    compose = tmp_path / "compose.yaml"
    compose.write_text(
        textwrap.dedent(
            """
            services:
              tables:
                command: ["limitrace", "topics"]
              circuits:
                command: ["limitrace", "tracks"]
            """
        )
    )
    fleet = ProcessFleet(
        {"tables": [], "circuits": []},
        router_endpoint="tcp/127.0.0.1:1",
        log_dir=tmp_path / "logs",
        compose=compose,
    )
    try:
        for p in fleet.procs.values():
            p.wait(timeout=60)
        tails = fleet.log_tails(lines=3)
    finally:
        fleet.stop()
    blocks = tails.split("--- ")[1:]
    assert [b.splitlines()[0] for b in blocks] == ["tables (exited 0):", "circuits (exited 0):"]
    for block, name in zip(blocks, ("tables", "circuits"), strict=True):
        log = (tmp_path / "logs" / f"{name}.log").read_text().splitlines()
        assert block.splitlines()[1:] == log[-3:] and log
