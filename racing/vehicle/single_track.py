"""Control-oriented single-track model (S6.1), its fit to the car, Euler steps and Jacobians (S6.2).

State and input (eqs. supp_control_state, supp_control_input; frames and signs per
``docs/conventions.md``)::

    x0 = X      world x of the CG [m]
    x1 = Y      world y of the CG [m]
    x2 = psi    heading ψ, world +x to body +x, CCW [rad] (integrated, not wrapped)
    x3 = vx     body longitudinal velocity [m/s]
    x4 = vy     body lateral velocity, left + [m/s]
    x5 = r      yaw rate [rad/s]

    u0 = a_x    commanded longitudinal acceleration [m/s²]
    u1 = delta  front road-wheel angle δ, left + [rad]

Continuous dynamics f_c (eq. supp_dyn_system) with linear tires ``F_yf = C_f α_f``,
``F_yr = C_r α_r`` and the slip angles of docs/conventions.md::

    α_f = δ − atan2(v_y + l_f r, v̄_x),   α_r = −atan2(v_y − l_r r, v̄_x),   v̄_x = max(v_x, VX_MIN)

    Ẋ = v_x cos ψ − v_y sin ψ          v̇_x = a_x + v_y r
    Ẏ = v_x sin ψ + v_y cos ψ          v̇_y = (F_yf cos δ + F_yr)/m − v_x r
    ψ̇ = r                              ṙ   = (l_f F_yf cos δ − l_r F_yr)/I_z

``VX_MIN`` floors only the slip-angle denominator (standstill and reverse): below it the
slip angles no longer depend on v_x and the Jacobian entries ∂α/∂v_x are zero.

Sign of ∂F_yf/∂δ: with these slip angles (positive α → positive, leftward force)
``∂F_yf/∂δ = +C_f``. The paper writes −C_f under S6.2 because it uses the opposite slip-angle
sign; g_{5,2}, g_{6,2} below are the same physics (steer left → push left).

Discretisation (eq. supp_euler) is explicit Euler, optionally with ``substeps`` Euler steps of
``h = dt / substeps`` inside one ``dt`` (``substeps = 1`` is the paper's step exactly). Explicit
Euler on the lateral/yaw modes is stable only for ``h λ < 2`` with
``λ ≈ max((C_f + C_r)/m, (l_f² C_f + l_r² C_r)/I_z) / v_x`` (about 34 1/s at 30 m/s for the
default car), so a single Euler step of 0.1 s diverges below ~50 m/s and of 0.05 s below
~20 m/s; :func:`euler_substeps` picks a safe count.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from racing.vehicle import _kernels as kernels
from racing.vehicle._kernels import VX_MIN
from racing.vehicle.params import VehicleParams, wheel_loads
from racing.vehicle.tire import load_sensitive_mu, mf_B_from_peak

__all__ = [
    "INPUT_NAMES",
    "STATE_NAMES",
    "VX_MIN",
    "SingleTrackFit",
    "SingleTrackParams",
    "euler_substeps",
    "f_c",
    "jacobians",
    "jacobians_batch",
    "jacobians_c",
    "lateral_rate",
    "rollout",
    "single_track_fit",
    "step",
    "theta",
]

FloatArray = npt.NDArray[np.float64]

STATE_NAMES: tuple[str, ...] = ("X", "Y", "psi", "vx", "vy", "r")
INPUT_NAMES: tuple[str, ...] = ("a_x", "delta")
# VX_MIN [m/s], the floor of the slip-angle denominator v̄_x = max(v_x, VX_MIN), is defined
# beside the compiled model (racing.vehicle._kernels) and re-exported here


@dataclass(frozen=True, slots=True)
class SingleTrackParams:
    """θ_dyn of eq. supp_euler: the single-track model's physical parameters."""

    m: float  # [kg] mass
    I_z: float  # [kg m²] yaw moment of inertia about the CG
    l_f: float  # [m] CG to front axle
    l_r: float  # [m] CG to rear axle
    C_f: float  # [N/rad] front axle cornering stiffness (both tires)
    C_r: float  # [N/rad] rear axle cornering stiffness (both tires)

    def __post_init__(self) -> None:
        for name in ("m", "I_z", "l_f", "l_r", "C_f", "C_r"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"SingleTrackParams.{name} must be finite and > 0, got {value}")

    @classmethod
    def from_vehicle(
        cls, params: VehicleParams | None = None, *, vx: float = 40.0, mu: float = 1.0
    ) -> SingleTrackParams:
        """The best single-track fit of the simulator plant at speed ``vx`` [m/s] and friction
        ``mu`` [-] (:func:`single_track_fit`)."""
        fit = single_track_fit(params, vx=vx, mu=mu)
        return cls(m=fit.m, I_z=fit.I_z, l_f=fit.l_f, l_r=fit.l_r, C_f=fit.C_f, C_r=fit.C_r)


# ---- the fit to the car ---------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class SingleTrackFit:
    """Parameters of the control-oriented single-track model (S6.1) that match the plant.

    ``F_yf = C_f alpha_f`` and ``F_yr = C_r alpha_r`` in the linear range, with the slip
    angles of ``docs/conventions.md``. ``F_yf_max, F_yr_max`` are the axles' peak lateral
    forces (pure slip, no lateral load transfer) at the fitted speed.
    """

    m: float  # [kg] mass
    I_z: float  # [kg m²] yaw inertia
    l_f: float  # [m] CG to front axle
    l_r: float  # [m] CG to rear axle
    C_f: float  # [N/rad] front axle cornering stiffness (two tires)
    C_r: float  # [N/rad] rear axle cornering stiffness (two tires)
    F_yf_max: float  # [N] front axle peak lateral force
    F_yr_max: float  # [N] rear axle peak lateral force
    vx: float  # [m/s] speed the aero load was taken at
    mu: float  # [-] road friction the fit assumes


def single_track_fit(
    params: VehicleParams | None = None, *, vx: float = 40.0, mu: float = 1.0
) -> SingleTrackFit:
    """Single-track (S6.1) parameters that best match the plant around speed ``vx``.

    Axle cornering stiffness is the sum of the two tires' initial slopes ``B_y C_y D_y`` at the
    static + aero axle load (split evenly left/right), optimum temperature and road friction
    ``mu``; mass, yaw inertia and axle distances are the plant's.

    Args:
        params: plant parameters (defaults if None).
        vx: speed for the downforce share of the load [m/s].
        mu: road friction coefficient [-].
    """
    p = params or VehicleParams()
    B_y = mf_B_from_peak(p.C_y, p.E_y, p.alpha_peak)
    # constant speed: a_x = 0, the drive force balancing drag pitches by F_drag h_drag / L
    fl, _, rl, _ = wheel_loads(p, vx, 0.0, 0.0)
    out = []
    for F_z in (fl, rl):
        D_y = mu * load_sensitive_mu(F_z, p.mu0, p.p_D2, p.F_z0) * F_z
        out.append((2.0 * B_y * p.C_y * D_y, 2.0 * D_y))
    (C_f, F_yf_max), (C_r, F_yr_max) = out
    return SingleTrackFit(
        m=p.m,
        I_z=p.I_z,
        l_f=p.l_f,
        l_r=p.l_r,
        C_f=C_f,
        C_r=C_r,
        F_yf_max=F_yf_max,
        F_yr_max=F_yr_max,
        vx=vx,
        mu=mu,
    )


# ---- continuous dynamics ---------------------------------------------------------------------
def f_c(x: npt.ArrayLike, u: npt.ArrayLike, p: SingleTrackParams) -> FloatArray:
    """ẋ = f_c(x, u) of eq. supp_dyn_system, broadcast over leading axes.

    Args:
        x: state(s) (..., 6).
        u: input(s) (..., 2).
        p: model parameters.

    Returns:
        ẋ of shape (..., 6).
    """
    xa = np.asarray(x, dtype=np.float64)
    ua = np.asarray(u, dtype=np.float64)
    psi, vx, vy, r = xa[..., 2], xa[..., 3], xa[..., 4], xa[..., 5]
    a_x, delta = ua[..., 0], ua[..., 1]
    vxs = np.maximum(vx, VX_MIN)
    F_yf = p.C_f * (delta - np.arctan2(vy + p.l_f * r, vxs))
    F_yr = p.C_r * (-np.arctan2(vy - p.l_r * r, vxs))
    c, s, cd = np.cos(psi), np.sin(psi), np.cos(delta)
    return np.stack(
        np.broadcast_arrays(
            vx * c - vy * s,
            vx * s + vy * c,
            r,
            a_x + vy * r,
            (F_yf * cd + F_yr) / p.m - vx * r,
            (p.l_f * F_yf * cd - p.l_r * F_yr) / p.I_z,
        ),
        axis=-1,
    )


def step(
    x: npt.ArrayLike, u: npt.ArrayLike, p: SingleTrackParams, dt: float, *, substeps: int = 1
) -> FloatArray:
    """x_{k+1} = x_k + f_c(x_k, u_k) Δt (eq. supp_euler), as ``substeps`` Euler steps of
    ``dt / substeps``; ``x`` (6,) or (N, 6) with ``u`` (2,) or (N, 2)."""
    n = _check_substeps(substeps)
    xa = np.asarray(x, dtype=np.float64)
    ua = np.asarray(u, dtype=np.float64)
    h = dt / n
    if xa.shape == (6,) and ua.shape == (2,):
        # copies: the kernel is compiled for writable C-contiguous arrays
        return kernels.st_rollout(np.array(xa), np.array(ua).reshape(1, 2), theta(p), h, n)[1]
    for _ in range(n):
        xa = xa + h * f_c(xa, ua, p)
    return xa


def rollout(
    x0: npt.ArrayLike, U: npt.ArrayLike, p: SingleTrackParams, dt: float, *, substeps: int = 1
) -> FloatArray:
    """States X (H+1, 6) from x0 (6,) under inputs U (H, 2) with :func:`step`; X[0] = x0."""
    n = _check_substeps(substeps)
    x0a = np.array(x0, dtype=np.float64)  # copies: writable C-contiguous for the kernel
    Ua = np.array(U, dtype=np.float64)
    if x0a.shape != (6,) or Ua.ndim != 2 or Ua.shape[1] != 2:
        raise ValueError(f"rollout needs x0 (6,) and U (H, 2), got {x0a.shape}, {Ua.shape}")
    return kernels.st_rollout(x0a, Ua, theta(p), dt / n, n)


def theta(p: SingleTrackParams) -> FloatArray:
    """θ (6,) = [m, I_z, l_f, l_r, C_f, C_r] of ``p``, the compiled kernels' layout
    (:data:`racing.vehicle._kernels.THETA`)."""
    return np.array([p.m, p.I_z, p.l_f, p.l_r, p.C_f, p.C_r])


# ---- Jacobians -------------------------------------------------------------------------------
def jacobians_c(
    x: npt.ArrayLike, u: npt.ArrayLike, p: SingleTrackParams
) -> tuple[FloatArray, FloatArray]:
    """Analytic ∂f_c/∂x (eq. supp_A_jacobian, eq. supp_A_pos) and ∂f_c/∂u (eq.
    supp_B_jacobian), broadcast over leading axes.

    Args:
        x: state(s) (..., 6).
        u: input(s) (..., 2).
        p: model parameters.

    Returns:
        A_c (..., 6, 6), B_c (..., 6, 2).
    """
    xa = np.asarray(x, dtype=np.float64)
    ua = np.asarray(u, dtype=np.float64)
    lead = np.broadcast_shapes(xa.shape[:-1], ua.shape[:-1])
    psi, vx, vy, r = xa[..., 2], xa[..., 3], xa[..., 4], xa[..., 5]
    delta = ua[..., 1]
    vxs = np.maximum(vx, VX_MIN)
    on = vx > VX_MIN  # ∂v̄_x/∂v_x
    num_f = vy + p.l_f * r
    num_r = vy - p.l_r * r
    D_f = vxs * vxs + num_f * num_f
    D_r = vxs * vxs + num_r * num_r
    F_yf = p.C_f * (delta - np.arctan2(num_f, vxs))
    # ∂F_y/∂(v_x, v_y, r) of the linear tires
    dFf_dvx = np.where(on, p.C_f * num_f / D_f, 0.0)
    dFf_dvy = -p.C_f * vxs / D_f
    dFf_dr = -p.C_f * p.l_f * vxs / D_f
    dFr_dvx = np.where(on, p.C_r * num_r / D_r, 0.0)
    dFr_dvy = -p.C_r * vxs / D_r
    dFr_dr = p.C_r * p.l_r * vxs / D_r
    c, s = np.cos(psi), np.sin(psi)
    cd, sd = np.cos(delta), np.sin(delta)
    A_c = np.zeros((*lead, 6, 6))
    A_c[..., 0, 2] = -vx * s - vy * c  # f_{1,3}
    A_c[..., 0, 3] = c
    A_c[..., 0, 4] = -s
    A_c[..., 1, 2] = vx * c - vy * s  # f_{2,3}
    A_c[..., 1, 3] = s
    A_c[..., 1, 4] = c
    A_c[..., 2, 5] = 1.0
    A_c[..., 3, 4] = r
    A_c[..., 3, 5] = vy
    A_c[..., 4, 3] = (cd * dFf_dvx + dFr_dvx) / p.m - r  # f_{5,4}
    A_c[..., 4, 4] = (cd * dFf_dvy + dFr_dvy) / p.m  # f_{5,5}
    A_c[..., 4, 5] = (cd * dFf_dr + dFr_dr) / p.m - vx  # f_{5,6}
    A_c[..., 5, 3] = (p.l_f * cd * dFf_dvx - p.l_r * dFr_dvx) / p.I_z  # f_{6,4}
    A_c[..., 5, 4] = (p.l_f * cd * dFf_dvy - p.l_r * dFr_dvy) / p.I_z  # f_{6,5}
    A_c[..., 5, 5] = (p.l_f * cd * dFf_dr - p.l_r * dFr_dr) / p.I_z  # f_{6,6}
    G = p.C_f * cd - sd * F_yf  # cos δ ∂F_yf/∂δ − sin δ F_yf with ∂F_yf/∂δ = +C_f
    B_c = np.zeros((*lead, 6, 2))
    B_c[..., 3, 0] = 1.0
    B_c[..., 4, 1] = G / p.m  # g_{5,2}
    B_c[..., 5, 1] = p.l_f * G / p.I_z  # g_{6,2}
    return A_c, B_c


def jacobians_batch(
    X: npt.ArrayLike, U: npt.ArrayLike, p: SingleTrackParams, dt: float, *, substeps: int = 1
) -> tuple[FloatArray, FloatArray]:
    """Discrete Jacobians of :func:`step` along a trajectory (eq. supp_discrete_jacobians).

    With ``substeps = 1``: ``A_k = I + Δt ∂f_c/∂x``, ``B_k = Δt ∂f_c/∂u`` at (x_k, u_k). With n
    substeps of h the chain rule over the intermediate states x_k^j gives
    ``A_k = Π_j (I + h A_c^j)`` and ``B_k = Σ_j (Π_{i>j} (I + h A_c^i)) h B_c^j``. Vectorised
    over the horizon (a Python loop only over substeps).

    Args:
        X: states (H, 6) (x_0 … x_{H−1}).
        U: inputs (H, 2).
        p: model parameters.
        dt: step [s].
        substeps: Euler substeps per step.

    Returns:
        A (H, 6, 6), B (H, 6, 2).
    """
    n = _check_substeps(substeps)
    Xa = np.asarray(X, dtype=np.float64)
    Ua = np.asarray(U, dtype=np.float64)
    eye = np.eye(6)
    if n == 1:
        A_c, B_c = jacobians_c(Xa, Ua, p)
        return eye + dt * A_c, dt * B_c
    h = dt / n
    A: FloatArray | None = None
    B: FloatArray | None = None
    xs = Xa
    for j in range(n):
        A_c, B_c = jacobians_c(xs, Ua, p)
        A_j = eye + h * A_c
        if A is None or B is None:
            A, B = A_j, h * B_c
        else:
            A = A_j @ A
            B = A_j @ B + h * B_c
        if j + 1 < n:
            xs = xs + h * f_c(xs, Ua, p)
    assert A is not None and B is not None
    return A, B


def jacobians(
    x: npt.ArrayLike, u: npt.ArrayLike, p: SingleTrackParams, dt: float, *, substeps: int = 1
) -> tuple[FloatArray, FloatArray]:
    """Discrete A (6, 6) = I + Δt A_c, B (6, 2) = Δt B_c at one (x, u) (eq.
    supp_discrete_jacobians); see :func:`jacobians_batch` for substeps."""
    A, B = jacobians_batch(
        np.asarray(x, dtype=np.float64)[None],
        np.asarray(u, dtype=np.float64)[None],
        p,
        dt,
        substeps=substeps,
    )
    return A[0], B[0]


# ---- Euler stability -------------------------------------------------------------------------
def lateral_rate(p: SingleTrackParams, vx: float) -> float:
    """λ [1/s]: the fastest lateral / yaw rate of the linear tires at speed ``vx`` [m/s],
    ``max((C_f + C_r)/m, (l_f² C_f + l_r² C_r)/I_z) / max(vx, VX_MIN)``."""
    k = max((p.C_f + p.C_r) / p.m, (p.l_f**2 * p.C_f + p.l_r**2 * p.C_r) / p.I_z)
    return k / max(float(vx), VX_MIN)


def euler_substeps(
    p: SingleTrackParams, vx: float, dt: float, *, gain: float = 1.0, max_substeps: int = 8
) -> int:
    """The fewest Euler substeps n with ``(dt / n) λ(vx) ≤ gain``, in [1, max_substeps].

    ``gain < 2`` keeps explicit Euler stable on the lateral/yaw modes, ``gain ≤ 1`` also keeps
    them non-oscillating; λ from :func:`lateral_rate`.
    """
    if not (gain > 0.0 and max_substeps >= 1):
        raise ValueError("gain must be > 0 and max_substeps >= 1")
    n = math.ceil(dt * lateral_rate(p, vx) / gain - 1e-9)
    return int(min(max(n, 1), max_substeps))


def _check_substeps(substeps: int) -> int:
    if not (isinstance(substeps, int) and substeps >= 1):
        raise ValueError(f"substeps must be an int >= 1, got {substeps!r}")
    return substeps
