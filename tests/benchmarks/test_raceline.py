"""``python -m benchmarks.raceline``: the table and the pictures of docs/raceline.md."""

from pathlib import Path

import pytest

from benchmarks import raceline as rl
from benchmarks.report import script


def test_command_line_plots_and_table(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    png = tmp_path / "img" / "raceline_yas_north.png"
    argv = ["--track", "yas_north", "--plot", str(png)]
    assert script(rl.add_arguments, rl.main, None, argv) == 0
    assert png.stat().st_size > 10_000
    assert (tmp_path / "img" / "raceline_yas_north_speed.png").stat().st_size > 10_000
    out = capsys.readouterr().out
    assert "| yas_north | 3002 |" in out
