"""``python -m benchmarks.envelope``: the E0-vs-plant tables and figure."""

from pathlib import Path

import pytest

from benchmarks.envelope import add_arguments, main
from benchmarks.report import script


def test_command_writes_png(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "e0.png"
    assert script(add_arguments, main, None, ["--plot", str(out)]) == 0
    assert out.stat().st_size > 10_000
    assert "| 70 |" in capsys.readouterr().out
