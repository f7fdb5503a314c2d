"""A small known envelope shared by the controller tests."""

from __future__ import annotations

import numpy as np

from racing.vehicle.envelope import Envelope, EnvelopeGrid


def linear_envelope() -> Envelope:
    """Limits linear in speed from 0 to 80 m/s: a_x,acc 10 → 5, a_x,dec 20 → 30,
    a_y 15 → 25 m/s², c = 2."""
    v = np.array([0.0, 80.0])
    return Envelope(
        EnvelopeGrid(
            v,
            np.array([10.0, 5.0]),
            np.array([20.0, 30.0]),
            np.array([15.0, 25.0]),
            np.array([2.0, 2.0]),
        )
    )
