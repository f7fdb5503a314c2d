"""The scenario benchmark's bookkeeping (benchmarks/scenarios.py): intervals, rates, resume."""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import pytest

from benchmarks.scenarios import add_arguments, main, summarize, wilson


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def test_wilson_interval_known_values() -> None:
    lo, hi = wilson(80, 100)
    assert lo == pytest.approx(0.7112, abs=1e-3) and hi == pytest.approx(0.8666, abs=1e-3)
    assert wilson(0, 10)[0] == 0.0 and wilson(10, 10)[1] == 1.0


def test_summary_rates_and_mileage() -> None:
    rows = [
        {"status": "success", "distance_m": 1000.0, "t_s": 20.0, "v_avg_mps": 50.0,
         "overtakes": 2, "reachable": 2, "free_v_avg_mps": 60.0, "min_gap_m": 4.0,
         "cycle_p95_ms": 20.0, "wall_s": 8.0},
        {"status": "collision", "distance_m": 500.0, "t_s": 10.0, "v_avg_mps": 50.0,
         "overtakes": 1, "reachable": 2, "free_v_avg_mps": 55.0, "min_gap_m": 0.0,
         "cycle_p95_ms": 30.0, "wall_s": 4.0},
        {"status": "success", "distance_m": 400.0, "t_s": 20.0, "v_avg_mps": 20.0,
         "overtakes": 0, "reachable": 0, "free_v_avg_mps": 50.0, "min_gap_m": 80.0,
         "cycle_p95_ms": 25.0, "wall_s": 6.0},
    ]  # fmt: skip
    s = summarize(rows)
    assert s["success_rate"] == pytest.approx(2 / 3) and s["collision_rate"] == pytest.approx(1 / 3)
    assert s["boundary_rate"] == 0
    assert s["safe_mileage_km"] == pytest.approx(1.9)  # 1.9 km per incident
    assert s["overtakes_per_km"] == pytest.approx(3 / 1.9)
    assert s["v_avg_mps"] == pytest.approx((50 * 20 + 50 * 10 + 20 * 20) / 50)
    # the crawl (20 of a free 50 m/s) survived but did not race; 50 of 60 m/s did
    assert s["racing_success_rate"] == pytest.approx(1 / 3)
    assert s["reachable_overtakes"] == 4 and s["overtake_conversion"] == pytest.approx(3 / 4)
    # the lone run never came within 30 m of anyone: two interactions, one collision
    assert s["interactions"] == 2 and s["collision_per_interaction"] == pytest.approx(0.5)


def test_the_benchmark_resumes_from_its_csv(
    tmp_path: Path, tiny_bundle: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    p = argparse.ArgumentParser()
    add_arguments(p)
    argv = ["--planner", "rule", "--trials", "1", "--seed", "5", "--out", str(tmp_path),
            "--models", str(tiny_bundle), "--workers", "1"]  # fmt: skip
    assert main(p.parse_args(argv)) == 0
    path = tmp_path / "rule_yas_north_ground_truth.csv"
    rows = _rows(path)
    assert len(rows) == 1 and rows[0]["seed"] == "5"
    assert main(p.parse_args(argv)) == 0
    assert "1 trials on record, 0 to run" in capsys.readouterr().out
    assert len(_rows(path)) == 1
    # a CSV of an older version (a column fewer) is moved aside and its trials run again
    lines = path.read_text().splitlines()
    path.write_text("\n".join(",".join(v.split(",")[:-1]) for v in lines) + "\n")
    assert main(p.parse_args(argv)) == 0
    assert "columns of another version" in capsys.readouterr().out
    assert path.with_suffix(".old.csv").is_file() and len(_rows(path)) == 1
    with pytest.raises(SystemExit) as exc:  # the registry's names are the choices
        p.parse_args(["--planner", "nonsense", "--out", str(tmp_path)])
    assert exc.value.code == 2


def test_a_trial_on_a_track_file_that_is_not_a_shipped_name(tmp_path: Path) -> None:
    """`--track some/dir/circuit.csv` (TUM layout) with the world-model planner: the trial
    runs, the shipped world model (trained on Yas North) answers every query on it, and
    the CSV is named by the file's stem (the path's slashes once made it a missing
    folder; the model once refused any circuit but its own)."""
    import shutil

    from racing.track.io import TUM_DIR

    track = tmp_path / "elsewhere" / "Circuit.csv"
    track.parent.mkdir()
    shutil.copy(TUM_DIR / "Monza.csv", track)
    p = argparse.ArgumentParser()
    add_arguments(p)
    argv = ["--planner", "world_model_rule", "--trials", "1", "--track", str(track),
            "--out", str(tmp_path / "out"), "--workers", "1"]  # fmt: skip
    assert main(p.parse_args(argv)) == 0
    rows = _rows(tmp_path / "out" / "world_model_rule_Circuit_ground_truth.csv")
    assert len(rows) == 1 and rows[0]["track"] == str(track) and float(rows[0]["t_s"]) > 1.0
    assert rows[0]["wm_errors"] == "0"


def test_learned_candidates_run_and_get_a_csv_of_their_own(tmp_path: Path) -> None:
    """`--candidates learned`: the shipped φ proposes the world-model planner's candidates;
    the CSV carries φ's weights' hash, apart from the geometric manifold's."""
    from racing.planning.delta_net import delta_version

    p = argparse.ArgumentParser()
    add_arguments(p)
    argv = ["--planner", "world_model_rule", "--candidates", "learned", "--trials", "1",
            "--out", str(tmp_path), "--workers", "1"]  # fmt: skip
    assert main(p.parse_args(argv)) == 0
    path = tmp_path / f"world_model_rule-phi-{delta_version()}_yas_north_ground_truth.csv"
    rows = _rows(path)
    assert len(rows) == 1 and float(rows[0]["t_s"]) > 1.0 and rows[0]["wm_errors"] == "0"


def test_trials_of_other_weights_are_not_reused(
    tmp_path: Path, tiny_bundle: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The CSV remembers the digest of what its trials read (circuit and weights): a run
    with other weights moves it aside instead of mixing its rows in."""
    import shutil

    bundle = tmp_path / "bundle"
    shutil.copytree(tiny_bundle, bundle)
    p = argparse.ArgumentParser()
    add_arguments(p)
    argv = ["--planner", "rule", "--trials", "1", "--seed", "5", "--out", str(tmp_path / "o"),
            "--models", str(bundle), "--workers", "1"]  # fmt: skip
    assert main(p.parse_args(argv)) == 0
    path = tmp_path / "o" / "rule_yas_north_ground_truth.csv"
    assert path.with_suffix(".content").is_file()
    meta = bundle / "metadata.json"
    meta.write_text(meta.read_text().replace('"test"', '"retrained"'))
    capsys.readouterr()
    assert main(p.parse_args(argv)) == 0
    assert "trials of other weights or circuit" in capsys.readouterr().out
    assert path.with_suffix(".old.csv").is_file() and len(_rows(path)) == 1
