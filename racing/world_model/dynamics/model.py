"""The learned ego-dynamics model (S4.1, eq. supp_wm_dyn) in torch (:class:`EgoDynamicsModel`,
for training) and its numpy float64 snapshot (:class:`DynamicsKernel`, for the world-model
rollout, S5.4); the equations both call are :mod:`racing.world_model.dynamics.equations`.

State x = [X, Y, psi, vx, vy, r] (..., 6) and input u = [a_x, delta] (..., 2) in SI units.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch import Tensor, nn

from racing.vehicle import VX_MIN, SingleTrackParams, plant_nominal
from racing.world_model.dynamics.equations import (
    Carry,
    _derived,
    _NumpyOps,
    _rhs,
    _start,
    _step,
    _TorchOps,
)
from racing.world_model.dynamics.settings import BackboneParams, DynamicsSettings

__all__ = [
    "DynamicsKernel",
    "EgoDynamicsModel",
    "FusedDynamics",
    "ResidualNet",
    "SingleTrackTorch",
]

FloatArray = npt.NDArray[np.float64]
# Feature / loss normalisation of (vx, vy, r, a_x, a_y, a_x cmd, delta): typical magnitudes.
_FEATURE_SCALE = (50.0, 3.0, 1.0, 10.0, 10.0, 10.0, 0.3)  # [m/s, m/s, rad/s, m/s² ×3, rad]
_U_SCALE = (10.0, 0.3)  # [m/s², rad] of the next command and of the actuator state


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
    same equations (``_start`` and ``_step`` of :mod:`racing.world_model.dynamics.equations`),
    no torch, for the world-model rollout (S5.4). ``start`` then repeated ``step`` reproduce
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
