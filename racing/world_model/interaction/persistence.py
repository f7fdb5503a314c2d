"""Saving and loading the interaction model (``interaction.pt`` of a bundle, DESIGN §7)."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from racing.world_model.interaction.model import InteractionModel
from racing.world_model.interaction.settings import InteractionSettings

__all__ = ["FORMAT", "load", "save"]

# /2: the track context is an input (κ ahead and the widths added), the weights hold no
# circuit; /3: the opponents' observed acceleration is an input (its encoder is wider, τ
# added). An older file cannot be read into the /3 network
FORMAT = "limitrace.interaction/3"


def save(
    model: InteractionModel, path: str | Path, metadata: Mapping[str, Any] | None = None
) -> None:
    """Write ``{format, settings (JSON), state_dict, metadata (JSON)}`` with torch.save."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    torch.save(
        {
            "format": FORMAT,
            "settings": model.settings.to_json(),
            "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
            "metadata": json.dumps(dict(metadata or {}), sort_keys=True),
        },
        path,
    )


def load(path: str | Path) -> tuple[InteractionModel, dict[str, Any]]:
    """Read a file written by :func:`save` (``torch.load(weights_only=True)``)."""
    data = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        got = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise ValueError(
            f"{path}: not an interaction model of this version (format {got!r}, want "
            f"{FORMAT!r}); train one with `limitrace train world-model`"
        )
    model = InteractionModel(InteractionSettings.from_json(data["settings"]))
    state = data["state_dict"]
    dtype = next(iter(state.values())).dtype
    model.to(dtype)
    model.load_state_dict(state)
    model.eval()
    meta: dict[str, Any] = json.loads(data["metadata"])
    return model, meta
