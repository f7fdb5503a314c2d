"""How every benchmark reports: a table on stdout, a flat JSON summary, a docs section.

Every benchmark (``limitrace bench …``, ``python -m benchmarks.NAME``) uses these, so
every benchmark's ``--json PATH`` is a flat object of metric → number with the
unit in the key (``lap_time_s``, ``solve_p95_ms``).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = [
    "PlotReportSettings",
    "ReportSettings",
    "format_table",
    "progress_bar",
    "publish",
    "save_figure",
    "script",
    "update_doc_section",
    "write_json",
]


@dataclass(frozen=True)
class ReportSettings:
    """What a benchmark writes besides its table (``--json PATH``, ``--doc PATH``); a
    benchmark's settings inherit it, and the settings bridge lists these options last."""

    json: Path | None = None  # write the summary here (flat JSON)
    doc: Path | None = None  # update this Markdown file's section of the benchmark


@dataclass(frozen=True)
class PlotReportSettings(ReportSettings):
    """:class:`ReportSettings` and ``--plots DIR`` for a benchmark that draws figures."""

    plots: Path | None = None  # folder for the figures (e.g. docs/img)


def _cell(v: object) -> str:
    if isinstance(v, float):
        if math.isnan(v):
            return "—"
        return f"{v:.4g}" if abs(v) < 1e5 else f"{v:.3e}"
    return str(v)


def format_table(headers: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """A GitHub-flavoured Markdown table (readable in a terminal too)."""
    cells = [[_cell(c) for c in r] for r in rows]
    widths = [max([len(h)] + [len(r[i]) for r in cells]) for i, h in enumerate(headers)]
    line = "| " + " | ".join(h.ljust(w) for h, w in zip(headers, widths, strict=True)) + " |"
    sep = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    body = [
        "| " + " | ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) + " |" for r in cells
    ]
    return "\n".join([line, sep, *body])


def write_json(path: str | Path, metrics: Mapping[str, float | int]) -> None:
    """Write a flat JSON object; refuses nested values so every key is one number."""
    for k, v in metrics.items():
        if not isinstance(v, int | float) or isinstance(v, bool):
            raise TypeError(f"metric {k!r} is {type(v).__name__}, not a number")
    out = {
        k: (None if isinstance(v, float) and not math.isfinite(v) else v)
        for k, v in metrics.items()
    }
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(out, indent=2, sort_keys=True) + "\n")


def update_doc_section(path: str | Path, name: str, markdown: str) -> None:
    """Replace (or append) the section between ``<!-- bench:NAME -->`` markers."""
    p = Path(path)
    start, end = f"<!-- bench:{name} -->", f"<!-- /bench:{name} -->"
    block = f"{start}\n{markdown.strip()}\n{end}"
    text = p.read_text() if p.exists() else "# Performance\n"
    pattern = re.compile(re.escape(start) + r".*?" + re.escape(end), re.S)
    text = (
        pattern.sub(lambda _m: block, text)
        if pattern.search(text)
        else text.rstrip() + "\n\n" + block + "\n"
    )
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text)


def publish(
    st: ReportSettings,
    section: str,
    text: str,
    metrics: Mapping[str, float | int],
    *,
    figures: Mapping[str, Callable[[Path], None]] | None = None,
) -> None:
    """A benchmark's report: ``text`` on stdout, each figure ``name → draw(path)`` into
    ``--plots`` (where the settings have it), ``text`` as the ``--doc`` file's ``section`` and
    ``metrics`` as ``--json``."""
    print(text)
    plots = getattr(st, "plots", None)
    for name, draw in (figures or {}).items() if plots else ():
        p = Path(plots) / name
        draw(p)
        print(f"wrote {p}")
    if st.doc:
        update_doc_section(st.doc, section, text)
    if st.json:
        write_json(st.json, metrics)


def save_figure(fig: Any, path: Path) -> None:
    """Lay out a matplotlib figure, write it to ``path`` (110 dpi, folders made) and close it."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def progress_bar(done: float, total: float, label: str = "", *, width: int = 30) -> None:
    """Redraw one progress line on stdout, ``[####......] label``; the caller ends the line."""
    frac = min(done / total, 1.0) if total > 0 else 1.0
    n = int(width * frac)
    sys.stdout.write(f"\r[{'#' * n}{'.' * (width - n)}] {label}")
    sys.stdout.flush()


def script(
    add_arguments: Callable[[argparse.ArgumentParser], None],
    main: Callable[[argparse.Namespace], int],
    description: str | None,
    argv: Sequence[str] | None = None,
) -> int:
    """``python -m benchmarks.NAME``: the same options and run as ``limitrace bench NAME``."""
    parser = argparse.ArgumentParser(
        description=description, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_arguments(parser)
    return int(main(parser.parse_args(argv)) or 0)
