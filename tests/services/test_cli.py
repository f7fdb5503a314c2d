"""CLI commands that need no fleet: schema export, topics, run with an unknown name."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

import schemas
from services.cli import main


def test_schemas_export_writes_json_schema(tmp_path: Path, capsys: Any) -> None:
    assert main(["schemas", "export", str(tmp_path)]) == 0
    index = json.loads((tmp_path / "index.json").read_text())
    assert set(index["messages"]) == {m.SCHEMA_NAME for m in schemas.all_messages()}
    assert index["topics"]["state/ego"]["message"] == "EgoState"
    ego = json.loads((tmp_path / "EgoState.json").read_text())
    assert ego["$id"] == "EgoState/1.0"
    assert {"x", "y", "psi", "cov", "header"} <= set(ego["properties"])
    assert "wrote" in capsys.readouterr().out


def test_topics_prints_the_table(capsys: Any) -> None:
    assert main(["topics"]) == 0
    assert "`state/ego`" in capsys.readouterr().out


def test_run_unknown_service_lists_the_known(capsys: Any) -> None:
    assert main(["run", "no_such_service"]) == 2
    assert "unknown service 'no_such_service'" in capsys.readouterr().err


def test_echo_rejects_an_unknown_topic(capsys: Any) -> None:
    assert main(["echo", "state/eog"]) == 2
    assert "known topics" in capsys.readouterr().err


def test_status_and_health_without_a_router_say_so_in_one_line(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from tests.conftest import free_port

    where = f"tcp/127.0.0.1:{free_port()}"  # nothing listens there
    assert main(["status", "--connect", where, "--wait", "0.2"]) == 1
    assert main(["health", "controller", "--connect", where, "--timeout", "0.2"]) == 1
    err = capsys.readouterr().err
    assert f"limitrace status: no Zenoh router at {where}" in err
    assert f"limitrace health: no Zenoh router at {where}" in err
    assert "Traceback" not in err


def test_tracks_lists_every_shipped_circuit(capsys: pytest.CaptureFixture[str]) -> None:
    from racing.track import known_tracks

    assert main(["tracks"]) == 0
    out = capsys.readouterr().out
    for name in known_tracks():
        assert f"| {name} " in out
    assert "| monza " in out and "TUM racetrack-database" in out
    assert main(["tracks", "no_such_circuit"]) == 2
    assert "unknown track 'no_such_circuit'" in capsys.readouterr().err
