"""``limitrace report`` (benchmarks/paper.py): parts, bars, the Markdown twin and the HTML."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from benchmarks.paper import ReportRunSettings, add_arguments, fig3d_bars, main


def _report(*argv: str) -> int:
    p = argparse.ArgumentParser()
    add_arguments(p)
    return main(p.parse_args(list(argv)))


def test_fig3d_bars_against_the_scenario_metrics() -> None:
    m = {"world_model_success_rate": 0.93, "bc_success_rate": 0.60,
         "sac_success_rate": 0.75, "world_model_safe_mileage_km": 7.0}  # fmt: skip
    bars = fig3d_bars(m)
    assert [ok for _, ok in bars] == [True, True, False, True]  # 18 points above SAC < 20
    assert "18.0 points above SAC" in bars[2][0]
    assert not fig3d_bars(m | {"world_model_success_rate": 0.90})[0][1]


def test_a_report_keeps_the_parts_it_did_not_rerun(tmp_path: Path) -> None:
    out = tmp_path / "report"
    assert _report("--parts", "fig4c", "--out", str(out)) == 0
    md = (out / "index.md").read_text()
    assert "## Fig. 4c: the spin case" in md and "Fig. 5d" not in md  # only what ran
    assert "- met: without adaptation the car spins" in md
    assert "Regenerate: `limitrace bench spin --plots DIR`" in md
    assert (out / "img" / "spin.png").stat().st_size > 10_000
    assert _report("--parts", "fig5d", "--out", str(out)) == 0
    md = (out / "index.md").read_text()
    assert md.index("## Fig. 4c") < md.index("## Fig. 5d") < md.index("## How this report")
    assert "| synergistic   | no spin |" in md  # the spin section survived the second run
    html = (out / "index.html").read_text()
    assert '<img alt="the planned lap-time surface' in html and "<table>" in html
    log = json.loads((out / "data" / "report_runs.json").read_text())
    assert set(log) == {"fig4c", "fig5d"} and log["fig4c"]["exit"] == 0


def test_clear_errors_for_bad_settings() -> None:
    with pytest.raises(ValueError, match="must be >= 1"):
        ReportRunSettings(trials=0)
