"""The world model (S4): physical-limit indicators, ego dynamics, interaction and rollouts.

Public surface::

    LimitSettings, LimitUtilization, limit_utilization, eta_env, eta_tire, eta_control,
    eta_stability, eta_lim, r_des, stability_factor          S3.2 indicators (limits)
    WorldModel, WorldState, Futures, RolloutSettings, frenet_velocity
                                                              closed-loop rollouts S5.4 (rollout)
    OnlineWorldState, OnlineSettings, objects_from_opponents, opponents_from_objects,
    steady_history, with_present
                                                              live inputs of the rollout (online)
    WorldModelBundle, DEFAULT_BUNDLE, load_bundle, save_bundle, agent_envelope, load_envelope
                                                              the trained models on disk (bundle)
    EGO_COLUMNS, WORLD_COLUMNS, MAX_OPPONENTS, WORLD_HZ, RecordedEpisode, ego_sequence,
    load_episodes, load_manifest                              recorded episodes (dataset)

The learned models are sub-packages of their own, imported where trained or loaded (they
need torch, which this surface does not import): :mod:`racing.world_model.dynamics` (ego dynamics
S4.1) and :mod:`racing.world_model.interaction` (opponents S4.2), each with its model,
training, evaluation and persistence modules and its own ``__all__``. The envelope E0/E_t
and θ_dyn are the car's: :mod:`racing.vehicle`.
"""

from __future__ import annotations

from racing.world_model.bundle import (
    DEFAULT_BUNDLE,
    WorldModelBundle,
    agent_envelope,
    load_bundle,
    load_envelope,
    save_bundle,
)
from racing.world_model.dataset import (
    EGO_COLUMNS,
    MAX_OPPONENTS,
    WORLD_COLUMNS,
    WORLD_HZ,
    RecordedEpisode,
    ego_sequence,
    load_episodes,
    load_manifest,
)
from racing.world_model.limits import (
    LimitSettings,
    LimitUtilization,
    eta_control,
    eta_env,
    eta_lim,
    eta_stability,
    eta_tire,
    limit_utilization,
    r_des,
    stability_factor,
)
from racing.world_model.online import (
    OnlineSettings,
    OnlineWorldState,
    objects_from_opponents,
    opponents_from_objects,
    steady_history,
    with_present,
)
from racing.world_model.rollout import (
    Futures,
    RolloutSettings,
    WorldModel,
    WorldState,
    frenet_velocity,
)

__all__ = [
    "DEFAULT_BUNDLE",
    "EGO_COLUMNS",
    "MAX_OPPONENTS",
    "WORLD_COLUMNS",
    "WORLD_HZ",
    "Futures",
    "LimitSettings",
    "LimitUtilization",
    "OnlineSettings",
    "OnlineWorldState",
    "RecordedEpisode",
    "RolloutSettings",
    "WorldModel",
    "WorldModelBundle",
    "WorldState",
    "agent_envelope",
    "ego_sequence",
    "eta_control",
    "eta_env",
    "eta_lim",
    "eta_stability",
    "eta_tire",
    "frenet_velocity",
    "limit_utilization",
    "load_bundle",
    "load_envelope",
    "load_episodes",
    "load_manifest",
    "objects_from_opponents",
    "opponents_from_objects",
    "r_des",
    "save_bundle",
    "stability_factor",
    "steady_history",
    "with_present",
]
