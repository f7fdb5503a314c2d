"""What every trajectory-tracking controller takes and returns (S6), so CiLQR and the
OSQP MPC are interchangeable by name (STYLE 7).

State x = [X, Y, ψ, v_x, v_y, r] (eq. supp_control_state), input u = [a_x, δ]
(eq. supp_control_input); frames and signs per docs/conventions.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from racing.vehicle.envelope import Envelope

__all__ = ["ControlProblem", "ControlSolution", "TrackingController"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class ControlProblem:
    """One receding-horizon problem with H steps of ``dt``.

    Road boundaries (Table supp_box_constraints, "Lateral upper/lower") are given per
    reference point k as ``road[k] = (n_x, n_y, d_max, d_min)``: the unit left normal n̂ of
    the reference line at x_ref[k] and the admissible signed lateral distance
    ``d_k = n̂ · (p_k − p_ref,k)`` in ``[d_min, d_max]`` [m] (already shrunk by half the car
    width and a margin).
    """

    x0: FloatArray  # (6,) current state
    x_ref: FloatArray  # (H+1, 6) reference states; x_ref[0] corresponds to x0's time
    u_ref: FloatArray  # (H, 2) feed-forward inputs along the reference (a_x, δ)
    road: FloatArray  # (H+1, 4) n_x, n_y, d_max [m], d_min [m]
    envelope: Envelope  # E_t for the envelope barrier / constraints
    u_prev: FloatArray  # (2,) input applied in the previous cycle (for ‖Δu‖_P)
    dt: float  # [s] step
    v_max: float = 75.0  # [m/s] velocity upper bound (lower in Degradation)

    @property
    def H(self) -> int:
        return int(self.u_ref.shape[0])

    def __post_init__(self) -> None:
        H = self.u_ref.shape[0]
        shapes = {
            "x0": (6,),
            "x_ref": (H + 1, 6),
            "u_ref": (H, 2),
            "road": (H + 1, 4),
            "u_prev": (2,),
        }
        for name, shape in shapes.items():
            got = np.shape(getattr(self, name))
            if got != shape:
                raise ValueError(f"ControlProblem.{name} has shape {got}, expected {shape}")
        if not self.dt > 0:
            raise ValueError("dt must be > 0")


@dataclass(frozen=True)
class ControlSolution:
    u: FloatArray  # (H, 2) optimised inputs; u[0] is applied
    x: FloatArray  # (H+1, 6) predicted states
    cost: float  # final objective
    iterations: int  # solver iterations used
    converged: bool  # stopping rule met (vs iteration cap or failure)
    solve_ms: float  # [ms] wall time of solve()
    status: str = ""  # free text: why it stopped


class TrackingController(Protocol):
    """A controller chosen by name (``cilqr`` | ``osqp_mpc``)."""

    name: str

    def solve(self, problem: ControlProblem) -> ControlSolution:
        """Solve one horizon; warm-starts from the previous call's solution."""
        ...

    def reset(self) -> None:
        """Forget the warm start (after a reset or a long gap)."""
        ...
