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
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch import Tensor, nn

from racing.vehicle import VX_MIN, SingleTrackParams, plant_nominal

__all__ = [
    "ACTUATOR_MODELS",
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

FloatArray = npt.NDArray[np.float64]
Episodes = Sequence[tuple[npt.ArrayLike | Tensor, npt.ArrayLike | Tensor]]
"""Trajectories of any lengths: (states (T, 6), controls (T, 2)) per episode, sampled every
``dt``; controls[k] is the command held from states[k] to states[k + 1]."""

TIRE_MODELS: tuple[str, ...] = ("linear", "saturating")
ACTUATOR_MODELS: tuple[str, ...] = ("none", "lag")
RMSE_CHANNELS: tuple[str, ...] = ("vx", "vy", "r", "a_x", "a_y")
FORMAT = "limitrace.ego_dynamics/2"
_VEL = slice(3, 6)  # (vx, vy, r) in the state
# Feature / loss normalisation of (vx, vy, r, a_x, a_y, a_x cmd, delta): typical magnitudes.
_FEATURE_SCALE = (50.0, 3.0, 1.0, 10.0, 10.0, 10.0, 0.3)  # [m/s, m/s, rad/s, m/s² ×3, rad]
_U_SCALE = (10.0, 0.3)  # [m/s², rad] of the next command and of the actuator state


@dataclass(frozen=True)
class DynamicsSettings:
    """Settings of the ego-dynamics model and its training (S4.1, S7)."""

    h: int = 6  # [steps] history length of f_res (states x_{t−h+1..t}, inputs u_{t−h..t−1})
    hidden: tuple[int, ...] = (64, 64)  # [-] hidden widths of the residual MLP
    dt: float = 0.1  # [s] prediction step Δt
    substeps: int = 3  # [-] Euler substeps of the backbone per Δt (stability, see control)
    tire: str = "saturating"  # tire model of the backbone, one of TIRE_MODELS
    actuator: str = "lag"  # actuator model of the backbone, one of ACTUATOR_MODELS
    use_residual: bool = True  # False: the ablation "without the residual" (f_dyn only)
    residual_bound: tuple[float, float, float] = (0.5, 0.5, 0.2)  # [m/s, m/s, rad/s] |f_res|
    # physical ranges of θ_dyn, as factors of the nominal value (lo, hi) [-]
    C_f_range: tuple[float, float] = (0.3, 2.0)  # [-] × nominal C_f (at v_x = 0)
    C_r_range: tuple[float, float] = (0.3, 2.0)  # [-] × nominal C_r (at v_x = 0)
    I_z_range: tuple[float, float] = (0.5, 2.0)  # [-] × nominal I_z
    # ... and as absolute values (lo, hi), in the parameter's unit
    mu_range: tuple[float, float] = (0.3, 2.0)  # [-] peak-force scale μ (nominal 1)
    k_ax_range: tuple[float, float] = (0.5, 1.5)  # [-] longitudinal response gain (nominal 1)
    c_x_range: tuple[float, float] = (-1e-3, 1e-3)  # [1/m] speed² deceleration (nominal 0)
    aero_range: tuple[float, float] = (-1e-4, 8e-4)  # [s²/m²] k_f, k_r of L_i = 1 + k_i v_x²
    tau_delta_range: tuple[float, float] = (0.01, 0.2)  # [s] steering lag τ_δ
    delta_rate_range: tuple[float, float] = (0.2, 3.0)  # [rad/s] steering rate limit R
    tau_ax_range: tuple[float, float] = (0.005, 0.2)  # [s] longitudinal lag τ_ax
    delay_range: tuple[float, float] = (0.0, 0.06)  # [s] command delay d
    # nominal actuator (the plant's: VehicleParams tau_delta, delta_rate_max, delay_steps dt;
    # τ_ax between its drive and brake torque lags)
    tau_delta: float = 0.05  # [s] nominal τ_δ
    delta_rate: float = 0.7  # [rad/s] nominal R
    tau_ax: float = 0.035  # [s] nominal τ_ax
    delay: float = 0.02  # [s] nominal d
    fit_vx: float = 50.0  # [m/s] speed of the plant fit that sets the nominal k_f, k_r
    lr_backbone: float = 3e-2  # [-] Adam step on the raw θ_dyn
    lr_residual: float = 3e-3  # [-] Adam step on θ_res
    epochs: int = 40  # [-] passes over the training windows
    batch_size: int = 256  # [windows] per Adam step
    multistep_horizon: int = 3  # [steps] H of the multi-step loss (1: next-state only)
    multistep_weight: float = 0.5  # [-] weight of the multi-step term beside the one-step term
    loss_scale: tuple[float, float, float] = (0.1, 0.1, 0.02)  # [m/s, m/s, rad/s] error units
    eval_horizon: int = 5  # [steps] horizon of the multi-step RMSE in the report
    seed: int = 0  # [-] torch.manual_seed of initialisation and shuffling

    def __post_init__(self) -> None:
        if self.tire not in TIRE_MODELS:
            raise ValueError(f"unknown tire model {self.tire!r}; known: {', '.join(TIRE_MODELS)}")
        if self.actuator not in ACTUATOR_MODELS:
            raise ValueError(
                f"unknown actuator model {self.actuator!r}; known: {', '.join(ACTUATOR_MODELS)}"
            )
        for name in ("h", "substeps", "epochs", "batch_size", "multistep_horizon", "eval_horizon"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"DynamicsSettings.{name} must be an int >= 1, got {value!r}")
        if not (math.isfinite(self.dt) and self.dt > 0.0):
            raise ValueError(f"DynamicsSettings.dt must be > 0, got {self.dt}")
        if not all(w >= 1 for w in self.hidden):
            raise ValueError(f"hidden widths must be >= 1, got {self.hidden}")
        for name in ("residual_bound", "loss_scale"):
            value = getattr(self, name)
            if len(value) != 3 or not all(b > 0.0 for b in value):
                raise ValueError(f"{name} must be 3 positive values, got {value}")
        nominal = {
            "C_f": 1.0,
            "C_r": 1.0,
            "I_z": 1.0,
            "mu": 1.0,
            "k_ax": 1.0,
            "c_x": 0.0,
            "aero": 0.0,
            "tau_delta": self.tau_delta,
            "delta_rate": self.delta_rate,
            "tau_ax": self.tau_ax,
            "delay": self.delay,
        }
        for name, nom in nominal.items():
            lo, hi = getattr(self, f"{name}_range")
            if not (lo < nom < hi):
                raise ValueError(f"{name}_range must bracket the nominal {nom}, got {(lo, hi)}")
        if self.tau_delta_range[0] <= 0.0 or self.tau_ax_range[0] <= 0.0:
            raise ValueError("tau_delta_range and tau_ax_range must be > 0")
        if self.delta_rate_range[0] <= 0.0 or self.delay_range[0] < 0.0:
            raise ValueError("delta_rate_range must be > 0 and delay_range >= 0")


@dataclass(frozen=True)
class BackboneParams:
    """θ_dyn's current physical values (plus the fixed m, l_f, l_r), in SI units."""

    m: float  # [kg] mass (fixed)
    l_f: float  # [m] CG to front axle (fixed)
    l_r: float  # [m] CG to rear axle (fixed)
    I_z: float  # [kg m²] yaw moment of inertia
    C_f: float  # [N/rad] front axle cornering stiffness at v_x = 0
    C_r: float  # [N/rad] rear axle cornering stiffness at v_x = 0
    mu: float  # [-] peak-force scale of the "saturating" tire
    F_yf_max: float  # [N] front axle peak lateral force μ F_yf,max at v_x = 0
    F_yr_max: float  # [N] rear axle peak lateral force μ F_yr,max at v_x = 0
    k_ax: float  # [-] longitudinal response gain on the commanded a_x
    c_x: float  # [1/m] speed² deceleration coefficient (a_x,eff −= c_x v_x |v_x|)
    k_f: float  # [s²/m²] front load growth, C_f(v_x) = C_f (1 + k_f v_x²)
    k_r: float  # [s²/m²] rear load growth
    tau_delta: float  # [s] steering lag τ_δ ("lag" actuator)
    delta_rate: float  # [rad/s] steering rate limit R
    tau_ax: float  # [s] longitudinal lag τ_ax
    delay: float  # [s] command delay d

    def single_track(self) -> SingleTrackParams:
        """The :class:`racing.vehicle.single_track.SingleTrackParams` part (the linear f_c at
        v_x = 0)."""
        return SingleTrackParams(
            m=self.m, I_z=self.I_z, l_f=self.l_f, l_r=self.l_r, C_f=self.C_f, C_r=self.C_r
        )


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


# ---- torch modules ---------------------------------------------------------------------------
def _logit(p: float) -> float:
    return math.log(p / (1.0 - p))


class _Bounded(nn.Module):
    """One physical parameter ``lo + (hi − lo) σ(ρ)`` with raw ρ initialised at ``nominal``."""

    def __init__(self, nominal: float, lo: float, hi: float, dtype: torch.dtype) -> None:
        super().__init__()
        if not (lo < nominal < hi):
            raise ValueError(f"nominal {nominal} outside ({lo}, {hi})")
        self.lo, self.hi = float(lo), float(hi)
        self.raw = nn.Parameter(torch.tensor(_logit((nominal - lo) / (hi - lo)), dtype=dtype))

    def forward(self) -> Tensor:
        return self.lo + (self.hi - self.lo) * torch.sigmoid(self.raw)


class SingleTrackTorch(nn.Module):
    """f_dyn of eq. supp_wm_dyn: the single-track model (eq. supp_dyn_system, S6.1) with
    bounded learnable θ_dyn, aero load growth, tire and actuator models, Euler-integrated
    (eq. supp_euler), batched over leading axes.

    At the nominal parameters with the "linear" tire and zero aero gains, :meth:`f_c` and
    :meth:`forward` compute :func:`racing.vehicle.single_track.f_c` and
    :func:`~racing.vehicle.single_track.step` (the actuator is bypassed there).
    """

    def __init__(
        self,
        nominal: SingleTrackParams,
        settings: DynamicsSettings | None = None,
        *,
        F_y_max: tuple[float, float] | None = None,
        aero: tuple[float, float] = (0.0, 0.0),
        dtype: torch.dtype = torch.float64,
    ) -> None:
        """Args:
        nominal: the nominal θ_dyn (m, l_f, l_r fixed; C_f, C_r, I_z the initial values at
            v_x = 0).
        settings: ranges, tire and actuator models and substeps (defaults if None).
        F_y_max: nominal axle peak lateral forces (front, rear) [N] at v_x = 0 of the
            "saturating" tire; None: the static axle loads times μ = 1.
        aero: nominal load growth (k_f, k_r) [s²/m²] of stiffness and peak force.
        dtype: of the raw parameters (float64: the nominal values exactly).
        """
        super().__init__()
        s = settings or DynamicsSettings()
        self.settings = s
        self.m, self.l_f, self.l_r = float(nominal.m), float(nominal.l_f), float(nominal.l_r)
        if F_y_max is None:
            W = nominal.m * 9.81 / (nominal.l_f + nominal.l_r)
            F_y_max = (W * nominal.l_r, W * nominal.l_f)
        self.F_yf_max0, self.F_yr_max0 = float(F_y_max[0]), float(F_y_max[1])

        def scaled(nom: float, rng: tuple[float, float]) -> _Bounded:
            return _Bounded(nom, nom * rng[0], nom * rng[1], dtype)

        self.C_f = scaled(nominal.C_f, s.C_f_range)
        self.C_r = scaled(nominal.C_r, s.C_r_range)
        self.I_z = scaled(nominal.I_z, s.I_z_range)
        self.mu = _Bounded(1.0, *s.mu_range, dtype)
        self.k_ax = _Bounded(1.0, *s.k_ax_range, dtype)
        self.c_x = _Bounded(0.0, *s.c_x_range, dtype)
        self.k_f = _Bounded(aero[0], *s.aero_range, dtype)
        self.k_r = _Bounded(aero[1], *s.aero_range, dtype)
        self.tau_delta = _Bounded(s.tau_delta, *s.tau_delta_range, dtype)
        self.delta_rate = _Bounded(s.delta_rate, *s.delta_rate_range, dtype)
        self.tau_ax = _Bounded(s.tau_ax, *s.tau_ax_range, dtype)
        self.delay = _Bounded(s.delay, *s.delay_range, dtype)

    def values(self) -> dict[str, Any]:
        """θ_dyn as a dict of 0-d tensors (with graph) and the fixed floats, BackboneParams
        names."""
        mu = self.mu()
        return {
            "m": self.m,
            "l_f": self.l_f,
            "l_r": self.l_r,
            "I_z": self.I_z(),
            "C_f": self.C_f(),
            "C_r": self.C_r(),
            "mu": mu,
            "F_yf_max": mu * self.F_yf_max0,
            "F_yr_max": mu * self.F_yr_max0,
            "k_ax": self.k_ax(),
            "c_x": self.c_x(),
            "k_f": self.k_f(),
            "k_r": self.k_r(),
            "tau_delta": self.tau_delta(),
            "delta_rate": self.delta_rate(),
            "tau_ax": self.tau_ax(),
            "delay": self.delay(),
        }

    def params(self) -> BackboneParams:
        """The current physical values of θ_dyn (floats, SI units)."""
        with torch.no_grad():
            return BackboneParams(**{k: float(v) for k, v in self.values().items()})

    def f_c(self, x: Tensor, u: Tensor) -> Tensor:
        """ẋ (..., 6) of eq. supp_dyn_system at states x (..., 6) and actual inputs u (..., 2)."""
        p = _derived(_TorchOps, self.values(), self.settings, 1.0)
        lead = torch.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        x, u = x.expand(*lead, 6), u.expand(*lead, 2)
        dx = _rhs(_TorchOps, p, self.settings.tire, *x[..., 2:].unbind(-1), *u.unbind(-1))
        return torch.stack(torch.broadcast_tensors(*dx), dim=-1)

    def forward(self, x: Tensor, u: Tensor, dt: float) -> Tensor:
        """x_{k+1} (..., 6) = ``substeps`` Euler steps of ``dt / substeps`` [s] (eq. supp_euler)
        from x (..., 6) with the input u (..., 2) applied directly (no actuator model)."""
        p = _derived(_TorchOps, self.values(), self.settings, dt)
        for _ in range(self.settings.substeps):
            x = x + p["hh"] * self.f_c(x, u)
        return x


class ResidualNet(nn.Module):
    """f_res of eq. supp_wm_dyn: correction (B, 3) of the next (vx, vy, r) [m/s, m/s, rad/s]
    from the last h body-frame states and controls, the next control and the actuator state;
    ``bound ⊙ tanh(MLP(·))``, last layer zero-initialised (f_res ≡ 0 untrained)."""

    def __init__(
        self,
        h: int,
        hidden: Sequence[int],
        bound: tuple[float, float, float],
        *,
        dtype: torch.dtype = torch.float64,
    ) -> None:
        super().__init__()
        self.h = h
        layers: list[nn.Module] = []
        width = 7 * h + 4
        for w in hidden:
            layers += [nn.Linear(width, w, dtype=dtype), nn.Tanh()]
            width = w
        last = nn.Linear(width, 3, dtype=dtype)
        nn.init.zeros_(last.weight)
        nn.init.zeros_(last.bias)
        layers.append(last)
        self.mlp = nn.Sequential(*layers)
        self.bound = tuple(float(b) for b in bound)

    def layers(self) -> list[tuple[Tensor, Tensor]]:
        """(W (out, in), b (out,)) of each linear layer, in order."""
        return [(m.weight, m.bias) for m in self.mlp if isinstance(m, nn.Linear)]


class EgoDynamicsModel(nn.Module):
    """x̂_{t+1} = f_dyn(x_t, u_t; θ_dyn) + f_res(x_{t−h:t}, u_{t−h:t}; θ_res), eq. supp_wm_dyn.

    ``use_residual=False`` (from the settings) is the ablation "without the residual".
    Built in float64 by default (the backbone then starts at the nominal θ_dyn to round-off
    and identification is free of float32 noise; the model is small, CPU is enough).
    :meth:`kernel` is its numpy snapshot for inference.
    """

    def __init__(
        self,
        settings: DynamicsSettings | None = None,
        nominal: SingleTrackParams | None = None,
        *,
        F_y_max: tuple[float, float] | None = None,
        aero: tuple[float, float] | None = None,
        dtype: torch.dtype = torch.float64,
    ) -> None:
        """Args:
        settings: model settings (defaults if None); ``seed`` seeds the residual's weights.
        nominal: nominal θ_dyn at v_x = 0; None: the single-track fit of the simulator plant
            at v_x = 0 (then F_y_max and aero default to the fit's peak forces and to the
            load growth between 0 and ``settings.fit_vx``).
        F_y_max: nominal axle peak lateral forces (front, rear) [N], see SingleTrackTorch.
        aero: nominal load growth (k_f, k_r) [s²/m²]; None: (0, 0) unless fitted as above.
        dtype: of all parameters.
        """
        super().__init__()
        s = settings or DynamicsSettings()
        self.settings = s
        if nominal is None:
            nominal, F_fit, aero_fit = plant_nominal(s.fit_vx)
            F_y_max = F_y_max or F_fit
            aero = aero or aero_fit
        self.nominal = nominal
        self.F_y_max = F_y_max
        self.aero = tuple(aero) if aero is not None else (0.0, 0.0)
        self.use_residual = s.use_residual
        self.backbone = SingleTrackTorch(
            nominal, s, F_y_max=F_y_max, aero=(self.aero[0], self.aero[1]), dtype=dtype
        )
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(s.seed)
            self.residual = ResidualNet(s.h, s.hidden, s.residual_bound, dtype=dtype)

    @property
    def h(self) -> int:
        """History length h [steps]."""
        return self.settings.h

    def params(self) -> BackboneParams:
        """θ_dyn's current physical values."""
        return self.backbone.params()

    def _constants(self) -> dict[str, Any]:
        return {
            "feat_scale": _FEATURE_SCALE,
            "io_scale": _U_SCALE + _U_SCALE,
            "bound": self.residual.bound,
        }

    def forward(self, history_x: Tensor, history_u: Tensor, u_next: Tensor, dt: float) -> Tensor:
        """One step of eq. supp_wm_dyn (:meth:`rollout` of one step).

        Args:
            history_x: states x_{t−h+1..t} (B, h, 6); the last is x_t.
            history_u: inputs u_{t−h..t−1} (B, h, 2); history_u[:, j] led to history_x[:, j].
            u_next: u_t (B, 2), held over [t, t + dt).
            dt: step [s].

        Returns:
            x̂_{t+1} (B, 6).
        """
        return self.rollout(history_x, history_u, u_next[:, None], dt)[:, 0]

    def rollout(self, x_hist: Tensor, u_hist: Tensor, u_future: Tensor, dt: float) -> Tensor:
        """Recursive H-step prediction: each x̂_{t+k+1} (B, 6) joins the history of the next,
        the actuator state is carried.

        Args:
            x_hist: (B, h, 6) as ``history_x`` of :meth:`forward`.
            u_hist: (B, h, 2) as ``history_u``.
            u_future: u_t … u_{t+H−1} (B, H, 2).
            dt: step [s].

        Returns:
            x̂_{t+1} … x̂_{t+H} (B, H, 6); step k depends on u_future[:, :k+1] only.
        """
        p = _derived(_TorchOps, self.backbone.values(), self.settings, dt)
        p.update({k: x_hist.new_tensor(v) for k, v in self._constants().items()})
        layers = self.residual.layers() if self.use_residual else None
        carry = _start(_TorchOps, p, self.settings, x_hist, u_hist, layers is not None)
        out = []
        for k in range(u_future.shape[1]):
            carry, x_next = _step(_TorchOps, p, self.settings, layers, carry, u_future[:, k])
            out.append(x_next)
        return torch.stack(out, dim=1)

    def kernel(self) -> DynamicsKernel:
        """A numpy float64 snapshot of the current weights at ``settings.dt``."""
        with torch.no_grad():
            values = {k: float(v) for k, v in self.backbone.values().items()}
            layers = None
            if self.use_residual:
                layers = [
                    (W.double().numpy().copy(), b.double().numpy().copy())
                    for W, b in self.residual.layers()
                ]
        return DynamicsKernel(self.settings, values, layers, self._constants())


class DynamicsKernel:
    """Numpy float64 inference of :class:`EgoDynamicsModel` (a snapshot of its weights): the
    same equations (this module's ``_start`` and ``_step``), no torch, for the world-model
    rollout (S5.4). ``start`` then repeated ``step`` reproduce
    :meth:`EgoDynamicsModel.rollout` at ``dt`` to round-off.
    """

    def __init__(
        self,
        settings: DynamicsSettings,
        values: dict[str, float],
        layers: list[tuple[FloatArray, FloatArray]] | None,
        constants: dict[str, tuple[float, ...]],
    ) -> None:
        """Args:
        settings: the model's settings (dt, h, substeps, tire and actuator models).
        values: θ_dyn and the fixed m, l_f, l_r by BackboneParams name [SI].
        layers: (W (out, in), b (out,)) of the residual MLP; None: backbone only.
        constants: "feat_scale" (7,), "io_scale" (4,), "bound" (3,) of the residual.
        """
        self.settings = settings
        self.dt: float = settings.dt  # [s] model step
        self.h: int = settings.h  # [steps] history length
        self._values = dict(values)
        p = _derived(_NumpyOps, self._values, settings, settings.dt)
        p.update({k: np.asarray(v, dtype=np.float64) for k, v in constants.items()})
        self._p = p
        self._layers = [(np.ascontiguousarray(W), b) for W, b in layers] if layers else None
        self._fused: FusedDynamics | None = None

    def start(self, x_hist: FloatArray, u_hist: FloatArray) -> Carry:
        """Opaque carry from histories x_{t−h+1..t} (B, h, 6) and u_{t−h..t−1} (B, h, 2) [SI],
        as :meth:`EgoDynamicsModel.forward`'s history_x / history_u."""
        xh = np.asarray(x_hist, dtype=np.float64)
        uh = np.asarray(u_hist, dtype=np.float64)
        if xh.ndim != 3 or xh.shape[1:] != (self.h, 6) or uh.shape != (*xh.shape[:2], 2):
            raise ValueError(
                f"x_hist (B, {self.h}, 6) and u_hist (B, {self.h}, 2) expected, "
                f"got {xh.shape}, {uh.shape}"
            )
        return _start(_NumpyOps, self._p, self.settings, xh, uh, self._layers is not None)

    def step(self, carry: Carry, u: FloatArray) -> tuple[Carry, FloatArray]:
        """(new carry, x̂_{t+1} (B, 6)) after holding u = [a_x, δ] (B, 2) [m/s², rad] for
        ``dt``."""
        ua = np.asarray(u, dtype=np.float64)
        new, x_next = _step(_NumpyOps, self._p, self.settings, self._layers, carry, ua)
        return new, x_next

    def params(self) -> BackboneParams:
        """θ_dyn of the snapshot."""
        return BackboneParams(**self._values)

    def start_arrays(
        self, x_hist: FloatArray, u_hist: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """:meth:`start` as arrays: x_t (B, 6), actuator state (B, 2), u_{t−1} (B, 2) and the
        residual's feature rows (B, h, 7) (zeros (B, 1, 7) without a residual)."""
        x, a, u_prev, f = self.start(x_hist, u_hist)
        B = x[0].shape[0]
        return (
            np.stack(x, axis=-1),
            np.stack(a, axis=-1),
            np.stack(u_prev, axis=-1),
            np.ascontiguousarray(f) if f is not None else np.zeros((B, 1, 7)),
        )

    def fused(self) -> FusedDynamics:
        """The snapshot packed for the compiled closed loop (``_jit.closed_loop``)."""
        if self._fused is None:
            from racing.world_model._jit import PRM

            p, s = self._p, self.settings
            prm = np.array([float(p[k]) if k != "vx_min" else VX_MIN for k in PRM])
            layers = self._layers or [(np.zeros((3, 1)), np.zeros(3))]
            self._fused = FusedDynamics(
                prm=prm,
                w_delay=np.asarray(p["w"], dtype=np.float64),
                feat_scale=np.asarray(p["feat_scale"], dtype=np.float64),
                io_scale=np.asarray(p["io_scale"], dtype=np.float64),
                bound=np.asarray(p["bound"], dtype=np.float64),
                wts=tuple(np.ascontiguousarray(W.T, dtype=np.float64) for W, _ in layers),
                bs=tuple(np.ascontiguousarray(b, dtype=np.float64) for _, b in layers),
                tire_sat=s.tire == "saturating",
                act_lag=s.actuator == "lag",
                use_res=self._layers is not None,
            )
        return self._fused


@dataclass(frozen=True)
class FusedDynamics:
    """A :class:`DynamicsKernel` as the arrays of the compiled closed loop (``_jit``)."""

    prm: FloatArray  # (len(_jit.PRM),) backbone values and per-substep constants
    w_delay: FloatArray  # (substeps,) [-] share of each substep under the previous command
    feat_scale: FloatArray  # (7,) residual feature scales
    io_scale: FloatArray  # (4,) command / actuator scales
    bound: FloatArray  # (3,) [m/s, m/s, rad/s] |f_res|
    wts: tuple[FloatArray, ...]  # (in, out) per MLP layer (a dummy one without residual)
    bs: tuple[FloatArray, ...]  # (out,) per layer
    tire_sat: bool  # "saturating" tire (else "linear")
    act_lag: bool  # "lag" actuator (else "none")
    use_res: bool  # the residual f_res is on


# ---- training (S7, eq. supp_s7_update_dyn) ---------------------------------------------------
@dataclass(frozen=True)
class ChannelRMSE:
    """Multi-step prediction RMSE per channel (S3.1, eq. supp_ego_rmse) over a horizon of
    ``horizon`` steps."""

    vx: float  # [m/s]
    vy: float  # [m/s]
    r: float  # [rad/s]
    a_x: float  # [m/s²] a_x = v̇_x − v_y r from finite differences
    a_y: float  # [m/s²] a_y = v̇_y + v_x r from finite differences
    horizon: int  # [steps]
    n_windows: int = 0  # [-] windows averaged over


@dataclass(frozen=True)
class TrainingReport:
    """What :func:`train_dynamics` did."""

    epoch_losses: tuple[float, ...]  # [-] mean normalised loss of each epoch
    rmse_before: ChannelRMSE  # multi-step RMSE on the training data before training
    rmse_after: ChannelRMSE  # ... and after
    params: BackboneParams  # identified θ_dyn
    n_windows: int  # [-] training windows per epoch
    seconds: float  # [s] wall time of the optimisation
    metadata: dict[str, Any] = field(default_factory=dict)  # JSON-serialisable summary


def _as_tensor(a: npt.ArrayLike | Tensor, dtype: torch.dtype) -> Tensor:
    if isinstance(a, Tensor):
        return a.detach().to(dtype=dtype, device="cpu")
    return torch.as_tensor(np.asarray(a, dtype=np.float64), dtype=dtype)


def _windows(
    episodes: Episodes, h: int, H: int, dtype: torch.dtype
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """All windows of all episodes: history x (W, h, 6), history u (W, h, 2), future u
    (W, H, 2), target x_{t+1..t+H} (W, H, 6). Episodes shorter than h + H + 1 give none."""
    parts: list[tuple[Tensor, Tensor, Tensor, Tensor]] = []
    for states, controls in episodes:
        S, U = _as_tensor(states, dtype), _as_tensor(controls, dtype)
        if S.ndim != 2 or S.shape[-1] != 6 or U.shape != (S.shape[0], 2):
            raise ValueError(
                f"states (T, 6) and controls (T, 2) expected, got {S.shape}, {U.shape}"
            )
        if S.shape[0] - H <= h:
            continue  # too short
        starts = torch.arange(h, S.shape[0] - H)  # t: needs u_{t−h} and x_{t+H}
        t = starts[:, None]
        parts.append(
            (
                S[t - h + 1 + torch.arange(h)],  # x_{t−h+1..t}
                U[t - h + torch.arange(h)],  # u_{t−h..t−1}
                U[t + torch.arange(H)],  # u_{t..t+H−1}
                S[t + 1 + torch.arange(H)],  # x_{t+1..t+H}
            )
        )
    if not parts:
        raise ValueError(f"no episode is long enough for h={h}, H={H} (needs {h + H + 1} steps)")
    xh, uh, uF, Y = (torch.cat(c) for c in zip(*parts, strict=True))
    return xh, uh, uF, Y


def _accelerations(x0: Tensor, X: Tensor, dt: float) -> Tensor:
    """(a_x, a_y) (W, H, 2) over steps x0 (W, 6) → X (W, H, 6) by forward differences."""
    seq = torch.cat((x0[:, None], X), dim=1)
    v = seq[..., _VEL]
    dv = (v[:, 1:, :2] - v[:, :-1, :2]) / dt
    vx, vy, r = v[:, :-1, 0], v[:, :-1, 1], v[:, :-1, 2]
    return torch.stack((dv[..., 0] - vy * r, dv[..., 1] + vx * r), dim=-1)


def evaluate_rmse(
    model: EgoDynamicsModel,
    episodes: Episodes,
    *,
    horizon: int | None = None,
    dt: float | None = None,
    chunk: int = 4096,
) -> ChannelRMSE:
    """Multi-step RMSE (S3.1, eq. supp_ego_rmse) of recursive :meth:`EgoDynamicsModel.rollout`
    over all windows of the episodes (each (states (T, 6), controls (T, 2)), sampled every
    ``dt`` [s], the model's if None), averaged over the ``horizon`` steps (the settings'
    ``eval_horizon`` if None); channels vx, vy, r, a_x, a_y."""
    H = horizon or model.settings.eval_horizon
    dt = dt or model.settings.dt
    dtype = next(model.parameters()).dtype
    xh, uh, uF, Y = _windows(episodes, model.h, H, dtype)
    sq = torch.zeros(5, dtype=dtype)
    with torch.no_grad():
        for i in range(0, xh.shape[0], chunk):
            sl = slice(i, i + chunk)
            P = model.rollout(xh[sl], uh[sl], uF[sl], dt)
            x0 = xh[sl, -1]
            err = torch.cat(
                (
                    P[..., _VEL] - Y[sl][..., _VEL],
                    _accelerations(x0, P, dt) - _accelerations(x0, Y[sl], dt),
                ),
                dim=-1,
            )
            sq += (err**2).sum(dim=(0, 1))
    W = int(xh.shape[0])
    rmse = torch.sqrt(sq / (W * H)).tolist()
    return ChannelRMSE(
        vx=rmse[0], vy=rmse[1], r=rmse[2], a_x=rmse[3], a_y=rmse[4], horizon=H, n_windows=W
    )


def train_dynamics(
    model: EgoDynamicsModel,
    episodes: Episodes,
    settings: DynamicsSettings | None = None,
    *,
    progress: Callable[[int, float], None] | None = None,
) -> TrainingReport:
    """Fit θ_dyn and θ_res by eq. supp_s7_update_dyn with Adam, on CPU, seeded.

    The loss of a window is the squared next-state error of (vx, vy, r), each divided by its
    ``loss_scale``, plus ``multistep_weight`` times the same error averaged over a recursive
    rollout of ``multistep_horizon`` steps (the pose is the backbone's kinematics, not
    fitted). With ``use_residual=False`` only θ_dyn is fitted.

    Args:
        model: the model to train (in place), in its own dtype.
        episodes: trajectories of any lengths, each (states (T, 6), controls (T, 2)) sampled
            every ``settings.dt`` [s]; controls[k] is held from states[k] to states[k + 1].
        settings: training settings (the model's if None).
        progress: called with (epoch, mean loss) after each epoch.

    Returns:
        The :class:`TrainingReport`.
    """
    s = settings or model.settings
    dtype = next(model.parameters()).dtype
    episodes = list(episodes)
    rmse_before = evaluate_rmse(model, episodes, horizon=s.eval_horizon, dt=s.dt)
    H = s.multistep_horizon
    xh, uh, uF, Y = _windows(episodes, model.h, H, dtype)
    W = xh.shape[0]
    scale = torch.tensor(s.loss_scale, dtype=dtype)
    groups: list[dict[str, Any]] = [
        {"params": list(model.backbone.parameters()), "lr": s.lr_backbone}
    ]
    if model.use_residual:
        groups.append({"params": list(model.residual.parameters()), "lr": s.lr_residual})
    opt = torch.optim.Adam(groups)
    gen = torch.Generator().manual_seed(s.seed)
    losses: list[float] = []
    t0 = time.perf_counter()
    model.train()
    for epoch in range(s.epochs):
        perm = torch.randperm(W, generator=gen)
        total = 0.0
        for i in range(0, W, s.batch_size):
            b = perm[i : i + s.batch_size]
            P = model.rollout(xh[b], uh[b], uF[b], s.dt)
            e2 = (((P[..., _VEL] - Y[b][..., _VEL]) / scale) ** 2).sum(-1)  # (B, H)
            loss = e2[:, 0].mean() + s.multistep_weight * e2.mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * b.numel()
        losses.append(total / W)
        if progress is not None:
            progress(epoch, losses[-1])
    model.eval()
    seconds = time.perf_counter() - t0
    rmse_after = evaluate_rmse(model, episodes, horizon=s.eval_horizon, dt=s.dt)
    params = model.params()
    metadata = {
        "settings": _settings_dict(s),
        "params": asdict(params),
        "rmse_before": asdict(rmse_before),
        "rmse_after": asdict(rmse_after),
        "epoch_losses": losses,
        "n_windows": W,
        "seconds": seconds,
    }
    return TrainingReport(
        epoch_losses=tuple(losses),
        rmse_before=rmse_before,
        rmse_after=rmse_after,
        params=params,
        n_windows=W,
        seconds=seconds,
        metadata=metadata,
    )


# ---- persistence -----------------------------------------------------------------------------
@dataclass(frozen=True)
class LoadedDynamics:
    """What :func:`load` returns."""

    model: EgoDynamicsModel
    metadata: dict[str, Any]  # the JSON-serialisable dict given to save()


def _settings_dict(s: DynamicsSettings) -> dict[str, Any]:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(s).items()}


def save(model: EgoDynamicsModel, path: str | Path, metadata: dict[str, Any] | None = None) -> None:
    """Write the state dict, the settings, the nominal θ_dyn (with peak forces and aero
    gains) and ``metadata`` (must be JSON-serialisable) with ``torch.save``."""
    meta = dict(metadata or {})
    json.dumps(meta)  # fail here, not at load time
    payload = {
        "format": FORMAT,
        "settings": json.dumps(_settings_dict(model.settings)),
        "nominal": json.dumps(asdict(model.nominal)),
        "F_y_max": json.dumps(model.F_y_max),
        "aero": json.dumps(list(model.aero)),
        "dtype": str(next(model.parameters()).dtype).removeprefix("torch."),
        "metadata": json.dumps(meta),
        "state_dict": model.state_dict(),
    }
    torch.save(payload, Path(path))


def load(path: str | Path) -> LoadedDynamics:
    """Read a model written by :func:`save` (``weights_only`` loading)."""
    payload = torch.load(Path(path), map_location="cpu", weights_only=True)
    if payload.get("format") != FORMAT:
        raise ValueError(f"{path}: not a {FORMAT} file (got {payload.get('format')!r})")
    raw: dict[str, Any] = {
        k: tuple(v) if isinstance(v, list) else v
        for k, v in json.loads(payload["settings"]).items()
    }
    settings = DynamicsSettings(**raw)
    nominal = SingleTrackParams(**json.loads(payload["nominal"]))
    F_y_max = json.loads(payload["F_y_max"])
    aero = json.loads(payload["aero"])
    model = EgoDynamicsModel(
        settings,
        nominal,
        F_y_max=tuple(F_y_max) if F_y_max is not None else None,
        aero=(float(aero[0]), float(aero[1])),
        dtype=getattr(torch, payload["dtype"]),
    )
    model.load_state_dict(payload["state_dict"])
    model.eval()
    return LoadedDynamics(model=model, metadata=json.loads(payload["metadata"]))
