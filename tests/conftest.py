"""Shared fixtures: repository paths, free ports, an embedded Zenoh router."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from services.fleet.observe import free_port

REPO = Path(__file__).resolve().parents[1]


def pytest_sessionstart(session: pytest.Session) -> None:
    """Compile the numba kernels (or load them from numba's cache) once, before any test.

    On a fresh clone the first compile takes tens of seconds, and numba's compiler, run
    inside a test, lets an unclosed-file ResourceWarning surface as an unraisable exception
    (warnings are errors in this suite). A one-second scenario trial (world model, planner,
    CiLQR), the estimation kernels and the ground walk of perception, compiled here with
    warnings ignored, take that out of the tests."""
    import gc
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import numpy as np

        import racing.estimation  # noqa: F401 - its kernels compile at import
        from racing.perception.kernels import ground_walk
        from services.harness.trial import TrialSettings, run_trial

        ground_walk(np.zeros((1, 2)), 0, 1.0, 0.1, 0.1)

        run_trial(0, TrialSettings(planner="world_model", max_sim_s=1.0))
        gc.collect()


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO


@pytest.fixture(scope="session")
def shared_tracks() -> Path:
    """The shipped TUM racetrack-database circuits (``<Track>.csv``, ``racelines/``)."""
    from racing.track.io import TUM_DIR

    return TUM_DIR


@pytest.fixture
def router_endpoint() -> Iterator[str]:
    """A Zenoh router embedded in the test process, on a free loopback port."""
    import zenoh

    from services.runtime import ZenohSettings, zenoh_config

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(zenoh_config(ZenohSettings(mode="router", listen=(endpoint,))))
    try:
        yield endpoint
    finally:
        router.close()


@pytest.fixture
def client_session(router_endpoint: str) -> Iterator[object]:
    import zenoh

    from services.runtime import ZenohSettings, zenoh_config

    sess = zenoh.open(zenoh_config(ZenohSettings(connect=(router_endpoint,))))
    try:
        yield sess
    finally:
        sess.close()


PYTHON = sys.executable


@pytest.fixture(scope="session")
def tiny_bundle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An untrained bundle (the backbone with a zero residual, an untrained interaction
    model) written and read through the real save/load path."""
    from racing.vehicle import car_envelope
    from racing.world_model import WorldModelBundle, dynamics, interaction, save_bundle

    folder = tmp_path_factory.mktemp("bundle")
    b = WorldModelBundle(
        dynamics.EgoDynamicsModel(dynamics.DynamicsSettings(hidden=(16,))),
        interaction.InteractionModel(interaction.InteractionSettings()),
        car_envelope().E0,
        {"version": "test", "command": "tests", "data": {"train": {"data_hash": "0" * 64}}},
    )
    save_bundle(b, folder)
    return folder
