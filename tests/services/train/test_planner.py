"""limitrace train planner: the realised futures as best-of-K targets, and a tiny run end to
end that writes a φ the learned candidates load."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from racing.planning.delta_net import LearnedDeltaPlanner, load_delta_net
from services.train.planner import TrainPlannerSettings, add_arguments, episode_samples, main


def _episode(s: np.ndarray, l: np.ndarray, reach: float, M: int) -> dict[str, np.ndarray]:  # noqa: E741
    n = s.size
    return {
        "s": s, "l": l, "reach": np.full(n, reach), "l_ref": np.zeros((n, M)),
        "ego": np.zeros((n, 30)), "opp": np.zeros((n, 4, 40)),
        "opp_mask": np.zeros((n, 4), bool), "track": np.zeros((n, M, 7)),
        "geometric": np.zeros((n, 9, M)),
    }  # fmt: skip


def test_targets_are_the_driven_offsets_at_the_knots_the_future_reaches() -> None:
    L = 95.0
    ahead = np.arange(11) * 10.0  # 0 … 100 m driven, across the line at 95 m
    z = _episode(ahead % L, 0.1 * ahead, reach=40.0, M=4)  # drifting left 0.1 m per m
    z["l_ref"][:] = 0.5  # τ_ref 0.5 m left of the centreline
    d = episode_samples(z, L)
    # the last frame has no future; frames 7, 8, 9 reach only some knots
    assert d["target"].shape == (10, 4)
    np.testing.assert_allclose(d["target"][0], [0.5, 1.5, 2.5, 3.5])  # 0.1 (10 … 40) − 0.5
    np.testing.assert_array_equal(d["mask"][7], [1, 1, 1, 0])  # 80, 90, 100 but not 110 m
    np.testing.assert_array_equal(d["mask"][9], [1, 0, 0, 0])
    np.testing.assert_allclose(d["target"][9, 0], 10.0 - 0.5)
    assert np.all(d["target"][d["mask"] == 0] == 0.0)


def test_a_car_that_stops_keeps_its_place_in_space() -> None:
    ahead = np.array([0.0, 10.0, 20.0, 20.0, 19.9, 20.0])  # stopped, rocked back 0.1 m
    d = episode_samples(_episode(ahead, np.zeros(6), reach=20.0, M=2), 1000.0)
    np.testing.assert_array_equal(d["mask"][:2], [[1, 1], [1, 0]])  # never more than 20 m
    assert d["target"].shape[0] == 2  # frames at 20 m see no path ahead


def _args(tmp_path: Path) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_arguments(p)
    return p.parse_args(
        ["--episodes", "2", "--steps", "30", "--holdout", "2", "--workers", "1",
         "--seed-base", "30000", "--data", str(tmp_path / "real"),
         "--out", str(tmp_path / "planner"), "--plots", str(tmp_path / "img")]
    )  # fmt: skip


def test_a_tiny_training_run_writes_a_loadable_delta_planner(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(_args(tmp_path)) == 0
    meta = json.loads((tmp_path / "planner" / "metadata.json").read_text())
    assert meta["episodes"] == 1 and meta["held_out_episodes"] == 1 and meta["samples"] > 50
    assert meta["command"].startswith("limitrace train planner --episodes 2")
    held = meta["held_out"]
    # τ_ref alone is one of the geometric modes: the manifold can only do better
    assert held["geometric_rmse_m"] <= held["hold_rmse_m"] + 1e-9
    assert held["deployed_rmse_m"] <= held["hold_rmse_m"] + 1e-9
    assert (tmp_path / "img" / "delta_modes.png").stat().st_size > 10_000
    net = load_delta_net(tmp_path / "planner")
    LearnedDeltaPlanner(net=net)
    # cached: a second run records nothing
    files = sorted((tmp_path / "real").glob("episode_*.npz"))
    assert len(files) == 2
    stamps = [f.stat().st_mtime_ns for f in files]
    assert main(_args(tmp_path)) == 0
    assert "2 episodes on record" in capsys.readouterr().out
    assert [f.stat().st_mtime_ns for f in files] == stamps


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="holdout 1"):
        TrainPlannerSettings(holdout=1)
    with pytest.raises(ValueError, match="episodes"):
        TrainPlannerSettings(episodes=1)
