"""Learned ego-dynamics model (S4.1): a differentiable single-track backbone plus a residual.

Eq. supp_wm_dyn::

    x̂_{t+1} = f_dyn(x_t, u_t; θ_dyn) + f_res(x_{t−h:t}, u_{t−h:t}; θ_res)

trained on next-state and multi-step prediction error, eq. supp_s7_update_dyn.

State and input as in S6.1 (``racing.vehicle.single_track``, frames per ``docs/conventions.md``)::

    x = [X, Y, psi, vx, vy, r]   world position [m], heading ψ [rad], body velocities [m/s],
                                 yaw rate [rad/s]                                   (..., 6)
    u = [a_x, delta]             commanded longitudinal acceleration [m/s²], front road-wheel
                                 angle δ [rad]                                      (..., 2)

Backbone f_dyn (:class:`SingleTrackTorch`) is eq. supp_dyn_system integrated by explicit Euler
(eq. supp_euler) in ``substeps`` steps of ``dt / substeps``, exactly
:func:`racing.vehicle.single_track.step` at the nominal parameters with the "linear" tire, no
aero load and no actuator, extended by terms that are the identity there::

    a_x,eff = k_ax a_x − c_x v_x |v_x|                    longitudinal gain, speed² term
    L_i(v_x) = 1 + k_i v_x²                               axle load growth (downforce), i = f, r
    F_yi = C_i L_i α_i                                    tire "linear" (f_c)
    F_yi = μ F_yi,max L_i tanh(C_i α_i / (μ F_yi,max))    tire "saturating"

and, with ``actuator="lag"``, the actuator the plant has between command and tire
(:mod:`racing.sim.vehicle`: pure delay, first-order lag, steering rate limit), as an
actuator state ``a = [a_x, δ]`` (actual, (..., 2)) that the tires see instead of the command::

    ũ      = command u_{t−1} for the first ``d`` seconds of the step, u_t after   (delay d)
    a_x   ← ũ_x + (a_x − ũ_x) exp(−h / τ_ax)                                  (lag τ_ax)
    δ     ← δ + R h softclip((ũ_δ − δ)(1 − exp(−h / τ_δ)) / (R h))            (lag τ_δ, rate R)

per Euler substep h, ``softclip(z) = z / (1 + z⁴)^{1/4}`` (a smooth rate limit). The actuator
state at t is the command history filtered from rest at u_{t−h}; the rollout carries it.

θ_dyn = (C_f, C_r, I_z, μ, k_ax, c_x, k_f, k_r, τ_δ, R, τ_ax, d) is learnable, each stored as
an unconstrained raw tensor ρ and mapped into its physical range by ``lo + (hi − lo) σ(ρ)``
(initialised at the nominal value); m, l_f, l_r are measured and fixed.

Residual f_res (:class:`ResidualNet`) is an MLP over the last h body-frame velocities, yaw
rates, finite-difference accelerations and controls, the next control and the actuator state
(no absolute pose, so it is invariant to where the car is), bounded by ``tanh`` and
zero-initialised in its last layer, so an untrained :class:`EgoDynamicsModel` is the backbone
exactly. It corrects (vx, vy, r) of the next state; the pose comes from the backbone.

The equations are written once, over an array namespace ``xp`` (torch or numpy), and used by
the torch model (training) and by :class:`DynamicsKernel`, its numpy float64 snapshot for
inference (the world-model rollout, S5.4), which reproduces :meth:`EgoDynamicsModel.rollout`
to round-off.

This module holds those equations (private functions over ``ops``); the torch modules and
the numpy kernel that call them are in :mod:`racing.world_model.dynamics.model`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from racing.vehicle import VX_MIN
from racing.world_model.dynamics.settings import DynamicsSettings

# ---- the equations, once, over an array namespace (torch or numpy) ---------------------------
# The state travels as columns (6 arrays (B,)), the actuator state and commands as 2 columns:
# numpy pays ~0.5 µs per operation on these small arrays but ~5 µs per stack or clip, so the
# hot path is elementwise arithmetic. p holds the physical values (floats or 0-d tensors, by
# BackboneParams name), the per-step constants of _derived and the arrays "feat_scale" (7,),
# "io_scale" (4,) and "bound" (3,).


class _NumpyOps:
    """The array functions the equations need, numpy flavour."""

    atan2 = staticmethod(np.arctan2)
    tanh = staticmethod(np.tanh)
    cos = staticmethod(np.cos)
    sin = staticmethod(np.sin)
    abs = staticmethod(np.abs)
    exp = staticmethod(np.exp)

    @staticmethod
    def floor(x: Any, lo: float) -> Any:
        return np.maximum(x, lo)

    @staticmethod
    def stack(cols: Sequence[Any]) -> Any:
        # column assignment into one float64 block: a third of np.stack's cost on (B,) columns
        out = np.empty((*np.shape(cols[0]), len(cols)))
        for i, c in enumerate(cols):
            out[..., i] = c
        return out

    @staticmethod
    def cat(parts: Sequence[Any], axis: int) -> Any:
        return np.concatenate(parts, axis)


class _TorchOps:
    """The array functions the equations need, torch flavour (differentiable)."""

    atan2 = staticmethod(torch.atan2)
    tanh = staticmethod(torch.tanh)
    cos = staticmethod(torch.cos)
    sin = staticmethod(torch.sin)
    abs = staticmethod(torch.abs)
    exp = staticmethod(torch.exp)

    @staticmethod
    def floor(x: Any, lo: float) -> Any:
        return torch.clamp(x, min=lo)

    @staticmethod
    def stack(cols: Sequence[Any]) -> Any:
        return torch.stack(tuple(cols), -1)

    @staticmethod
    def cat(parts: Sequence[Any], axis: int) -> Any:
        return torch.cat(tuple(parts), axis)


Ops = type[_NumpyOps] | type[_TorchOps]
Cols = tuple[Any, ...]


def _derived(ops: Ops, p: dict[str, Any], s: DynamicsSettings, dt: float) -> dict[str, Any]:
    """p plus the per-substep constants of the backbone at step ``dt`` [s] (once per rollout)."""
    hh = dt / s.substeps
    q = dict(p)
    q["dt"], q["hh"] = dt, hh
    q["inv_m"] = 1.0 / p["m"]
    q["ratio_f"] = p["C_f"] / p["F_yf_max"]  # [1/rad] C / (μ F_max): speed-independent
    q["ratio_r"] = p["C_r"] / p["F_yr_max"]
    q["e_ax"] = ops.exp(-hh / p["tau_ax"])  # a_x lag factor per substep
    q["lim"] = p["delta_rate"] * hh  # [rad] most steering change per substep
    q["g_lim"] = (1.0 - ops.exp(-hh / p["tau_delta"])) / q["lim"]
    # delay blend: share of substep j during which the previous command still acts
    w = []
    for j in range(s.substeps):
        wj = (p["delay"] - j * hh) / hh
        w.append(min(max(wj, 0.0), 1.0) if isinstance(wj, float) else wj.clamp(0.0, 1.0))
    q["w"] = w
    return q


def _rhs(
    ops: Ops, p: dict[str, Any], tire: str, psi: Any, vx: Any, vy: Any, r: Any, a_x: Any, delta: Any
) -> Cols:
    """ẋ of eq. supp_dyn_system (6 columns) at ψ, v_x, v_y, r and actual inputs a_x, δ."""
    l_f, l_r = p["l_f"], p["l_r"]
    vxs = ops.floor(vx, VX_MIN)
    v2 = vx * vx
    alpha_f = delta - ops.atan2(vy + l_f * r, vxs)
    alpha_r = -ops.atan2(vy - l_r * r, vxs)
    L_f = 1.0 + p["k_f"] * v2
    L_r = 1.0 + p["k_r"] * v2
    if tire == "linear":
        F_yf = p["C_f"] * L_f * alpha_f
        F_yr = p["C_r"] * L_r * alpha_r
    else:
        F_yf = p["F_yf_max"] * L_f * ops.tanh(p["ratio_f"] * alpha_f)
        F_yr = p["F_yr_max"] * L_r * ops.tanh(p["ratio_r"] * alpha_r)
    F_f = F_yf * ops.cos(delta)
    c, sn = ops.cos(psi), ops.sin(psi)
    return (
        vx * c - vy * sn,
        vx * sn + vy * c,
        r,
        p["k_ax"] * a_x - p["c_x"] * vx * ops.abs(vx) + vy * r,
        (F_f + F_yr) * p["inv_m"] - vx * r,
        (l_f * F_f - l_r * F_yr) / p["I_z"],
    )


def _actuator(p: dict[str, Any], a: Cols, u: Cols, du: Cols, j: int) -> Cols:
    """Actuator state (a_x, δ) after substep j of a step commanding u, du = u_prev − u."""
    w = p["w"][j]
    if isinstance(w, float) and w == 0.0:  # numpy snapshot: the delay is over
        ua, ud = u
    else:
        ua, ud = u[0] + w * du[0], u[1] + w * du[1]
    a_x, delta = a
    z = (ud - delta) * p["g_lim"]
    z = z / (1.0 + (z * z) * (z * z)) ** 0.25  # softclip: |z| < 1, ≈ z for small z
    return (ua + (a_x - ua) * p["e_ax"], delta + p["lim"] * z)


def _backbone_step(
    ops: Ops, p: dict[str, Any], s: DynamicsSettings, x: Cols, a: Cols, u: Cols, u_prev: Cols
) -> tuple[Cols, Cols]:
    """f_dyn: (x_{k+1}, a_{k+1}) after ``substeps`` Euler steps (eq. supp_euler) from state
    columns x, actuator a, under command u that follows u_prev (columns (B,))."""
    hh = p["hh"]
    du = (u_prev[0] - u[0], u_prev[1] - u[1])
    for j in range(s.substeps):
        a = _actuator(p, a, u, du, j) if s.actuator == "lag" else u
        dx = _rhs(ops, p, s.tire, x[2], x[3], x[4], x[5], a[0], a[1])
        x = tuple(xi + hh * di for xi, di in zip(x, dx, strict=True))
    return x, a


def _feature_row(ops: Ops, p: dict[str, Any], v0: Cols, v1: Cols, u: Cols) -> Any:
    """One history row (..., 7) of f_res's input: vx, vy, r, a_x, a_y, a_x cmd, δ cmd at the
    new state v1 = (vx, vy, r) reached from v0 under u, normalised; a_x = v̇_x − v_y r and
    a_y = v̇_y + v_x r by backward differences."""
    vx, vy, r = v1
    a_x = (vx - v0[0]) / p["dt"] - vy * r
    a_y = (vy - v0[1]) / p["dt"] + vx * r
    return ops.stack((vx, vy, r, a_x, a_y, u[0], u[1])) / p["feat_scale"]


def _start(
    ops: Ops, p: dict[str, Any], s: DynamicsSettings, x_hist: Any, u_hist: Any, features: bool
) -> tuple[Cols, Cols, Cols, Any]:
    """Carry (x_t columns, actuator state at t, u_{t−1}, feature rows (B, h, 7) or None)
    from x_{t−h+1..t} (B, h, 6) and u_{t−h..t−1} (B, h, 2).

    The actuator state is the command history filtered from rest at u_{t−h} (actuator
    "none": the last command); the first feature row has zero accelerations.
    """
    x = tuple(x_hist[:, -1, i] for i in range(6))
    u_prev = (u_hist[:, -1, 0], u_hist[:, -1, 1])
    a: Cols = u_prev
    if s.actuator == "lag":
        a = (u_hist[:, 0, 0], u_hist[:, 0, 1])
        for k in range(u_hist.shape[1]):
            u = (u_hist[:, k, 0], u_hist[:, k, 1])
            uo = (u_hist[:, max(k - 1, 0), 0], u_hist[:, max(k - 1, 0), 1])
            du = (uo[0] - u[0], uo[1] - u[1])
            for j in range(s.substeps):
                a = _actuator(p, a, u, du, j)
    f = None
    if features:
        v = tuple(x_hist[..., i] for i in range(3, 6))
        uh = (u_hist[..., 0], u_hist[..., 1])
        z = 0.0 * v[0][:, :1]  # the first row's accelerations are unknown: zero
        row0 = ops.stack((v[0][:, :1], v[1][:, :1], v[2][:, :1], z, z, uh[0][:, :1], uh[1][:, :1]))
        row0 = row0 / p["feat_scale"]
        rows = _feature_row(
            ops,
            p,
            tuple(c[:, :-1] for c in v),
            tuple(c[:, 1:] for c in v),
            (uh[0][:, 1:], uh[1][:, 1:]),
        )
        f = ops.cat((row0, rows), 1)
    return x, a, u_prev, f


def _mlp(ops: Ops, layers: Sequence[tuple[Any, Any]], z: Any) -> Any:
    """tanh MLP: z @ W_iᵀ + b_i with tanh between layers (the last layer linear)."""
    for i, (W, b) in enumerate(layers):
        z = z @ W.T + b
        if i < len(layers) - 1:
            z = ops.tanh(z)
    return z


Carry = tuple[Cols, Cols, Cols, Any]


def _step(
    ops: Ops,
    p: dict[str, Any],
    s: DynamicsSettings,
    layers: Sequence[tuple[Any, Any]] | None,
    carry: Carry,
    u_t: Any,
) -> tuple[Carry, Any]:
    """One step of eq. supp_wm_dyn from the carry of :func:`_start` under u_t (B, 2):
    (new carry, x̂_{t+1} (B, 6))."""
    x, a, u_prev, f = carry
    u = (u_t[:, 0], u_t[:, 1])
    x_next, a_next = _backbone_step(ops, p, s, x, a, u, u_prev)
    if layers is not None:
        B = f.shape[0]
        z = ops.cat((f.reshape(B, -1), ops.stack(u + a) / p["io_scale"]), -1)
        d = p["bound"] * ops.tanh(_mlp(ops, layers, z))
        X, Y, psi, vx, vy, r = x_next
        x_next = (X, Y, psi, vx + d[:, 0], vy + d[:, 1], r + d[:, 2])
        row = _feature_row(ops, p, x[3:], x_next[3:], u)
        f = ops.cat((f[:, 1:], row[:, None]), 1)
    return (x_next, a_next, u, f), ops.stack(x_next)
