"""Where sweeps run (services/harness/engine.py): the local pool and a local Ray agree."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from benchmarks.scenarios import run_trials
from services.harness.engine import (
    ContentMismatchError,
    EngineSettings,
    _checked,
    content_of,
    run_jobs,
)
from services.harness.trial import TrialSettings

TIMING = ("wall_s", "cycle_p50_ms", "cycle_p95_ms")  # the only columns a machine may change


def _square(x: int) -> int:
    return x * x


def test_the_local_pool_and_a_local_ray_give_the_same_trials(
    tmp_path: Path, tiny_bundle: Path
) -> None:
    trial = TrialSettings(planner="world_model", models=str(tiny_bundle), max_sim_s=3.0)
    seeds = [0, 1, 2]
    rows = {
        engine: run_trials(
            trial, seeds, tmp_path / f"{engine}.csv", engine=EngineSettings(engine=engine)
        )
        for engine in ("local", "ray")
    }
    for local, ray in zip(rows["local"], rows["ray"], strict=True):
        assert local["distance_m"] > 20.0  # the trial drove
        assert {k: v for k, v in local.items() if k not in TIMING} == {
            k: v for k, v in ray.items() if k not in TIMING
        }
    assert [r["seed"] for r in rows["ray"]] == seeds


def test_results_come_back_in_job_order() -> None:
    jobs = [(x,) for x in (5, 1, 4, 2, 3)]
    out = list(run_jobs(_square, jobs, EngineSettings(workers=2), track="yas_north"))
    assert out == [25, 1, 16, 4, 9]


def test_a_worker_refuses_a_job_whose_weights_are_not_the_drivers(
    tmp_path: Path, tiny_bundle: Path
) -> None:
    bundle = tmp_path / "bundle"
    shutil.copytree(tiny_bundle, bundle)
    expected = content_of("yas_north", models=bundle)
    assert _checked(_square, (3,), expected, "yas_north", str(bundle)) == 9
    (bundle / "metadata.json").write_text('{"version": "retrained"}\n')
    with pytest.raises(ContentMismatchError, match=r"metadata\.json"):
        _checked(_square, (3,), expected, "yas_north", str(bundle))


def test_the_content_names_the_circuit_and_every_model_file(tiny_bundle: Path) -> None:
    c = content_of("yas_north", models=tiny_bundle)
    names = [n for n, _ in c.files]
    assert any(n.endswith("yas_north.csv") for n in names)
    assert any(n.startswith("models/world_model/") for n in names)  # the shipped weights
    assert any(n.endswith("ego_dynamics.pt") and str(tiny_bundle) in n for n in names)
    assert content_of("yas_north", models=tiny_bundle).digest == c.digest
    assert content_of("yas_marina", models=tiny_bundle).digest != c.digest


def test_clear_errors_for_bad_engine_settings(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="engine must be one of"):
        EngineSettings(engine="spark")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="workers"):
        EngineSettings(workers=0)
    with pytest.raises(ValueError, match="needs --engine ray"):
        EngineSettings(address="10.0.0.1:6379")
    with pytest.raises(FileNotFoundError, match="no such world-model bundle"):
        content_of("yas_north", models=tmp_path / "missing")
