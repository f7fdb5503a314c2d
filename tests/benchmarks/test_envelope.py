"""``python -m benchmarks.envelope``: the E0-vs-plant tables and figure."""

from pathlib import Path

import pytest

from benchmarks.envelope import main


def test_command_writes_png(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "e0.png"
    assert main(["--plot", str(out)]) == 0
    assert out.stat().st_size > 10_000
    assert "| 70 |" in capsys.readouterr().out
