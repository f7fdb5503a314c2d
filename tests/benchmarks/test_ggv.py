"""``python -m benchmarks.ggv``: the plant's g-g-v figure and table."""

from pathlib import Path

from benchmarks.ggv import add_arguments, main
from benchmarks.report import script


def test_ggv_command_writes_png(tmp_path: Path) -> None:
    out = tmp_path / "ggv.png"
    assert script(add_arguments, main, None, ["--out", str(out), "--angles", "12"]) == 0
    assert out.stat().st_size > 1000
