"""A known-answer ego-dynamics kernel for the rollout and planner tests: the nominal
single-track model (racing.vehicle.single_track) behind the DynamicsStepper interface."""

from __future__ import annotations

from typing import Any

import numpy as np

from racing.vehicle import single_track_fit
from racing.vehicle.single_track import SingleTrackParams, step

FIT = single_track_fit(vx=40.0)
PARAMS = SingleTrackParams(m=FIT.m, I_z=FIT.I_z, l_f=FIT.l_f, l_r=FIT.l_r, C_f=FIT.C_f, C_r=FIT.C_r)


class PhysicsStepper:
    """``start`` keeps the last state; ``step`` is 4 Euler substeps of the nominal model."""

    dt = 0.05
    h = 2

    def start(self, x_hist: np.ndarray, u_hist: np.ndarray) -> Any:
        return x_hist[:, -1].copy()

    def step(self, carry: Any, u: np.ndarray) -> tuple[Any, np.ndarray]:
        x = step(carry, u, PARAMS, self.dt, substeps=4)
        return x, x
