"""limitrace record: one seeded episode on disk, its manifest, deterministic content."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from services.train.record import EGO_COLUMNS, RecordSettings, add_arguments, main, record_episode


def test_an_episode_is_written_with_its_manifest(tmp_path: Path) -> None:
    p = argparse.ArgumentParser()
    add_arguments(p)
    args = p.parse_args(
        [
            "--episodes",
            "1",
            "--seed",
            "3",
            "--out",
            str(tmp_path),
            "--duration-s",
            "2",
            "--workers",
            "1",
        ]
    )
    assert main(args) == 0
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    (row,) = manifest["episodes"]
    assert row["file"] == "episode_00003.npz" and len(row["sha256"]) == 64
    data = np.load(tmp_path / row["file"])
    ego, world, action = data["ego"], data["world"], data["action"]
    assert ego.shape[1] == len(EGO_COLUMNS) and 95 <= ego.shape[0] <= 101  # 2 s at 50 Hz
    # 10 Hz: every 5th ego sample, the first included
    assert world.shape[1:] == (5, 5) and world.shape[0] == action.shape[0] == -(-len(ego) // 5)
    assert world[:, 0, 4].all()  # the ego is always present
    meta = json.loads(str(data["meta"]))
    assert meta["seed"] == 3 and 0.75 <= meta["rho"] <= 0.95 and meta["behaviours"]
    assert np.all(np.diff(ego[:, 0]) > 0) and np.isfinite(ego).all()
    assert manifest["ego_samples"] == ego.shape[0] and manifest["data_hash"]


def test_the_same_seed_gives_the_same_data(tmp_path: Path) -> None:
    st = RecordSettings(duration_s=1.0)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a = record_episode(5, st, tmp_path / "a")
    b = record_episode(5, st, tmp_path / "b")
    ea, eb = (np.load(tmp_path / d / a["file"])["ego"] for d in ("a", "b"))
    np.testing.assert_array_equal(ea, eb)
    assert a["rho"] == b["rho"]


def test_settings_are_validated() -> None:
    with pytest.raises(ValueError, match="rho"):
        RecordSettings(rho=(0.9, 0.5))


def test_missing_data_is_recorded_once_then_reused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """What `limitrace bench world-model` and `train` call on a fresh clone."""
    from services.train.record import ensure_recorded

    folder = tmp_path / "held_out"
    first = ensure_recorded(folder, (7, 1))
    assert (
        "no recorded data; recording 1 episodes on yas_north from seed 7" in capsys.readouterr().out
    )
    assert len(first["episodes"]) == 1 and (folder / "manifest.json").is_file()
    again = ensure_recorded(folder, (7, 1))
    assert again == first and "recording" not in capsys.readouterr().out


def test_a_rerun_records_only_what_is_missing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Episodes already on disk under the same settings are kept (files untouched); a
    changed setting or a truncated file is recorded again."""

    def record(episodes: int, *extra: str) -> dict[str, object]:
        p = argparse.ArgumentParser()
        add_arguments(p)
        argv = ["--episodes", str(episodes), "--seed", "0", "--out", str(tmp_path)]
        assert main(p.parse_args([*argv, "--duration-s", "1", "--workers", "1", *extra])) == 0
        return json.loads((tmp_path / "manifest.json").read_text())

    two = record(2)
    first = (tmp_path / "episode_00000.npz").stat().st_mtime_ns
    three = record(3)
    assert "2 of the 3 episodes on record, 1 to record" in capsys.readouterr().out
    assert three["episodes"][:2] == two["episodes"] and len(three["episodes"]) == 3
    assert (tmp_path / "episode_00000.npz").stat().st_mtime_ns == first
    (tmp_path / "episode_00001.npz").write_bytes(b"truncated")
    record(3)
    assert "2 of the 3 episodes on record, 1 to record" in capsys.readouterr().out
    record(3, "--rho", "0.5", "0.6")  # another line for every seed: all again
    assert "on record" not in capsys.readouterr().out
