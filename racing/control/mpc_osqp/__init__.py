"""Linear time-varying MPC on OSQP: the ``osqp_mpc`` alternative to CiLQR (S6).

Same problem as the CiLQR of S6.3–S6.5 — track x_ref with the single-track model (eq.
supp_dyn_system, linear tires) inside the road, the actuator boxes and the g-g-v envelope
E_t — posed as one sparse convex QP per linearisation instead of barrier costs. The full
formulation, settings table and measured solve times are in ``docs/mpc_osqp.md``.

State x = [X, Y, ψ, v_x, v_y, r] (eq. supp_control_state), input u = [a_x, δ]
(eq. supp_control_input); frames and signs per ``docs/conventions.md``.

**Linearisation.** Around a nominal (x̄_k, ū_k) — the previous cycle's solution shifted by
one step, or, with none, u_ref clamped to the input limits and rolled out from x_0 — the
Euler dynamics of eq. supp_euler (with ``substeps`` Euler steps per Δt) become

    x_{k+1} ≈ A_k x_k + B_k u_k + g_k,   g_k = f_d(x̄_k, ū_k) − A_k x̄_k − B_k ū_k,

with A_k, B_k of eq. supp_discrete_jacobians. The QP is written in the deviations
δx_k = x_k − x̄_k, δu_k = u_k − ū_k (small numbers whatever the track coordinates, so OSQP's
absolute tolerances mean the same everywhere):

    δx_{k+1} = A_k δx_k + B_k δu_k + d_k,   d_k = f_d(x̄_k, ū_k) − x̄_{k+1},   δx_0 = x_0 − x̄_0.

**Decision variables** z = [δx_0 … δx_H (6(H+1)), δu_0 … δu_{H−1} (2H), s̃_1 … s̃_H (3H)]
with s_k = σ ⊙ s̃_k = (s_road, s_v, s_env) ≥ 0 the slacks of the soft constraints at step k
(σ_i = 1/max(ρ1_i, √ρ2_i, 1), so that the slack's gradient in the QP is O(1) and does not
dominate OSQP's relative tolerance).

**Cost** (no ½; e_k = x_k − x_ref,k, t̂ = (n_y, −n_x) the tangent of the road normal n̂)::

    J = Σ_{k=1}^{H} w_k [ q_lat (n̂_k·e_p)² + q_lon (t̂_k·e_p)² + q_ψ e_ψ² + q_v e_vx²
                         + q_vy e_vy² + q_r e_r² ]                  w_k = 1, w_H = terminal_scale
      + Σ_{k=0}^{H−1} [ ‖u_k − u_ref,k‖²_R + ‖Δu_k‖²_P ]            Δu_0 = u_0 − u_prev
      + Σ_{k=1}^{H} Σ_i ( ρ1_i s_i,k + ρ2_i s_i,k² )

**Constraints** (Table supp_box_constraints, S6.4), k = 1 … H unless noted:

- dynamics: the linearised equalities above (6(H+1) rows);
- inputs: a_min ≤ a_x,k ≤ a_max, |δ_k| ≤ δ_max (k = 0 … H−1), hard;
- steering rate: |δ_k − δ_{k−1}| ≤ δ̇_max Δt with δ_{−1} = δ_prev (k = 0 … H−1), hard;
- road: d_min,k − s_road ≤ n̂_k·(p_k − p_ref,k) ≤ d_max,k + s_road for k ≥ road_first_step;
- speed: v_min − s_v ≤ v_x,k ≤ min(v_max, problem.v_max) + s_v;
- envelope: with a_y ≈ v_x r linearised at (v̄_x, r̄) and a_x = a_x,k−1 (the pairing
  c(x_k, u_{k−1}) of eq. supp_barrier_cost), the point (a_x, a_y) must lie in an inscribed
  M-gon of the super-ellipse of E_t at v̄_x,k (:meth:`OsqpMPC._envelope_rows`): its
  vertices are on the boundary, so the polygon is *inside* the envelope, and one of them is
  on the ray through the operating point, so it is exact there and conservative by the
  chord sag elsewhere. Each side j is a row ``g_j · (a_x, a_y) − s_env ≤ 1``. A step's rows
  are switched off (bounds ±∞) where v̄_x < env_v_thr (S6.5) or where neither the nominal
  nor the reference comes within env_screen_eta of the limit: inactive rows still slow
  ADMM down (their ρ damps the yaw rate), off rows cost nothing.

**Fixed sparsity.** The constraint matrix and the Hessian are assembled once per horizon
length H with every structurally non-zero entry (dense 6×6 A_k and 6×2 B_k blocks) and
only their values change: each cycle calls ``OSQP.update(Px=, Ax=, q=, l=, u=)`` and warm
starts from the shifted primal (δ = 0 is the shifted previous solution) and shifted duals.
The returned prediction is the nonlinear rollout of the returned (clamped) inputs.

Modules: ``settings`` (:class:`MPCSettings`), ``qp`` (the QP's sparsity pattern, layout and
values), ``solver`` (:class:`OsqpMPC`).
"""

from __future__ import annotations

from racing.control.mpc_osqp.settings import MPCSettings
from racing.control.mpc_osqp.solver import OsqpMPC

__all__ = ["MPCSettings", "OsqpMPC"]
