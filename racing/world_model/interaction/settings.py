"""Settings of the interaction model (S4.2) and its training (S7.2)."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass

from racing.world_model.dataset import WORLD_HZ

__all__ = ["InteractionSettings"]


@dataclass(frozen=True)
class InteractionSettings:
    """Network size and training of the interaction model (S4.2, S7.2). No circuit: the
    track context is an input (:func:`~racing.world_model.interaction.track_context`)."""

    dt: float = 1.0 / WORLD_HZ  # [s] rollout step (the 10 Hz world rate, S8.2)
    horizon_steps: int = 30  # [-] H, training / evaluation horizon (3 s)
    hidden: int = 32  # [-] width of every MLP layer and of the attention
    latent: int = 8  # [-] size of the latent intention z_j
    sectors: int = 8  # [-] relative-bearing sectors of the slot embedding
    relevance_m: float = 100.0  # [m] evaluate / train on opponents within |Δs| ≤ this at t
    profile_a_lat: float = 22.0  # [m/s²] lateral acceleration of the context speed profile
    profile_a_acc: float = 8.0  # [m/s²] its acceleration limit
    profile_a_brake: float = 25.0  # [m/s²] its braking limit
    profile_v_max: float = 68.0  # [m/s] its top speed
    epochs: int = 60  # [-] passes over the training windows
    batch: int = 512  # [-] windows per gradient step
    lr: float = 5e-3  # [-] Adam learning rate (cosine-decayed to lr / 20)
    grad_clip: float = 1.0  # [-] gradient-norm clip
    velocity_weight: float = 0.2  # [s] weight of the velocity error [m/s] in the loss [m]
    horizon_weight: float = (
        1.0  # [-] step k's loss weight ∝ 1 + this · k/H (> 0: the far steps, FDE)
    )
    max_train_s: float = 1500.0  # [s] wall-clock budget of train_interaction
    seed: int = 0  # [-] torch seed of initialisation and shuffling

    def __post_init__(self) -> None:
        positive = (
            "dt",
            "lr",
            "grad_clip",
            "max_train_s",
            "relevance_m",
            "profile_a_lat",
            "profile_a_acc",
            "profile_a_brake",
            "profile_v_max",
        )
        for name in positive:
            if not getattr(self, name) > 0.0:
                raise ValueError(
                    f"InteractionSettings.{name} must be > 0, got {getattr(self, name)}"
                )
        for name in ("horizon_steps", "hidden", "latent", "sectors", "epochs", "batch"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"InteractionSettings.{name} must be an int ≥ 1, got {v!r}")
        if self.sectors < 2:
            raise ValueError(f"InteractionSettings.sectors must be ≥ 2, got {self.sectors}")
        for name in ("velocity_weight", "horizon_weight"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name} must be ≥ 0, got {getattr(self, name)}")

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> InteractionSettings:
        data = json.loads(text)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown InteractionSettings keys {unknown}; known: {sorted(known)}")
        return cls(**data)
