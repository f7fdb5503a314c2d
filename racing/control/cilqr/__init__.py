"""Constrained iLQR with the physical-limit envelope (S6.3–S6.6, Algorithm alg:supp_cilqr_ggv).

State x = [X, Y, ψ, v_x, v_y, r] (6,), input u = [a_x, δ] (2,), per
:mod:`racing.vehicle.single_track`; frames and signs per docs/conventions.md.

**Objective** J = J_track + J_barrier (eq. supp_control_cost_decomp) over H steps::

    J_track   = Σ_{k=1..H} ‖x_k − x_k^ref‖²_{Q_k}                       (ψ error wrapped)
              + Σ_{k=0..H−1} ‖u_k − u_k^ref‖²_R + ‖u_k − u_{k−1}‖²_P       (u_{−1} = u_prev)
    J_barrier = Σ_{k,i} q1^(i) exp(q2^(i) c_i)                              (eq. supp_barrier_cost)

Departures from eq. supp_tracking_cost, all documented in docs/control.md: the state sum runs
over the states the inputs move (x_1 … x_H; x_0 is fixed) with Q_H = ``Q_terminal_scale`` Q;
R weighs the deviation from the reference's feed-forward input (‖u‖_R would fight the steady
cornering steer); with ``tracking = "path"`` the position block of Q_k is
``q_lat n̂ n̂ᵀ + q_lon t̂ t̂ᵀ`` (lateral / longitudinal error on the reference's normal n̂ and
tangent t̂ = (n_y, −n_x)) instead of diagonal X, Y weights.

**Constraints** (c ≤ 0 satisfied): Table supp_box_constraints (a_x, δ on u_k; v_x and the
lateral road distance d_k = n̂_k · (p_k − p_k^ref) on x_k) plus |v_y| ≤ v_y,max and
|r| ≤ r_max on x_k, k = 1..H; and the envelope (S6.4) on (x_k, u_{k−1}), k = 1..H, the
pairing c_i(x_k, u_{k−1}) of eq. supp_barrier_cost::

    c_lim = |a_x / a_x,max|^p + |a_y / a_y,max|^p − 1,   a_y ≈ v_x r
    (p = 2: eq. supp_limit_constraint_quad)

a_x,max is the traction or braking limit by the sign of a_x, the limits are E_t at v_x,k
(their speed dependence is not differentiated, as in the paper), and c_lim = −1 with zero
derivatives for |v_x| < v_thr (S6.5). Each barrier's gradient is q2 B ∇c (eq.
supp_barrier_grad) and its Gauss–Newton Hessian q2² B ∇c ∇cᵀ (eq. supp_barrier_hess; for the
envelope eqs. supp_lu_limit, supp_luu_limit, supp_lx_limit, supp_lxx_limit and the cross block
of the same outer product). ``envelope_hessian = "composite"`` (default) adds the PSD part of
q2 B ∇²c_lim, ``q2 B (h_ax ∇a_x ∇a_xᵀ + h_ay ∇a_y ∇a_yᵀ)``: without it the model has no
curvature in a_x near a_x = 0 while B is large, and from an infeasible start the line search
crawls (α ≈ 1/16 for tens of iterations); with it full steps are accepted (docs/control.md).
Overflow guard: beyond ``q2 c = barrier_z_max`` a barrier continues as its second-order Taylor
polynomial (C²), so exp never overflows and Newton steps from far outside are not limited to
Δc = 1/q2.

**Δu and the augmented state.** ‖u_k − u_{k−1}‖_P couples neighbouring inputs; it is handled
exactly by running the backward pass on x̃_k = [x_k, u_{k−1}] (8,) with
``Ã_k = [[A_k, 0], [0, 0]]`` (8, 8), ``B̃_k = [[B_k], [I]]`` (8, 2). Cost derivatives are
therefore l_x (H+1, 8), l_xx (H+1, 8, 8), l_u (H, 2), l_uu (H, 2, 2), l_ux (H, 2, 8) and the
gains K (H, 2, 8); the envelope's a_x derivatives sit in the u_{k−1} block of l_x, l_xx.

**Solver** (S6.6): backward pass Q_x = l_x + Ãᵀ V_x, Q_u = l_u + B̃ᵀ V_x,
Q_xx = l_xx + Ãᵀ V_xx Ã, Q_uu = l_uu + B̃ᵀ V_xx B̃, Q_ux = l_ux + B̃ᵀ V_xx Ã;
d = −(Q_uu + λI)⁻¹ Q_u (eq. supp_feedforward), K = −(Q_uu + λI)⁻¹ Q_ux (eq.
supp_feedback_gain); forward rollout u_new = u + α d + γ K (x̃_new − x̃) (eq. supp_cilqr_update)
with α ∈ {1, ½, ¼, …}; accept on J⁺ < J and λ ← max(λ λ_decay, λ_min), else λ ← λ λ_amp
(stop past λ_max); stop when the relative improvement is below ``tolerance``; warm start from
the previous solution shifted by one step (or u_ref, whichever rolls out cheaper); the final
inputs are hard-clamped to the box and re-rolled.

**Implementation.** The rollouts, Jacobians, J and its derivatives, the backward pass and the
line-search rollout run as compiled loops (:mod:`racing.control.kernels`, numba): at 6 states
and H ≈ 25 numpy's per-call overhead was most of the solve. The numpy forms stay as the
readable references they are tested against (``_Objective.cost_numpy``,
``_Objective.derivatives_numpy``, :func:`_backward_numpy`, ``dynamics.jacobians_batch``).

**Model.** By default the single-track model with linear tires (S6.1) with automatic Euler
substeps (:func:`racing.vehicle.single_track.euler_substeps` at the horizon's lowest speed), so
that the prediction stays stable at the dt given; any :class:`DynamicsModel` can be injected
(the LQR tests inject :class:`LinearModel`).

Modules: ``settings`` (:class:`CiLQRSettings`), ``models`` (:class:`DynamicsModel`,
:class:`SingleTrackModel`, :class:`LinearModel`), ``objective`` (J, the barriers and the
envelope constraint), ``solver`` (:class:`CiLQR`, the two passes).
"""

from __future__ import annotations

from racing.control.cilqr.models import DynamicsModel, LinearModel, SingleTrackModel
from racing.control.cilqr.objective import CostDerivatives, envelope_grid, exp_barrier
from racing.control.cilqr.settings import BARRIER_NAMES, CiLQRSettings
from racing.control.cilqr.solver import CiLQR

__all__ = [
    "BARRIER_NAMES",
    "CiLQR",
    "CiLQRSettings",
    "CostDerivatives",
    "DynamicsModel",
    "LinearModel",
    "SingleTrackModel",
    "envelope_grid",
    "exp_barrier",
]
