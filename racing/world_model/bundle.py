"""The trained world model as shipped in ``models/world_model/`` (DESIGN §7).

Files of a bundle folder::

    ego_dynamics.pt   EgoDynamicsModel (S4.1), ``racing.world_model.dynamics.save``
    interaction.pt    InteractionModel (S4.2), ``racing.world_model.interaction.save``
    envelope.npz      E0 on its speed grid (Algorithm alg_nominal_ggv from the identified θ_dyn)
                      and the exploration factor ρ_e (3,) dec, acc, lateral (S4.4; ones if
                      the file has none)
    metadata.json     version, command, seed, data hashes, training metrics, timings

``limitrace train world-model`` and ``limitrace refine`` write it (:func:`save_bundle`); the
world-model server loads it (:func:`load_bundle`) and serves the numpy kernels of both
models. The planner and the controller read only its envelope (:func:`agent_envelope`,
numpy alone): the agent plans its racing line and tracks under ρ_e ⊙ E0(θ_dyn), the
envelope it identified and explored, never under the simulated car's own parameters.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from racing.vehicle.envelope import Envelope, EnvelopeGrid

if TYPE_CHECKING:
    from racing.track import Track
    from racing.world_model.rollout import RolloutSettings, WorldModel

__all__ = [
    "BUNDLE_FILES",
    "DEFAULT_BUNDLE",
    "WorldModelBundle",
    "agent_envelope",
    "load_bundle",
    "load_envelope",
    "save_bundle",
]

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
    rho_e: tuple[float, float, float] = (1.0, 1.0, 1.0)  # [-] dec, acc, lateral (S4.4)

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
    rho_e = np.asarray(bundle.rho_e, dtype=np.float64)
    np.savez(out / "envelope.npz", mu_ref=np.float64(g.mu_ref), rho_e=rho_e, **arrays)
    (out / "metadata.json").write_text(json.dumps(bundle.metadata, indent=2) + "\n")
    return out


def load_bundle(folder: str | Path | None = None) -> WorldModelBundle:
    """Read a bundle folder (the shipped one if None or "").

    Raises FileNotFoundError naming the missing files and the command that makes them.
    """
    from racing.world_model import dynamics, interaction

    path = Path(folder) if folder else DEFAULT_BUNDLE
    missing = [f for f in BUNDLE_FILES if not (path / f).is_file()]
    if missing:
        raise FileNotFoundError(
            f"{path}: missing {', '.join(missing)}; `limitrace train world-model` builds them"
        )
    dyn = dynamics.load(path / "ego_dynamics.pt").model
    inter, _ = interaction.load(path / "interaction.pt")
    grid, rho_e = _read_envelope(path / "envelope.npz")
    metadata = json.loads((path / "metadata.json").read_text())
    return WorldModelBundle(dyn, inter, grid, metadata, path, rho_e)


def _read_envelope(file: Path) -> tuple[EnvelopeGrid, tuple[float, float, float]]:
    with np.load(file) as z:
        grid = EnvelopeGrid(
            **{k: np.asarray(z[k], dtype=np.float64) for k in _GRID_KEYS},
            mu_ref=float(z["mu_ref"]),
        )
        rho = np.asarray(z["rho_e"], dtype=np.float64) if "rho_e" in z.files else np.ones(3)
    if rho.shape != (3,) or not np.all(np.isfinite(rho)) or np.any(rho <= 0):
        raise ValueError(f"{file}: rho_e must be three positive factors, got {rho}")
    return grid, (float(rho[0]), float(rho[1]), float(rho[2]))


def load_envelope(folder: str | Path | None = None) -> Envelope:
    """The bundle's ρ_e ⊙ E0 (eq. supp_online_envelope at ρ_a = 1) from its ``envelope.npz``
    alone (the shipped bundle if None); FileNotFoundError if the file is missing."""
    path = Path(folder) if folder else DEFAULT_BUNDLE
    file = path / "envelope.npz"
    if not file.is_file():
        raise FileNotFoundError(f"{file}: missing; `limitrace train world-model` builds it")
    grid, rho_e = _read_envelope(file)
    return Envelope(grid, rho_e=rho_e, mu=grid.mu_ref)


_AGENT: dict[tuple[str, int], Envelope] = {}


def agent_envelope(models: str | Path | None = None) -> Envelope:
    """The envelope the agent plans and tracks under before any E_t arrives: the bundle's
    ρ_e ⊙ E0(θ_dyn) (:func:`load_envelope`), cached per process and per file version."""
    file = (Path(models) if models else DEFAULT_BUNDLE) / "envelope.npz"
    key = (str(file.resolve()), file.stat().st_mtime_ns if file.is_file() else 0)
    if key not in _AGENT:
        _AGENT[key] = load_envelope(file.parent)
    return _AGENT[key]
