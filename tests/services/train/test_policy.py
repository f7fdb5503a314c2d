"""limitrace train policy, end to end on a tiny budget: D_real recorded and cached, D_wm
imagined, the three learners written with metadata the planner loads, and bench learning."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from racing.planning.learned import load_actor
from racing.planning.policy_state import STATE_DIM
from services.train.policy import TrainPolicySettings, add_arguments, main


def _args(tmp_path: Path) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_arguments(p)
    return p.parse_args(
        ["--episodes", "2", "--wm-episodes", "2", "--steps", "40", "--sac-rounds", "2",
         "--holdout", "2", "--workers", "1", "--seed-base", "20000",
         "--data", str(tmp_path / "real"), "--out", str(tmp_path / "policy")]
    )  # fmt: skip


def test_a_tiny_training_run_writes_three_loadable_policies(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(_args(tmp_path)) == 0
    meta = json.loads((tmp_path / "policy" / "metadata.json").read_text())
    assert set(meta) == {"world_model", "bc", "sac"}
    for name, m in meta.items():
        actor = load_actor(name, tmp_path / "policy")
        assert actor.state_dim == STATE_DIM
        a = actor(np.zeros(STATE_DIM))
        assert a.shape == (2,) and np.all(np.abs(a) <= 1.0)
        assert m["steps"] == 40 and m["episodes"] == 1 and m["held_out_episodes"] == 1
        assert len(m["data_sha256"]) == 16 and m["curves"]
    assert meta["world_model"]["transitions_wm"] > 0  # D = D_real ∪ D_wm
    assert len(meta["sac"]["online"]) == 2  # two collect-then-update rounds
    assert "td_error" in meta["world_model"]["held_out"]
    # the episodes are cached: a second run records none
    assert len(list((tmp_path / "real").glob("episode_*.npz"))) == 2
    capsys.readouterr()
    assert main(_args(tmp_path)) == 0
    out = capsys.readouterr().out
    assert "2 episodes on record" in out and "D_wm: " in out and "on record" in out

    from benchmarks.learning import add_arguments as bench_args
    from benchmarks.learning import main as bench_main

    p = argparse.ArgumentParser()
    bench_args(p)
    doc = tmp_path / "learning.md"
    argv = ["--models", str(tmp_path / "policy"), "--doc", str(doc), "--plots", str(tmp_path)]
    assert bench_main(p.parse_args(argv)) == 0
    assert "SAC (online)" in doc.read_text() and (tmp_path / "learning_curves.png").exists()


def test_bad_settings_say_what_is_wrong() -> None:
    with pytest.raises(ValueError, match="--learners"):
        TrainPolicySettings(learners=("ppo",))
    with pytest.raises(ValueError, match="--sac-rounds"):
        TrainPolicySettings(episodes=4, sac_rounds=9)
    with pytest.raises(ValueError, match="--sigmas"):
        TrainPolicySettings(sigmas=(-0.1,))
