"""Saving and loading the ego-dynamics model (``ego_dynamics.pt`` of a bundle, DESIGN §7)."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch

from racing.vehicle import SingleTrackParams
from racing.world_model.dynamics.model import EgoDynamicsModel
from racing.world_model.dynamics.settings import DynamicsSettings, _settings_dict

__all__ = ["FORMAT", "LoadedDynamics", "load", "save"]

FORMAT = "limitrace.ego_dynamics/2"


@dataclass(frozen=True)
class LoadedDynamics:
    """What :func:`load` returns."""

    model: EgoDynamicsModel
    metadata: dict[str, Any]  # the JSON-serialisable dict given to save()


def save(model: EgoDynamicsModel, path: str | Path, metadata: dict[str, Any] | None = None) -> None:
    """Write the state dict, the settings, the nominal θ_dyn (with peak forces and aero
    gains) and ``metadata`` (must be JSON-serialisable) with ``torch.save``."""
    meta = dict(metadata or {})
    json.dumps(meta)  # fail here, not at load time
    payload = {
        "format": FORMAT,
        "settings": json.dumps(_settings_dict(model.settings)),
        "nominal": json.dumps(asdict(model.nominal)),
        "F_y_max": json.dumps(model.F_y_max),
        "aero": json.dumps(list(model.aero)),
        "dtype": str(next(model.parameters()).dtype).removeprefix("torch."),
        "metadata": json.dumps(meta),
        "state_dict": model.state_dict(),
    }
    torch.save(payload, Path(path))


def load(path: str | Path) -> LoadedDynamics:
    """Read a model written by :func:`save` (``weights_only`` loading)."""
    payload = torch.load(Path(path), map_location="cpu", weights_only=True)
    if payload.get("format") != FORMAT:
        raise ValueError(f"{path}: not a {FORMAT} file (got {payload.get('format')!r})")
    raw: dict[str, Any] = {
        k: tuple(v) if isinstance(v, list) else v
        for k, v in json.loads(payload["settings"]).items()
    }
    settings = DynamicsSettings(**raw)
    nominal = SingleTrackParams(**json.loads(payload["nominal"]))
    F_y_max = json.loads(payload["F_y_max"])
    aero = json.loads(payload["aero"])
    model = EgoDynamicsModel(
        settings,
        nominal,
        F_y_max=tuple(F_y_max) if F_y_max is not None else None,
        aero=(float(aero[0]), float(aero[1])),
        dtype=getattr(torch, payload["dtype"]),
    )
    model.load_state_dict(payload["state_dict"])
    model.eval()
    return LoadedDynamics(model=model, metadata=json.loads(payload["metadata"]))
