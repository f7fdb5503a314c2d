"""`limitrace bench learning` (benchmarks/learning.py) on the shipped policies' record."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from benchmarks.learning import add_arguments, main

REPO = Path(__file__).resolve().parents[2]


def _run(*argv: str) -> int:
    p = argparse.ArgumentParser()
    add_arguments(p)
    return main(p.parse_args(list(argv)))


def test_the_shipped_record_gives_a_row_per_policy_curves_and_flat_json(
    tmp_path: Path, capsys: Any
) -> None:
    out = tmp_path / "m.json"
    assert _run("--json", str(out), "--plots", str(tmp_path), "--doc", str(tmp_path / "l.md")) == 0
    text = capsys.readouterr().out
    for name in ("world_model", "bc", "sac"):
        assert f"| {name} " in text
    assert (tmp_path / "learning_curves.png").stat().st_size > 0
    metrics = json.loads(out.read_text())
    assert metrics["bc_bc_error"] >= 0.0 and "sac_td_error" in metrics
    # every policy evaluated on held-out episodes has its errors in the flat JSON (a
    # refinement round's π trains on every episode it has: it holds none out)
    index = json.loads((REPO / "models" / "policy" / "metadata.json").read_text())
    for name, m in index.items():
        for k in m.get("held_out", {}):
            assert f"{name}_{k}" in metrics
    assert "<!-- bench:learning -->" in (tmp_path / "l.md").read_text()


def test_a_folder_without_policies_says_how_to_make_them(tmp_path: Path, capsys: Any) -> None:
    assert _run("--models", str(tmp_path)) == 2
    assert "limitrace train policy" in capsys.readouterr().err
