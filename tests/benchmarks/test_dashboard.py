"""The dashboard benchmark (benchmarks/dashboard.py): a short run reports every row."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.mark.slow
def test_the_benchmark_reports_its_rows(tmp_path: Path) -> None:
    """A short run of `limitrace bench dashboard` without a browser: every row and the doc."""
    import argparse
    import json

    from benchmarks import dashboard as bench_dashboard

    p = argparse.ArgumentParser()
    bench_dashboard.add_arguments(p)
    out, doc = tmp_path / "d.json", tmp_path / "d.md"
    args = p.parse_args(
        ["--seconds", "2", "--lidar", "--no-browser", "--json", str(out), "--doc", str(doc)]
    )
    assert bench_dashboard.main(args) == 0
    m = json.loads(out.read_text())
    assert m["scene_rate_hz"] > 0
    assert {"scene_redraw_p95_ms", "on_lidar_p95_us", "get_state_p95_ms"} <= set(m)
    assert "<!-- bench:dashboard-lidar -->" in doc.read_text()
