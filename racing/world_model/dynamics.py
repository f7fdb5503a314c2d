"""Learned ego-dynamics model (S4.1): a differentiable single-track backbone plus a residual.

Eq. supp_wm_dyn::

    x̂_{t+1} = f_dyn(x_t, u_t; θ_dyn) + f_res(x_{t−h:t}, u_{t−h:t}; θ_res)

trained on next-state (and short multi-step) prediction error, eq. supp_s7_update_dyn.

State and input as in S6.1 (``racing.control.dynamics``, frames per ``docs/conventions.md``)::

    x = [X, Y, psi, vx, vy, r]   world position [m], heading ψ [rad], body velocities [m/s],
                                 yaw rate [rad/s]                                   (..., 6)
    u = [a_x, delta]             commanded longitudinal acceleration [m/s²], front road-wheel
                                 angle δ [rad]                                      (..., 2)

Backbone f_dyn (:class:`SingleTrackTorch`) is eq. supp_dyn_system integrated by explicit Euler
(eq. supp_euler) in ``substeps`` steps of ``dt / substeps``, exactly
:func:`racing.control.dynamics.step` at the nominal parameters, extended by three terms that
are the identity there::

    a_x,eff = k_ax a_x − c_x v_x |v_x|               longitudinal response gain, speed² term
    F_y     = C α                                    tire "linear" (f_c)
    F_y     = μ F_y,max tanh(C α / (μ F_y,max))      tire "saturating" (peak force μ F_y,max)

θ_dyn = (C_f, C_r, I_z, μ, k_ax, c_x) is learnable, each stored as an unconstrained raw tensor
ρ and mapped into its physical range by ``lo + (hi − lo) σ(ρ)`` (initialised at the nominal
value); m, l_f, l_r are measured and fixed. μ only acts with the "saturating" tire.

Residual f_res (:class:`ResidualNet`) is an MLP over the last h body-frame velocities, yaw
rates, finite-difference accelerations and controls (no absolute pose, so it is invariant
to where the car is), bounded by ``tanh`` and zero-initialised in its last layer, so an
untrained :class:`EgoDynamicsModel` is the backbone exactly. It corrects (vx, vy, r) of the
next state; the pose comes from the backbone's kinematics.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch import Tensor, nn

from racing.control.dynamics import VX_MIN, SingleTrackParams
from racing.sim.vehicle import single_track_fit

__all__ = [
    "RMSE_CHANNELS",
    "TIRE_MODELS",
    "BackboneParams",
    "ChannelRMSE",
    "DynamicsSettings",
    "EgoDynamicsModel",
    "LoadedDynamics",
    "ResidualNet",
    "SingleTrackTorch",
    "TrainingReport",
    "evaluate_rmse",
    "load",
    "save",
    "train_dynamics",
]

TIRE_MODELS: tuple[str, ...] = ("linear", "saturating")
RMSE_CHANNELS: tuple[str, ...] = ("vx", "vy", "r", "a_x", "a_y")
_VEL = slice(3, 6)  # (vx, vy, r) in the state
# Feature / loss normalisation of (vx, vy, r, a_x, a_y, a_x cmd, delta): typical magnitudes.
_FEATURE_SCALE = (50.0, 3.0, 1.0, 10.0, 10.0, 10.0, 0.3)  # [m/s, m/s, rad/s, m/s² ×3, rad]


@dataclass(frozen=True)
class DynamicsSettings:
    """Settings of the ego-dynamics model and its training (S4.1, S7)."""

    h: int = 4  # [steps] history length of f_res (states x_{t−h+1..t}, inputs u_{t−h..t−1})
    hidden: tuple[int, ...] = (64, 64)  # [-] hidden widths of the residual MLP
    dt: float = 0.05  # [s] prediction step Δt
    substeps: int = 4  # [-] Euler substeps of the backbone per Δt (stability, see control)
    tire: str = "linear"  # tire model of the backbone, one of TIRE_MODELS
    use_residual: bool = True  # False: the ablation "without the residual" (f_dyn only)
    residual_bound: tuple[float, float, float] = (0.5, 0.5, 0.2)  # [m/s, m/s, rad/s] |f_res|
    # physical ranges of θ_dyn, as factors of the nominal value (lo, hi) [-]
    C_f_range: tuple[float, float] = (0.3, 2.0)  # [-] × nominal C_f
    C_r_range: tuple[float, float] = (0.3, 2.0)  # [-] × nominal C_r
    I_z_range: tuple[float, float] = (0.5, 2.0)  # [-] × nominal I_z
    mu_range: tuple[float, float] = (0.3, 2.0)  # [-] peak-force scale μ (nominal 1)
    k_ax_range: tuple[float, float] = (0.5, 1.5)  # [-] longitudinal response gain (nominal 1)
    c_x_range: tuple[float, float] = (-1e-3, 1e-3)  # [1/m] speed² deceleration (nominal 0)
    fit_vx: float = 40.0  # [m/s] speed of the nominal single-track fit of the plant
    lr_backbone: float = 3e-2  # [-] Adam step on the raw θ_dyn
    lr_residual: float = 1e-3  # [-] Adam step on θ_res
    epochs: int = 30  # [-] passes over the training windows
    batch_size: int = 64  # [windows] per Adam step
    multistep_horizon: int = 5  # [steps] H of the multi-step loss (1: next-state only)
    multistep_weight: float = 0.5  # [-] weight of the multi-step term beside the one-step term
    loss_scale: tuple[float, float, float] = (0.1, 0.1, 0.02)  # [m/s, m/s, rad/s] error units
    eval_horizon: int = 10  # [steps] horizon of the multi-step RMSE in the report
    seed: int = 0  # [-] torch.manual_seed of initialisation and shuffling

    def __post_init__(self) -> None:
        if self.tire not in TIRE_MODELS:
            raise ValueError(f"unknown tire model {self.tire!r}; known: {', '.join(TIRE_MODELS)}")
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
        nominal = {"C_f": 1.0, "C_r": 1.0, "I_z": 1.0, "mu": 1.0, "k_ax": 1.0, "c_x": 0.0}
        for name, nom in nominal.items():
            lo, hi = getattr(self, f"{name}_range")
            if not (lo < nom < hi):
                raise ValueError(f"{name}_range must bracket the nominal {nom}, got {(lo, hi)}")


@dataclass(frozen=True)
class BackboneParams:
    """θ_dyn's current physical values (plus the fixed m, l_f, l_r), in SI units."""

    m: float  # [kg] mass (fixed)
    l_f: float  # [m] CG to front axle (fixed)
    l_r: float  # [m] CG to rear axle (fixed)
    I_z: float  # [kg m²] yaw moment of inertia
    C_f: float  # [N/rad] front axle cornering stiffness
    C_r: float  # [N/rad] rear axle cornering stiffness
    mu: float  # [-] peak-force scale of the "saturating" tire
    F_yf_max: float  # [N] front axle peak lateral force μ F_yf,max
    F_yr_max: float  # [N] rear axle peak lateral force μ F_yr,max
    k_ax: float  # [-] longitudinal response gain on the commanded a_x
    c_x: float  # [1/m] speed² deceleration coefficient (a_x,eff −= c_x v_x |v_x|)

    def single_track(self) -> SingleTrackParams:
        """The :class:`racing.control.dynamics.SingleTrackParams` part (the linear f_c)."""
        return SingleTrackParams(
            m=self.m, I_z=self.I_z, l_f=self.l_f, l_r=self.l_r, C_f=self.C_f, C_r=self.C_r
        )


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
    bounded learnable θ_dyn, Euler-integrated (eq. supp_euler), batched over leading axes.

    At the nominal parameters with the "linear" tire it computes the same
    :func:`racing.control.dynamics.f_c` and :func:`~racing.control.dynamics.step`.
    """

    def __init__(
        self,
        nominal: SingleTrackParams,
        settings: DynamicsSettings | None = None,
        *,
        F_y_max: tuple[float, float] | None = None,
        dtype: torch.dtype = torch.float64,
    ) -> None:
        """Args:
        nominal: the nominal θ_dyn (m, l_f, l_r fixed; C_f, C_r, I_z the initial values).
        settings: ranges, tire model and substeps (defaults if None).
        F_y_max: nominal axle peak lateral forces (front, rear) [N] of the "saturating" tire;
            None: the static axle loads times μ = 1 (``m g l_r / L``, ``m g l_f / L``).
        dtype: of the raw parameters (float64: the nominal values exactly, see
            :class:`EgoDynamicsModel`).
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

    def params(self) -> BackboneParams:
        """The current physical values of θ_dyn (floats, SI units)."""
        with torch.no_grad():
            mu = float(self.mu())
            return BackboneParams(
                m=self.m,
                l_f=self.l_f,
                l_r=self.l_r,
                I_z=float(self.I_z()),
                C_f=float(self.C_f()),
                C_r=float(self.C_r()),
                mu=mu,
                F_yf_max=mu * self.F_yf_max0,
                F_yr_max=mu * self.F_yr_max0,
                k_ax=float(self.k_ax()),
                c_x=float(self.c_x()),
            )

    def f_c(self, x: Tensor, u: Tensor) -> Tensor:
        """ẋ (..., 6) of eq. supp_dyn_system at states x (..., 6) and inputs u (..., 2)."""
        psi, vx, vy, r = x[..., 2], x[..., 3], x[..., 4], x[..., 5]
        a_x, delta = u[..., 0], u[..., 1]
        C_f, C_r, I_z = self.C_f(), self.C_r(), self.I_z()
        vxs = torch.clamp(vx, min=VX_MIN)
        alpha_f = delta - torch.atan2(vy + self.l_f * r, vxs)
        alpha_r = -torch.atan2(vy - self.l_r * r, vxs)
        if self.settings.tire == "linear":
            F_yf, F_yr = C_f * alpha_f, C_r * alpha_r
        else:
            mu = self.mu()
            Ff_max, Fr_max = mu * self.F_yf_max0, mu * self.F_yr_max0
            F_yf = Ff_max * torch.tanh(C_f * alpha_f / Ff_max)
            F_yr = Fr_max * torch.tanh(C_r * alpha_r / Fr_max)
        a_eff = self.k_ax() * a_x - self.c_x() * vx * torch.abs(vx)
        cd = torch.cos(delta)
        return torch.stack(
            torch.broadcast_tensors(
                vx * torch.cos(psi) - vy * torch.sin(psi),
                vx * torch.sin(psi) + vy * torch.cos(psi),
                r,
                a_eff + vy * r,
                (F_yf * cd + F_yr) / self.m - vx * r,
                (self.l_f * F_yf * cd - self.l_r * F_yr) / I_z,
            ),
            dim=-1,
        )

    def forward(self, x: Tensor, u: Tensor, dt: float) -> Tensor:
        """x_{k+1} (..., 6) = ``substeps`` Euler steps of ``dt / substeps`` [s] (eq. supp_euler)
        from x (..., 6) under the held input u (..., 2)."""
        n = self.settings.substeps
        h = dt / n
        for _ in range(n):
            x = x + h * self.f_c(x, u)
        return x


def _body_features(history_x: Tensor, history_u: Tensor, dt: float) -> Tensor:
    """Per-step features (B, h, 7): vx, vy, r, a_x, a_y, a_x cmd, δ, normalised.

    a_x = v̇_x − v_y r and a_y = v̇_y + v_x r from backward differences of the history (zero at
    the first step); the command history_u[:, j] is the input that led to history_x[:, j].
    """
    v = history_x[..., _VEL]
    vx, vy, r = v[..., 0], v[..., 1], v[..., 2]
    dv = torch.zeros_like(v[..., :2])
    dv[:, 1:] = (v[:, 1:, :2] - v[:, :-1, :2]) / dt
    a_x = dv[..., 0] - vy * r
    a_y = dv[..., 1] + vx * r
    a_x[:, 0] = 0.0
    a_y[:, 0] = 0.0
    feats = torch.stack((vx, vy, r, a_x, a_y, history_u[..., 0], history_u[..., 1]), dim=-1)
    return feats / feats.new_tensor(_FEATURE_SCALE)


class ResidualNet(nn.Module):
    """f_res of eq. supp_wm_dyn: correction (B, 3) of the next (vx, vy, r) [m/s, m/s, rad/s]
    from the last h body-frame states and controls; ``bound ⊙ tanh(MLP(·))``, last layer
    zero-initialised (f_res ≡ 0 untrained)."""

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
        width = 7 * h + 2
        for w in hidden:
            layers += [nn.Linear(width, w, dtype=dtype), nn.Tanh()]
            width = w
        last = nn.Linear(width, 3, dtype=dtype)
        nn.init.zeros_(last.weight)
        nn.init.zeros_(last.bias)
        layers.append(last)
        self.mlp = nn.Sequential(*layers)
        self.bound = tuple(float(b) for b in bound)

    def forward(self, history_x: Tensor, history_u: Tensor, u_next: Tensor, dt: float) -> Tensor:
        """Args: history_x (B, h, 6) x_{t−h+1..t}; history_u (B, h, 2) u_{t−h..t−1};
        u_next (B, 2) u_t; dt [s]. Returns Δ(vx, vy, r) (B, 3)."""
        feats = _body_features(history_x, history_u, dt).flatten(1)
        u_n = u_next / u_next.new_tensor(_FEATURE_SCALE[5:])
        return feats.new_tensor(self.bound) * torch.tanh(self.mlp(torch.cat((feats, u_n), dim=-1)))


class EgoDynamicsModel(nn.Module):
    """x̂_{t+1} = f_dyn(x_t, u_t; θ_dyn) + f_res(x_{t−h:t}, u_{t−h:t}; θ_res), eq. supp_wm_dyn.

    ``use_residual=False`` (from the settings) is the ablation "without the residual".
    Built in float64 by default (the backbone then starts at the nominal θ_dyn to round-off
    and identification is free of float32 noise; the model is small, CPU is enough);
    ``.float()`` converts it for speed.
    """

    def __init__(
        self,
        settings: DynamicsSettings | None = None,
        nominal: SingleTrackParams | None = None,
        *,
        F_y_max: tuple[float, float] | None = None,
        dtype: torch.dtype = torch.float64,
    ) -> None:
        """Args:
        settings: model settings (defaults if None); ``seed`` seeds the residual's weights.
        nominal: nominal θ_dyn; None: the single-track fit of the simulator plant at
            ``settings.fit_vx`` (then F_y_max defaults to the fit's peak forces).
        F_y_max: nominal axle peak lateral forces (front, rear) [N], see SingleTrackTorch.
        dtype: of all parameters.
        """
        super().__init__()
        s = settings or DynamicsSettings()
        self.settings = s
        if nominal is None:
            fit = single_track_fit(vx=s.fit_vx)
            nominal = SingleTrackParams(
                m=fit.m, I_z=fit.I_z, l_f=fit.l_f, l_r=fit.l_r, C_f=fit.C_f, C_r=fit.C_r
            )
            F_y_max = F_y_max or (fit.F_yf_max, fit.F_yr_max)
        self.nominal = nominal
        self.F_y_max = F_y_max
        self.use_residual = s.use_residual
        self.backbone = SingleTrackTorch(nominal, s, F_y_max=F_y_max, dtype=dtype)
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

    def forward(self, history_x: Tensor, history_u: Tensor, u_next: Tensor, dt: float) -> Tensor:
        """One step of eq. supp_wm_dyn.

        Args:
            history_x: states x_{t−h+1..t} (B, h, 6); the last is x_t.
            history_u: inputs u_{t−h..t−1} (B, h, 2); history_u[:, j] led to history_x[:, j].
            u_next: u_t (B, 2), held over [t, t + dt).
            dt: step [s].

        Returns:
            x̂_{t+1} (B, 6).
        """
        x_next = self.backbone(history_x[:, -1], u_next, dt)
        if not self.use_residual:
            return x_next
        d = self.residual(history_x, history_u, u_next, dt)
        return torch.cat((x_next[:, :3], x_next[:, 3:] + d), dim=-1)

    def rollout(self, x_hist: Tensor, u_hist: Tensor, u_future: Tensor, dt: float) -> Tensor:
        """Recursive H-step prediction: each x̂_{t+k+1} (B, 6) joins the history of the next.

        Args:
            x_hist: (B, h, 6) as ``history_x`` of :meth:`forward`.
            u_hist: (B, h, 2) as ``history_u``.
            u_future: u_t … u_{t+H−1} (B, H, 2).
            dt: step [s].

        Returns:
            x̂_{t+1} … x̂_{t+H} (B, H, 6); step k depends on u_future[:, :k+1] only.
        """
        out = []
        for k in range(u_future.shape[1]):
            u_k = u_future[:, k]
            x_next = self.forward(x_hist, u_hist, u_k, dt)
            out.append(x_next)
            x_hist = torch.cat((x_hist[:, 1:], x_next[:, None]), dim=1)
            u_hist = torch.cat((u_hist[:, 1:], u_k[:, None]), dim=1)
        return torch.stack(out, dim=1)


# ---- training (S7, eq. supp_s7_update_dyn) ---------------------------------------------------
@dataclass(frozen=True)
class ChannelRMSE:
    """Multi-step prediction RMSE per channel (S3.1) over a horizon of ``horizon`` steps."""

    vx: float  # [m/s]
    vy: float  # [m/s]
    r: float  # [rad/s]
    a_x: float  # [m/s²] a_x = v̇_x − v_y r from finite differences
    a_y: float  # [m/s²] a_y = v̇_y + v_x r from finite differences
    horizon: int  # [steps]


@dataclass(frozen=True)
class TrainingReport:
    """What :func:`train_dynamics` did."""

    epoch_losses: tuple[float, ...]  # [-] mean normalised loss of each epoch
    rmse_before: ChannelRMSE  # multi-step RMSE of the model before training
    rmse_after: ChannelRMSE  # ... and after
    params: BackboneParams  # identified θ_dyn
    n_windows: int  # [-] training windows per epoch
    metadata: dict[str, Any] = field(default_factory=dict)  # JSON-serialisable summary


def _as_tensor(a: npt.ArrayLike | Tensor, dtype: torch.dtype) -> Tensor:
    if isinstance(a, Tensor):
        return a.detach().to(dtype=dtype, device="cpu")
    return torch.as_tensor(np.asarray(a, dtype=np.float64), dtype=dtype)


def _windows(
    states: Tensor, controls: Tensor, h: int, H: int
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """All windows of the trajectories: history x (W, h, 6), history u (W, h, 2), future u
    (W, H, 2), target x_{t+1..t+H} (W, H, 6); controls[:, t] acts on states[:, t]."""
    T = states.shape[1]
    starts = torch.arange(h, T - H)  # t: needs u_{t−h} and x_{t+H}
    if starts.numel() == 0:
        raise ValueError(f"trajectories of {T} steps are too short for h={h}, H={H}")
    t = starts[:, None]
    ix = t - h + 1 + torch.arange(h)  # x_{t−h+1..t}
    iu = t - h + torch.arange(h)  # u_{t−h..t−1}
    iF = t + torch.arange(H)  # u_{t..t+H−1}
    iY = t + 1 + torch.arange(H)  # x_{t+1..t+H}
    xh = states[:, ix].flatten(0, 1)
    uh = controls[:, iu].flatten(0, 1)
    uF = controls[:, iF].flatten(0, 1)
    Y = states[:, iY].flatten(0, 1)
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
    states: npt.ArrayLike | Tensor,
    controls: npt.ArrayLike | Tensor,
    *,
    horizon: int | None = None,
    dt: float | None = None,
) -> ChannelRMSE:
    """Multi-step RMSE (S3.1) of recursive :meth:`EgoDynamicsModel.rollout` over all windows of
    states (N, T, 6) / controls (N, T, 2), channels vx, vy, r, a_x, a_y."""
    H = horizon or model.settings.eval_horizon
    dt = dt or model.settings.dt
    dtype = next(model.parameters()).dtype
    S, U = _as_tensor(states, dtype), _as_tensor(controls, dtype)
    xh, uh, uF, Y = _windows(S, U, model.h, H)
    with torch.no_grad():
        P = model.rollout(xh, uh, uF, dt)
        x0 = xh[:, -1]
        err = torch.cat(
            (P[..., _VEL] - Y[..., _VEL], _accelerations(x0, P, dt) - _accelerations(x0, Y, dt)),
            dim=-1,
        )
        rmse = torch.sqrt(torch.mean(err**2, dim=(0, 1))).tolist()
    return ChannelRMSE(vx=rmse[0], vy=rmse[1], r=rmse[2], a_x=rmse[3], a_y=rmse[4], horizon=H)


def train_dynamics(
    model: EgoDynamicsModel,
    states: npt.ArrayLike | Tensor,
    controls: npt.ArrayLike | Tensor,
    settings: DynamicsSettings | None = None,
    *,
    progress: Callable[[int, float], None] | None = None,
) -> TrainingReport:
    """Fit θ_dyn and θ_res by eq. supp_s7_update_dyn with Adam, on CPU, seeded.

    The loss of a window is the squared next-state error of (vx, vy, r), each divided by its
    ``loss_scale``, plus ``multistep_weight`` times the same error averaged over a recursive
    rollout of ``multistep_horizon`` steps (the pose is the backbone's kinematics, not
    fitted). Data are trajectories sampled every ``settings.dt``; ``controls[:, t]`` is the
    input held from ``states[:, t]`` to ``states[:, t + 1]``.

    Args:
        model: the model to train (in place), in its own dtype.
        states: (N, T, 6) states.
        controls: (N, T, 2) inputs.
        settings: training settings (the model's if None).
        progress: called with (epoch, mean loss) after each epoch.

    Returns:
        The :class:`TrainingReport`.
    """
    s = settings or model.settings
    dtype = next(model.parameters()).dtype
    S, U = _as_tensor(states, dtype), _as_tensor(controls, dtype)
    if S.ndim != 3 or S.shape[-1] != 6 or U.shape != (*S.shape[:2], 2):
        raise ValueError(
            f"states (N, T, 6) and controls (N, T, 2) expected, got {S.shape}, {U.shape}"
        )
    rmse_before = evaluate_rmse(model, S, U, horizon=s.eval_horizon, dt=s.dt)
    H = s.multistep_horizon
    xh, uh, uF, Y = _windows(S, U, model.h, H)
    W = xh.shape[0]
    scale = torch.tensor(s.loss_scale, dtype=dtype)
    groups: list[dict[str, Any]] = [
        {"params": list(model.backbone.parameters()), "lr": s.lr_backbone}
    ]
    if model.use_residual:
        groups.append({"params": list(model.residual.parameters()), "lr": s.lr_residual})
    opt = torch.optim.Adam(groups)
    gen = torch.Generator().manual_seed(s.seed)
    torch.manual_seed(s.seed)
    losses: list[float] = []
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
    rmse_after = evaluate_rmse(model, S, U, horizon=s.eval_horizon, dt=s.dt)
    params = model.params()
    metadata = {
        "settings": _settings_dict(s),
        "params": asdict(params),
        "rmse_before": asdict(rmse_before),
        "rmse_after": asdict(rmse_after),
        "epoch_losses": losses,
        "n_windows": W,
    }
    return TrainingReport(
        epoch_losses=tuple(losses),
        rmse_before=rmse_before,
        rmse_after=rmse_after,
        params=params,
        n_windows=W,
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
    """Write the state dict, the settings, the nominal θ_dyn and ``metadata`` (must be
    JSON-serialisable) with ``torch.save``."""
    meta = dict(metadata or {})
    json.dumps(meta)  # fail here, not at load time
    payload = {
        "format": "limitrace.ego_dynamics/1",
        "settings": json.dumps(_settings_dict(model.settings)),
        "nominal": json.dumps(asdict(model.nominal)),
        "F_y_max": json.dumps(model.F_y_max),
        "dtype": str(next(model.parameters()).dtype).removeprefix("torch."),
        "metadata": json.dumps(meta),
        "state_dict": model.state_dict(),
    }
    torch.save(payload, Path(path))


def load(path: str | Path) -> LoadedDynamics:
    """Read a model written by :func:`save` (``weights_only`` loading)."""
    payload = torch.load(Path(path), map_location="cpu", weights_only=True)
    if payload.get("format") != "limitrace.ego_dynamics/1":
        raise ValueError(f"{path}: not a limitrace ego-dynamics file")
    raw: dict[str, Any] = {
        k: tuple(v) if isinstance(v, list) else v
        for k, v in json.loads(payload["settings"]).items()
    }
    settings = DynamicsSettings(**raw)
    nominal = SingleTrackParams(**json.loads(payload["nominal"]))
    F_y_max = json.loads(payload["F_y_max"])
    model = EgoDynamicsModel(
        settings,
        nominal,
        F_y_max=tuple(F_y_max) if F_y_max is not None else None,
        dtype=getattr(torch, payload["dtype"]),
    )
    model.load_state_dict(payload["state_dict"])
    model.eval()
    return LoadedDynamics(model=model, metadata=json.loads(payload["metadata"]))
