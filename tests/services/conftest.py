"""Fixtures of the service tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from racing.vehicle import car_envelope
from racing.world_model import WorldModelBundle, dynamics, interaction, save_bundle


@pytest.fixture(scope="session")
def tiny_bundle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An untrained bundle (the backbone with a zero residual, an untrained interaction
    model) written and read through the real save/load path."""
    folder = tmp_path_factory.mktemp("bundle")
    b = WorldModelBundle(
        dynamics.EgoDynamicsModel(dynamics.DynamicsSettings(hidden=(16,))),
        interaction.InteractionModel(interaction.InteractionSettings()),
        car_envelope().E0,
        {"version": "test", "command": "tests", "data": {"train": {"data_hash": "0" * 64}}},
    )
    save_bundle(b, folder)
    return folder
