"""The learned ego-dynamics model (S4.1, eq. supp_wm_dyn): a differentiable single-track
backbone f_dyn plus a bounded residual f_res, its training (S7, eq. supp_s7_update_dyn),
evaluation (S3.1, eq. supp_ego_rmse) and persistence. Needs torch; the world-model package
surface (:mod:`racing.world_model`) does not import it.

Modules::

    settings     DynamicsSettings, BackboneParams (θ_dyn in SI units), the model names
    equations    the equations once, over numpy or torch (the state layout is documented there)
    model        EgoDynamicsModel (torch) and DynamicsKernel (its numpy float64 snapshot)
    data         Episodes and the training / evaluation windows
    training     train_dynamics → TrainingReport
    evaluation   evaluate_rmse → ChannelRMSE
    persistence  save, load → LoadedDynamics (``ego_dynamics.pt``)

State x = [X, Y, psi, vx, vy, r] (..., 6), input u = [a_x, delta] (..., 2), SI units.
"""

from __future__ import annotations

from racing.world_model.dynamics.data import Episodes
from racing.world_model.dynamics.evaluation import ChannelRMSE, evaluate_rmse
from racing.world_model.dynamics.model import (
    DynamicsKernel,
    EgoDynamicsModel,
    FusedDynamics,
    ResidualNet,
    SingleTrackTorch,
)
from racing.world_model.dynamics.persistence import FORMAT, LoadedDynamics, load, save
from racing.world_model.dynamics.settings import (
    ACTUATOR_MODELS,
    RMSE_CHANNELS,
    TIRE_MODELS,
    BackboneParams,
    DynamicsSettings,
)
from racing.world_model.dynamics.training import TrainingReport, train_dynamics

__all__ = [
    "ACTUATOR_MODELS",
    "FORMAT",
    "RMSE_CHANNELS",
    "TIRE_MODELS",
    "BackboneParams",
    "ChannelRMSE",
    "DynamicsKernel",
    "DynamicsSettings",
    "EgoDynamicsModel",
    "Episodes",
    "FusedDynamics",
    "LoadedDynamics",
    "ResidualNet",
    "SingleTrackTorch",
    "TrainingReport",
    "evaluate_rmse",
    "load",
    "save",
    "train_dynamics",
]
