"""The trained world model as shipped in ``models/world_model/`` (DESIGN §7).

Files of a bundle folder::

    ego_dynamics.pt   EgoDynamicsModel (S4.1), ``racing.world_model.dynamics.save``
    interaction.pt    InteractionModel (S4.2), ``racing.world_model.interaction.save``
    envelope.npz      E0 on its speed grid (Algorithm alg_nominal_ggv from the identified θ_dyn)
    metadata.json     version, command, seed, data hashes, training metrics, timings

``limitrace train world-model`` writes it (:func:`save_bundle`); the world-model server
loads it (:func:`load_bundle`) and serves the numpy kernels of both models.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from racing.vehicle.envelope import EnvelopeGrid

if TYPE_CHECKING:
    from racing.track import Track
    from racing.world_model.rollout import RolloutSettings, WorldModel

__all__ = ["BUNDLE_FILES", "DEFAULT_BUNDLE", "WorldModelBundle", "load_bundle", "save_bundle"]

BUNDLE_FILES = ("ego_dynamics.pt", "interaction.pt", "envelope.npz", "metadata.json")
#: where the shipped bundle lives, relative to the repository root
DEFAULT_BUNDLE = Path(__file__).resolve().parents[2] / "models" / "world_model"
_GRID_KEYS = ("speeds", "a_x_max_acc", "a_x_max_dec", "a_y_max", "c")


@dataclass
class WorldModelBundle:
    """The loaded models (torch modules), E0 and the metadata."""

    dynamics: Any  # racing.world_model.dynamics.EgoDynamicsModel
    interaction: Any  # racing.world_model.interaction.InteractionModel
    E0: EnvelopeGrid
    metadata: dict[str, Any]
    path: Path | None = None

    @property
    def version(self) -> str:
        """``world_model/<version>`` as the replies name the model."""
        return f"world_model/{self.metadata.get('version', 'untracked')}"

    def world_model(self, track: Track, settings: RolloutSettings | None = None) -> WorldModel:
        """The rollout W^H of the numpy kernels on ``track``: the bundle holds no circuit,
        its interaction model runs on this one's context (S4.2)."""
        from racing.world_model.interaction import track_context  # (torch, as the bundle)
        from racing.world_model.rollout import RolloutSettings, WorldModel

        p = self.dynamics.params()
        context = track_context(track, self.interaction.settings)
        return WorldModel(
            self.dynamics.kernel(),
            track,
            self.interaction.kernel(context),
            settings or RolloutSettings(),
            lf_lr=(p.l_f, p.l_r),
        )


def save_bundle(bundle: WorldModelBundle, folder: str | Path) -> Path:
    """Write the four files into ``folder`` (created if needed); returns the folder."""
    from racing.world_model import dynamics, interaction

    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    dynamics.save(bundle.dynamics, out / "ego_dynamics.pt", bundle.metadata.get("dynamics"))
    interaction.save(bundle.interaction, out / "interaction.pt", bundle.metadata.get("interaction"))
    g = bundle.E0
    arrays: dict[str, Any] = {k: np.asarray(getattr(g, k)) for k in _GRID_KEYS}
    np.savez(out / "envelope.npz", mu_ref=np.float64(g.mu_ref), **arrays)
    (out / "metadata.json").write_text(json.dumps(bundle.metadata, indent=2) + "\n")
    return out


def load_bundle(folder: str | Path | None = None) -> WorldModelBundle:
    """Read a bundle folder (the shipped one if None).

    Raises FileNotFoundError naming the missing files and the command that makes them.
    """
    from racing.world_model import dynamics, interaction

    path = Path(folder) if folder is not None else DEFAULT_BUNDLE
    missing = [f for f in BUNDLE_FILES if not (path / f).is_file()]
    if missing:
        raise FileNotFoundError(
            f"{path}: missing {', '.join(missing)}; `limitrace train world-model` builds them"
        )
    dyn = dynamics.load(path / "ego_dynamics.pt").model
    inter, _ = interaction.load(path / "interaction.pt")
    with np.load(path / "envelope.npz") as z:
        grid = EnvelopeGrid(
            **{k: np.asarray(z[k], dtype=np.float64) for k in _GRID_KEYS},
            mu_ref=float(z["mu_ref"]),
        )
    metadata = json.loads((path / "metadata.json").read_text())
    return WorldModelBundle(dyn, inter, grid, metadata, path)
