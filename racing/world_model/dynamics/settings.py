"""Settings of the learned ego-dynamics model (S4.1) and its training (S7), and θ_dyn's
physical values (:class:`BackboneParams`); the model is :mod:`racing.world_model.dynamics.model`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

from racing.vehicle import SingleTrackParams

__all__ = [
    "ACTUATOR_MODELS",
    "RMSE_CHANNELS",
    "TIRE_MODELS",
    "BackboneParams",
    "DynamicsSettings",
]

TIRE_MODELS: tuple[str, ...] = ("linear", "saturating")
ACTUATOR_MODELS: tuple[str, ...] = ("none", "lag")
RMSE_CHANNELS: tuple[str, ...] = ("vx", "vy", "r", "a_x", "a_y")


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


def _settings_dict(s: DynamicsSettings) -> dict[str, Any]:
    """The settings as a JSON-serialisable dict (tuples as lists)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(s).items()}
