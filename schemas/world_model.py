"""World-model messages: envelope (S4.3), prediction (S4.2), rollout (S5.4)."""

from __future__ import annotations

from pydantic import Field

from .base import Message, NDArray
from .state import EgoState, TrackedObjects

__all__ = ["Envelope", "Prediction", "RolloutReply", "RolloutRequest"]


class Envelope(Message):
    """The g-g-v envelope E_t = ρ_a ρ_e ⊙ E0 (S4.3, eq. supp_online_envelope).

    The grids are the nominal E0 over ``speeds``; the consumer applies the
    factors (``racing.world_model.envelope`` does). ``rho_e`` scales
    [a_x_max^dec, a_x_max^acc, a_y_max] (eq. supp_exploration_action order).
    """

    speeds: NDArray = Field(description="(V,) speed grid v_x [m/s]")
    a_x_max_acc: NDArray = Field(description="(V,) a_x,max^acc(v, μ_ref) [m/s²]")
    a_x_max_dec: NDArray = Field(description="(V,) a_x,max^dec(v, μ_ref) [m/s²], positive")
    a_y_max: NDArray = Field(description="(V,) a_y,max(v, μ_ref) [m/s²]")
    c: NDArray = Field(description="(V,) super-ellipse exponent c(v) [-]")
    mu_ref: float = 1.0  # [-] friction the grids were made for
    mu: float = 1.0  # [-] current friction estimate μ_t
    rho_a: float = 1.0  # [-] online adaptive factor, eq. supp_adaptive_factor
    rho_e: NDArray = Field(description="(3,) exploration factors: dec, acc, lateral [-]")
    psi_temp: float = 1.0  # [-] tire-temperature attenuation ψ(T̄)
    tire_temp_c: float = 80.0  # [°C] mean tire temperature used for ψ
    eps_wm: float = 0.0  # [-] recent ego-prediction error ε_ego^wm
    mode_scale: float = 1.0  # [-] extra contraction in Degradation (S9.4)


class Prediction(Message):
    """Predicted opponent futures for the current world state (S4.2)."""

    dt: float  # [s] step
    ids: NDArray = Field(description="(J,) opponent track ids")
    states: NDArray = Field(description="(J, H+1, 4) s [m], l [m], v_s [m/s], v_l [m/s]")


class RolloutRequest(Message):
    """Query ``wm/rollout``: world state w_t and K candidate behaviours (S5.4)."""

    ego: EgoState
    objects: TrackedObjects
    dt: float = 0.1  # [s] step of the candidates
    candidates: NDArray = Field(
        description="(K, H, 3) per-step behaviour of each candidate: s [m], l [m], v_x [m/s]"
    )
    mu: float | None = None  # [-] friction to assume (None: the server's estimate)


class RolloutReply(Message):
    """The parallel futures F_t (eq. supp_parallel_futures) for each candidate."""

    dt: float  # [s]
    ego: NDArray = Field(description="(K, H+1, 6) x, y, psi, vx, vy, r")
    ego_frenet: NDArray = Field(description="(K, H+1, 2) s, l of the ego car")
    opponent_ids: NDArray = Field(description="(J,) ids of the predicted opponents")
    opponents: NDArray = Field(description="(K, J, H+1, 4) s, l, v_s, v_l per opponent")
    a: NDArray = Field(description="(K, H, 2) predicted a_x, a_y [m/s²]")
    eta_env: NDArray = Field(description="(K, H) envelope utilisation η_env, eq. supp_eta_env")
    eta_lim: NDArray = Field(description="(K, H) hybrid limit utilisation η_lim (S3.2)")
    model: str = ""  # model name and version that produced it
    compute_ms: float = 0.0  # [ms] server-side compute time
