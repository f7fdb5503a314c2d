"""Benchmark reporting: flat JSON, tables, docs sections."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from benchmarks.report import (
    PlotReportSettings,
    ReportSettings,
    format_table,
    progress_bar,
    publish,
    save_figure,
    update_doc_section,
    write_json,
)


def test_json_is_flat_and_numeric(tmp_path: Path) -> None:
    write_json(tmp_path / "a.json", {"lap_time_s": 81.2, "laps": 3, "bad_ms": float("nan")})
    assert json.loads((tmp_path / "a.json").read_text()) == {
        "lap_time_s": 81.2,
        "laps": 3,
        "bad_ms": None,
    }
    with pytest.raises(TypeError, match="not a number"):
        write_json(tmp_path / "b.json", {"nested": {"x": 1}})  # type: ignore[dict-item]


def test_doc_sections_are_replaced_not_duplicated(tmp_path: Path) -> None:
    doc = tmp_path / "perf.md"
    update_doc_section(doc, "bus", "first")
    update_doc_section(doc, "sim", "other")
    update_doc_section(doc, "bus", "second")
    text = doc.read_text()
    assert text.count("<!-- bench:bus -->") == 1 and "second" in text and "first" not in text
    assert "other" in text


def test_table() -> None:
    t = format_table(["a", "bb"], [[1.23456, "x"], [2, "yy"]])
    assert t.splitlines()[0] == "| a     | bb |"
    assert "1.235" in t


def test_progress_bar_redraws_one_line(capsys: Any) -> None:
    progress_bar(3, 6, "3/6 runs", width=10)
    progress_bar(9, 6, "done", width=10)  # beyond the total: full, not more
    out = capsys.readouterr().out
    assert out == "\r[#####.....] 3/6 runs\r[##########] done"


def test_publish_writes_what_the_settings_ask_for(tmp_path: Path, capsys: Any) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def draw(path: Path) -> None:
        fig, ax = plt.subplots()
        ax.plot([0, 1], [1, 0])
        save_figure(fig, path)

    st = PlotReportSettings(
        json=tmp_path / "m.json", doc=tmp_path / "d.md", plots=tmp_path / "img" / "new"
    )
    publish(st, "sec", "the table", {"x_s": 1.5}, figures={"f.png": draw})
    assert (tmp_path / "img" / "new" / "f.png").stat().st_size > 0
    assert json.loads((tmp_path / "m.json").read_text()) == {"x_s": 1.5}
    assert "<!-- bench:sec -->\nthe table\n" in (tmp_path / "d.md").read_text()
    assert "the table" in capsys.readouterr().out
    # no --plots, --doc or --json: only stdout, and no figure is drawn
    publish(ReportSettings(), "sec", "again", {}, figures={"f.png": lambda p: 1 / 0})
    assert capsys.readouterr().out == "again\n"
