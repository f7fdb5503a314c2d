"""The objective J = J_track + J_barrier of the constrained iLQR (eq.
supp_control_cost_decomp) and its constraints: the exponential barriers (eq.
supp_barrier_cost), the envelope constraint c_lim (S6.4) and the derivatives on the
augmented state x̃ = [x, u_{k−1}] (8,); the formulas are in :mod:`racing.control.cilqr`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from racing.control import kernels
from racing.control.base import ControlProblem
from racing.control.cilqr.settings import CiLQRSettings
from racing.geometry import wrap_angle
from racing.vehicle.envelope import Envelope

__all__ = ["CostDerivatives", "envelope_grid", "exp_barrier"]

FloatArray = npt.NDArray[np.float64]
_N = 8  # augmented state size: x (6) and u_{k−1} (2)


def exp_barrier(
    c: FloatArray, q1: FloatArray | float, q2: FloatArray | float, z_max: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """B = q1 exp(q2 c) (eq. supp_barrier_cost) with its slope and Gauss–Newton curvature.

    Returns (B, ∂B/∂c, ∂²B/∂c²), shapes of c; for ``z = q2 c ≤ z_max`` these are
    (B, q2 B, q2² B) (eqs. supp_barrier_grad, supp_barrier_hess). Overflow guard (S6.5): past
    z_max the barrier continues as its second-order Taylor polynomial,
    ``q1 e^{z_max} (1 + Δz + Δz²/2)`` with Δz = z − z_max (C², no overflow), so a Newton step
    from deep inside the violated region lands near the boundary in one step instead of the
    fixed 1/q2 steps of the exponential.
    """
    z = q2 * c
    e = q1 * np.exp(np.minimum(z, z_max))
    dz = np.maximum(z - z_max, 0.0)
    return e * (1.0 + dz * (1.0 + 0.5 * dz)), q2 * e * (1.0 + dz), q2 * q2 * e


def envelope_grid(envelope: Envelope) -> FloatArray:
    """E_t at its grid speeds, (V, 5) columns v, a_x,acc, a_x,dec, a_y, c, for the kernels.

    ``Envelope.limits`` interpolates its grid linearly and holds it past the ends, so the
    scaled limits at the grid speeds interpolate to ``limits(v)`` at any v.
    """
    v = np.asarray(envelope.E0.speeds, dtype=np.float64)
    lim = envelope.limits(v)
    return np.column_stack((v, lim.a_x_acc, lim.a_x_dec, lim.a_y, lim.c))


@dataclass(frozen=True)
class CostDerivatives:
    """Stage-cost derivatives along a trajectory on the augmented state x̃_k = [x_k, u_{k−1}].

    Index k of ``l_x``/``l_xx`` is x̃_k (k = 0..H; k = H is the terminal cost), of
    ``l_u``/``l_uu``/``l_ux`` the input u_k (k = 0..H−1).
    """

    l_x: FloatArray  # (H+1, 8)
    l_xx: FloatArray  # (H+1, 8, 8)
    l_u: FloatArray  # (H, 2)
    l_uu: FloatArray  # (H, 2, 2)
    l_ux: FloatArray  # (H, 2, 8) (the Δu coupling −2P on the u_{k−1} block)


@dataclass(frozen=True)
class _EnvelopeTerms:
    """c_lim and its derivatives on x̃_k, k = 1..H; every field (H,)."""

    c: FloatArray  # c_lim [-]
    c_ax: FloatArray  # ∂c/∂a_x [s²/m]
    c_vx: FloatArray  # ∂c/∂v_x [s/m]
    c_r: FloatArray  # ∂c/∂r [s/rad]
    h_ax: FloatArray  # ∂²c/∂a_x² [s⁴/m²]
    h_ay: FloatArray  # ∂²c/∂a_y² [s⁴/m²] (∂²c = h_ay ∇a_y ∇a_yᵀ + indefinite part, dropped)
    vx: FloatArray  # [m/s]
    r: FloatArray  # [rad/s]


@dataclass(frozen=True)
class _Constants:
    """The arrays of J that depend on the settings and H only (:func:`_constants`)."""

    w: FloatArray  # (H, 6) diag of Q_k (Q_H = scale Q), 0 on X, Y
    W_xy: FloatArray  # (H, 2, 2) position block for tracking = "xy"
    R: FloatArray  # (2,)
    P: FloatArray  # (2,)
    qx1: FloatArray  # (8,) state-bound barriers [v_x, v_y, r, road] × [up, low]
    qx2: FloatArray  # (8,)
    qu1: FloatArray  # (4,) input-bound barriers [a_x, δ] × [up, low]
    qu2: FloatArray  # (4,)
    u_lim: FloatArray  # (4,) c = ±u − lim of the input bounds


@functools.lru_cache(maxsize=32)
def _constants(st: CiLQRSettings, H: int) -> _Constants:
    """Built once per (settings, H): the solver calls it every cycle with the same pair."""
    w = np.tile(np.asarray(st.Q, dtype=np.float64), (H, 1))
    w[-1] *= st.Q_terminal_scale
    W_xy = np.zeros((H, 2, 2))
    W_xy[:, 0, 0], W_xy[:, 1, 1] = w[:, 0], w[:, 1]
    w[:, 0:2] = 0.0
    qx = [st.barrier_speed, st.barrier_vy, st.barrier_yaw, st.barrier_road]
    qs = np.repeat(np.asarray(qx, dtype=np.float64), 2, axis=0)  # (8, 2)
    qu = np.repeat(np.asarray([st.barrier_accel, st.barrier_steer], dtype=np.float64), 2, axis=0)
    out = _Constants(
        w=w,
        W_xy=W_xy,
        R=np.asarray(st.R, dtype=np.float64),
        P=np.asarray(st.P, dtype=np.float64),
        qx1=np.ascontiguousarray(qs[:, 0]),
        qx2=np.ascontiguousarray(qs[:, 1]),
        qu1=np.ascontiguousarray(qu[:, 0]),
        qu2=np.ascontiguousarray(qu[:, 1]),
        u_lim=np.array([st.a_max, -st.a_min, st.delta_max, st.delta_max]),
    )
    return out  # shared between problems: not to be written to


class _Objective:
    """J of one :class:`ControlProblem` (per-problem constants precomputed).

    :meth:`cost` and :meth:`derivatives` run the compiled kernels
    (:func:`racing.control.kernels.cost`, :func:`~racing.control.kernels.derivatives`) on
    :attr:`packed`; :meth:`cost_numpy` and :meth:`derivatives_numpy` are the same formulas
    vectorised over k in numpy, the readable reference the kernels are tested against.
    """

    def __init__(
        self, problem: ControlProblem, st: CiLQRSettings, env_grid: FloatArray | None = None
    ) -> None:
        self.problem = problem
        self.st = st
        H = problem.H
        self.H = H
        c = _constants(st, H)
        # copies: the kernels are compiled for writable C-contiguous arrays
        road = np.array(problem.road[1:], dtype=np.float64)
        n = np.ascontiguousarray(road[:, 0:2])  # (H, 2) unit left normals
        self.n = n
        self.d_max = np.ascontiguousarray(road[:, 2])
        self.d_min = np.ascontiguousarray(road[:, 3])
        self.x_ref = np.array(problem.x_ref[1:], dtype=np.float64)  # (H, 6)
        self.p_ref = self.x_ref[:, 0:2]
        self.u_ref = np.array(problem.u_ref, dtype=np.float64)
        self.u_prev = np.array(problem.u_prev, dtype=np.float64)
        # tracking weights of x_1 … x_H: position block W (H, 2, 2) and diag w (H, 6)
        if st.tracking == "path":  # q_lat n̂ n̂ᵀ + q_lon t̂ t̂ᵀ with t̂ = (n_y, −n_x)
            W = kernels.path_weights(n, float(st.q_lat), float(st.q_lon))
            W[-1] *= st.Q_terminal_scale
        else:
            W = c.W_xy
        self.W, self.w = W, c.w
        self.R, self.P = c.R, c.P
        self.on = st.barriers
        self.qx1, self.qx2, self.qu1, self.qu2 = c.qx1, c.qx2, c.qu1, c.qu2
        # c = sign · x[idx] − lim for the six speed / v_y / r bounds and the four input bounds
        self._box_lim = np.array(
            [problem.v_max, -st.v_min, st.vy_max, st.vy_max, st.r_max, st.r_max]
        )
        self._u_lim = c.u_lim
        self.q_env = st.barrier_envelope
        self.env = problem.envelope
        p_env = st.envelope_exponent
        self.packed = kernels.Objective(
            x_ref=self.x_ref,
            w=c.w,
            W=W,
            u_ref=self.u_ref,
            n=n,
            d_max=self.d_max,
            d_min=self.d_min,
            R=c.R,
            P=c.P,
            u_prev=self.u_prev,
            qx1=c.qx1,
            qx2=c.qx2,
            x_lim=self._box_lim,
            qu1=c.qu1,
            qu2=c.qu2,
            u_lim=c.u_lim,
            env=envelope_grid(problem.envelope) if env_grid is None else env_grid,
            z_max=float(st.barrier_z_max),
            q1_env=float(self.q_env[0]),
            q2_env=float(self.q_env[1]),
            v_thr=float(st.v_thr),
            p_env=0.0 if p_env is None else float(p_env),
            composite=st.envelope_hessian == "composite",
            barriers=bool(st.barriers),
        )

    # box constraints on x_1..x_H, columns [v_x up, v_x low, v_y up, v_y low, r up, r low,
    # road up, road low], and on u_0..u_{H−1}, columns [a_x up, a_x low, δ up, δ low]
    _box_idx = np.array([3, 3, 4, 4, 5, 5])
    _box_sign = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])
    _u_idx = np.array([0, 0, 1, 1])
    _u_sign = _box_sign[:4]

    def cost(self, X: FloatArray, U: FloatArray) -> float:
        """J (eq. supp_control_cost_decomp) of X (H+1, 6), U (H, 2) (compiled)."""
        return float(kernels.cost(X, U, self.packed))

    def derivatives(self, X: FloatArray, U: FloatArray) -> CostDerivatives:
        """l_x, l_xx, l_u, l_uu, l_ux of :class:`CostDerivatives` at X (H+1, 6), U (H, 2)
        (compiled)."""
        l_x, l_xx, l_u, l_uu, l_ux = kernels.derivatives(X, U, self.packed)
        return CostDerivatives(l_x=l_x, l_xx=l_xx, l_u=l_u, l_uu=l_uu, l_ux=l_ux)

    # ---- pieces ------------------------------------------------------------------------------
    def _errors(self, X: FloatArray) -> FloatArray:
        e = X[1:] - self.x_ref
        e[:, 2] = wrap_angle(e[:, 2])
        return e

    def _state_constraints(self, X: FloatArray) -> FloatArray:
        """c (H, 8) of x_1..x_H: v_x up/low, v_y up/low, r up/low, road up/low."""
        x = X[1:]
        d = np.sum(self.n * (x[:, 0:2] - self.p_ref), axis=1)
        c = np.empty((self.H, 8))
        c[:, 0:6] = x[:, self._box_idx] * self._box_sign - self._box_lim
        c[:, 6] = d - self.d_max
        c[:, 7] = self.d_min - d
        return c

    def _input_constraints(self, U: FloatArray) -> FloatArray:
        """c (H, 4) of u_0..u_{H−1}: a_x up/low, δ up/low."""
        return U[:, self._u_idx] * self._u_sign - self._u_lim

    def envelope_value(self, X: FloatArray, U: FloatArray) -> FloatArray:
        """c_lim (H,) of :meth:`envelope_constraint` without derivatives (the cost path)."""
        vx, r, a_x = X[1:, 3], X[1:, 5], U[:, 0]
        lim = self.env.limits(vx)
        s_x = a_x / np.where(a_x >= 0.0, lim.a_x_acc, lim.a_x_dec)
        s_y = vx * r / lim.a_y
        p_e = self.st.envelope_exponent
        if p_e == 2.0:
            c = s_x * s_x + s_y * s_y - 1.0
        else:
            pe = lim.c if p_e is None else p_e
            c = np.abs(s_x) ** pe + np.abs(s_y) ** pe - 1.0
        return np.where(np.abs(vx) < self.st.v_thr, -1.0, c)

    def envelope_constraint(self, X: FloatArray, U: FloatArray) -> _EnvelopeTerms:
        """c_lim (eq. supp_limit_constraint_quad) on (x_k, u_{k−1}), k = 1..H, with its first
        derivatives and the PSD part of its second derivatives (:class:`_EnvelopeTerms`).

        a_x = u_{k−1,0}, a_y ≈ v_x r at x_k; a_x,max by the sign of a_x; limits of E_t at v_x,k,
        held fixed for differentiation; c = −1 and zero derivatives where |v_x| < v_thr (S6.5).
        """
        vx, r, a_x = X[1:, 3], X[1:, 5], U[:, 0]
        lim = self.env.limits(vx)
        ax_max = np.where(a_x >= 0.0, lim.a_x_acc, lim.a_x_dec)
        ay_max = lim.a_y
        a_y = vx * r
        p_e = self.st.envelope_exponent
        if p_e == 2.0:
            sx, sy = a_x / ax_max, a_y / ay_max
            c = sx * sx + sy * sy - 1.0
            g_ax = 2.0 * sx / ax_max
            g_ay = 2.0 * sy / ay_max
            h_ax = 2.0 / (ax_max * ax_max)
            h_ay = 2.0 / (ay_max * ay_max)
        else:
            pe = lim.c if p_e is None else np.full_like(vx, p_e)
            sx, sy = np.abs(a_x) / ax_max, np.abs(a_y) / ay_max
            c = sx**pe + sy**pe - 1.0
            g_ax = pe * sx ** (pe - 1.0) * np.sign(a_x) / ax_max
            g_ay = pe * sy ** (pe - 1.0) * np.sign(a_y) / ay_max
            # p (p−1) s^(p−2) / a_max², s floored so that p < 2 stays finite at s = 0
            h_ax = pe * (pe - 1.0) * np.maximum(sx, 1e-3) ** (pe - 2.0) / (ax_max * ax_max)
            h_ay = pe * (pe - 1.0) * np.maximum(sy, 1e-3) ** (pe - 2.0) / (ay_max * ay_max)
        h_ax = np.broadcast_to(h_ax, c.shape)
        h_ay = np.broadcast_to(h_ay, c.shape)
        off = np.abs(vx) < self.st.v_thr
        if np.any(off):
            c = np.where(off, -1.0, c)
            g_ax, g_ay = np.where(off, 0.0, g_ax), np.where(off, 0.0, g_ay)
            h_ax, h_ay = np.where(off, 0.0, h_ax), np.where(off, 0.0, h_ay)
        return _EnvelopeTerms(
            c=c, c_ax=g_ax, c_vx=g_ay * r, c_r=g_ay * vx, h_ax=h_ax, h_ay=h_ay, vx=vx, r=r
        )

    # ---- J and its derivatives, numpy reference -----------------------------------------------
    def cost_numpy(self, X: FloatArray, U: FloatArray) -> float:
        """:meth:`cost` vectorised in numpy (the reference)."""
        e = self._errors(X)
        ep = e[:, 0:2]
        J = float(np.einsum("ki,kij,kj->", ep, self.W, ep) + np.sum(self.w * e * e))
        du_ref = U - self.u_ref
        du = np.diff(U, axis=0, prepend=self.u_prev[None])
        J += float(np.sum(self.R * du_ref * du_ref) + np.sum(self.P * du * du))
        if self.on:
            z = self.st.barrier_z_max
            cx = self._state_constraints(X)
            J += float(np.sum(exp_barrier(cx, self.qx1, self.qx2, z)[0]))
            J += float(np.sum(exp_barrier(self._input_constraints(U), self.qu1, self.qu2, z)[0]))
            c_env = self.envelope_value(X, U)
            J += float(np.sum(exp_barrier(c_env, self.q_env[0], self.q_env[1], z)[0]))
        return J

    def derivatives_numpy(self, X: FloatArray, U: FloatArray) -> CostDerivatives:
        """:meth:`derivatives` vectorised in numpy (the reference)."""
        H, W, w, P = self.H, self.W, self.w, self.P
        e = self._errors(X)
        l_x = np.zeros((H + 1, _N))
        l_x[1:, 0:2] = 2.0 * np.einsum("kij,kj->ki", W, e[:, 0:2])
        l_x[1:, 2:6] = 2.0 * w[:, 2:6] * e[:, 2:6]
        du = np.diff(U, axis=0, prepend=self.u_prev[None])
        l_u = 2.0 * self.R * (U - self.u_ref) + 2.0 * self.P * du
        l_x[0:H, 6:8] -= 2.0 * self.P * du
        # constant Hessian blocks of the tracking and smoothness terms
        l_xx = np.zeros((H + 1, _N, _N))
        l_xx[1:, 0:2, 0:2] = 2.0 * W
        l_xx[1:, 2:6, 2:6] = 2.0 * np.einsum("ki,ij->kij", w[:, 2:6], np.eye(4))
        l_xx[0:H, 6:8, 6:8] += np.diag(2.0 * P)
        l_uu = np.broadcast_to(np.diag(2.0 * (self.R + P)), (H, 2, 2)).copy()
        l_ux = np.zeros((H, 2, _N))
        l_ux[:, :, 6:8] = -np.diag(2.0 * P)
        if self.on:
            z = self.st.barrier_z_max
            # state boxes on x_1..x_H: v_x, v_y, r pairs and the road pair (∂c/∂p = ±n̂)
            cx = self._state_constraints(X)
            _, b1, b2 = exp_barrier(cx, self.qx1, self.qx2, z)
            for j, i in enumerate((3, 4, 5)):
                l_x[1:, i] += b1[:, 2 * j] - b1[:, 2 * j + 1]
                l_xx[1:, i, i] += b2[:, 2 * j] + b2[:, 2 * j + 1]
            n = self.n
            l_x[1:, 0:2] += (b1[:, 6] - b1[:, 7])[:, None] * n
            l_xx[1:, 0:2, 0:2] += (b2[:, 6] + b2[:, 7])[:, None, None] * (
                n[:, :, None] * n[:, None, :]
            )
            # input boxes on u_k
            _, b1, b2 = exp_barrier(self._input_constraints(U), self.qu1, self.qu2, z)
            l_u[:, 0] += b1[:, 0] - b1[:, 1]
            l_u[:, 1] += b1[:, 2] - b1[:, 3]
            l_uu[:, 0, 0] += b2[:, 0] + b2[:, 1]
            l_uu[:, 1, 1] += b2[:, 2] + b2[:, 3]
            # envelope on x̃_k = [x_k, u_{k−1}], k = 1..H: eqs. supp_lu_limit, supp_luu_limit
            # (a_x = x̃_k[6]), supp_lx_limit, supp_lxx_limit and their cross block
            E = self.envelope_constraint(X, U)
            _, s1, s2 = exp_barrier(E.c, self.q_env[0], self.q_env[1], z)
            g = np.stack([E.c_vx, E.c_r, E.c_ax], axis=1)  # ∇c over (v_x, r, a_x), (H, 3)
            Hc = s2[:, None, None] * (g[:, :, None] * g[:, None, :])  # Gauss–Newton
            if self.st.envelope_hessian == "composite":
                w = np.stack([E.r, E.vx], axis=1)  # ∂a_y/∂(v_x, r)
                Hc[:, 0:2, 0:2] += (s1 * E.h_ay)[:, None, None] * (w[:, :, None] * w[:, None, :])
                Hc[:, 2, 2] += s1 * E.h_ax
            idx = np.array([3, 5, 6])
            l_x[1:, idx] += s1[:, None] * g
            l_xx[1:, idx[:, None], idx[None, :]] += Hc
        return CostDerivatives(l_x=l_x, l_xx=l_xx, l_u=l_u, l_uu=l_uu, l_ux=l_ux)
