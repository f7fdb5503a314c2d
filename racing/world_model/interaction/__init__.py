"""Interaction prediction (S4.2): an attention-based model of how the opponents move over
the next H steps given the world state at t and the ego candidate's future, its training
(S7.2, eq. supp_s7_update_int), evaluation (ADE / FDE, S3.1) and persistence. Needs torch;
the world-model package surface (:mod:`racing.world_model`) does not import it.

Modules::

    settings     InteractionSettings
    equations    the network's math once, over numpy or torch (the model is described there)
    model        InteractionModel (torch), InteractionKernel (numpy float64), constant_velocity,
                 TrackContext, track_context
    data         InteractionWindows, windows
    training     train_interaction → InteractionTrainReport
    evaluation   displacement_errors → DisplacementErrors, evaluate → InteractionMetrics
    persistence  save, load (``interaction.pt``)

Agent states are ``[s, l, v_s, v_l]`` [m, m, m/s, m/s] in track (Frenet) coordinates,
docs/conventions.md.
"""

from __future__ import annotations

from racing.world_model.interaction.data import InteractionWindows, windows
from racing.world_model.interaction.evaluation import (
    DisplacementErrors,
    InteractionMetrics,
    displacement_errors,
    evaluate,
)
from racing.world_model.interaction.model import (
    InteractionKernel,
    InteractionModel,
    TrackContext,
    constant_velocity,
    track_context,
)
from racing.world_model.interaction.persistence import FORMAT, load, save
from racing.world_model.interaction.settings import InteractionSettings
from racing.world_model.interaction.training import InteractionTrainReport, train_interaction

__all__ = [
    "FORMAT",
    "DisplacementErrors",
    "InteractionKernel",
    "InteractionMetrics",
    "InteractionModel",
    "InteractionSettings",
    "InteractionTrainReport",
    "InteractionWindows",
    "TrackContext",
    "constant_velocity",
    "displacement_errors",
    "evaluate",
    "load",
    "save",
    "track_context",
    "train_interaction",
    "windows",
]
