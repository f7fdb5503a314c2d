"""The OSQP LTV MPC controller (``osqp_mpc``): linearise around the shifted previous
solution, fill the QP's values, solve with OSQP (warm-started), clamp and re-roll."""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np
import numpy.typing as npt
import osqp

from racing.control.base import ControlProblem, ControlSolution
from racing.control.mpc_osqp.qp import _INF, _QP, _TWO_PI, NS, NU, NX, _Layout, _layout
from racing.control.mpc_osqp.settings import MPCSettings
from racing.geometry import wrap_angle
from racing.vehicle.single_track import (
    SingleTrackParams,
    euler_substeps,
    jacobians_batch,
    rollout,
    step,
)

__all__ = ["OsqpMPC"]

FloatArray = npt.NDArray[np.float64]


class OsqpMPC:
    """Linear time-varying MPC on OSQP with name ``osqp_mpc`` (a :class:`TrackingController`).

    Args:
        params: single-track parameters (S6.1); ``SingleTrackParams.from_vehicle()`` if None.
        settings: weights, limits and solver options.

    ``setup_count`` says how many times the OSQP workspace was built (once per horizon
    length H); every other cycle only updates values.
    """

    name = "osqp_mpc"

    def __init__(
        self, params: SingleTrackParams | None = None, *, settings: MPCSettings | None = None
    ) -> None:
        self.params = params or SingleTrackParams.from_vehicle()
        self.settings = settings or MPCSettings()
        self.setup_count = 0
        self._n_sub = 1  # Euler substeps of the current cycle
        st = self.settings
        rho1 = np.array([st.rho_road_l1, st.rho_v_l1, st.rho_env_l1])
        rho2 = np.array([st.rho_road_l2, st.rho_v_l2, st.rho_env_l2])
        # slack unit σ: the QP's slack variable is s / σ, so its penalty gradient is O(1)
        self._sigma = 1.0 / np.maximum(np.maximum(rho1, np.sqrt(rho2)), 1.0)
        self._rho1_qp = rho1 * self._sigma
        self._rho2_qp = rho2 * self._sigma**2
        self._solver: osqp.OSQP | None = None
        self._lay: _Layout | None = None
        self._X: FloatArray | None = None  # (H+1, 6) last predicted states, ψ unwrapped
        self._U: FloatArray | None = None  # (H, 2) last inputs
        self._S: FloatArray | None = None  # (H, 3) last slacks
        self._y: FloatArray | None = None  # (m,) last duals

    # ---- TrackingController ---------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the warm start; the OSQP workspace (sparsity pattern) is kept."""
        self._X = self._U = self._S = self._y = None

    def solve(self, problem: ControlProblem) -> ControlSolution:
        """One receding-horizon solve (``sqp_iterations`` QPs); u[0] is to be applied."""
        t0 = time.perf_counter()
        st = self.settings
        H = problem.H
        if self._lay is None or self._lay.H != H:
            self._lay = _layout(H, st.env_sides, self._sigma)
            self._solver = None
            self.reset()
        lay = self._lay

        x0 = np.array(problem.x0, dtype=np.float64)
        for name in ("x0", "x_ref", "u_ref", "u_prev"):
            if not np.all(np.isfinite(getattr(problem, name))):
                raise ValueError(f"ControlProblem.{name} must be finite")
        if np.any(np.isnan(problem.road)) or not np.all(np.isfinite(problem.road[:, 0:2])):
            raise ValueError("ControlProblem.road: normals must be finite, bounds not NaN")
        x_ref = np.array(problem.x_ref, dtype=np.float64)
        x_ref[:, 2] = np.unwrap(x_ref[:, 2])
        x_ref[:, 2] += _TWO_PI * round((x0[2] - x_ref[0, 2]) / _TWO_PI)
        u_prev = np.array(problem.u_prev, dtype=np.float64)
        u_prev = np.clip(u_prev, (st.a_min, -st.delta_max), (st.a_max, st.delta_max))
        v_low = float(min(x0[3], x_ref[:, 3].min()))
        self._n_sub = st.substeps or euler_substeps(self.params, v_low, problem.dt)

        Xb, Ub, S, y = self._nominal(problem, x0, u_prev)
        iterations = 0
        status = ""
        converged = True
        for _ in range(st.sqp_iterations):
            qp = self._values(problem, x0, x_ref, u_prev, Xb, Ub)
            y_ws = y.copy()  # the x_0 rows' multipliers follow from the first dynamics rows'
            y_ws[lay.r_x0] = -np.einsum("ji,j->i", qp.A_dyn[0], y_ws[lay.r_dyn[0]])
            x_ws = np.zeros(lay.n)  # δ = 0 is the nominal itself
            x_ws[lay.isl] = S / self._sigma
            res = self._solve_qp(qp, x_ws, y_ws)
            iterations += int(res.info.iter)
            status = str(res.info.status)
            z = np.asarray(res.x, dtype=np.float64)
            y_new = np.asarray(res.y, dtype=np.float64)
            if not (np.all(np.isfinite(z)) and np.all(np.isfinite(y_new))):
                # infeasible or diverged (the slacks make this rare): keep the last nominal
                converged = False
                y = np.zeros(lay.m)
                status += "; kept the nominal inputs"
                break
            y = y_new
            Xb = Xb + z[lay.ix]
            Ub = Ub + z[lay.iu]
            S = np.maximum(z[lay.isl], 0.0) * self._sigma
            converged = converged and status == "solved"
        U = self._clamp(Ub, u_prev, problem.dt)
        X = rollout(x0, U, self.params, problem.dt, substeps=self._n_sub)
        self._X, self._U, self._S, self._y = X, U, S, y

        relaxed = [
            nm
            for nm, s in zip(("road", "speed", "envelope"), S.max(axis=0), strict=True)
            if s > 1e-3
        ]
        if relaxed:
            status += "; relaxed: " + ", ".join(relaxed)
        cost = self._cost(problem, X, U, x_ref, u_prev, S)
        X_out = X.copy()
        X_out[:, 2] = wrap_angle(X_out[:, 2])
        return ControlSolution(
            u=U,
            x=X_out,
            cost=cost,
            iterations=iterations,
            converged=converged,
            solve_ms=1e3 * (time.perf_counter() - t0),
            status=status,
        )

    # ---- pieces -------------------------------------------------------------------------------
    def _nominal(
        self, problem: ControlProblem, x0: FloatArray, u_prev: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """(x̄ (H+1, 6), ū (H, 2), slacks (H, 3), duals (m,)) to linearise and warm start at."""
        lay = self._lay
        assert lay is not None
        H = lay.H
        if self._X is None or self._U is None or self._S is None or self._y is None:
            # reference-based start: u_ref made admissible, rolled out from x_0
            Ub = self._clamp(np.array(problem.u_ref, dtype=np.float64), u_prev, problem.dt)
            Xb = rollout(x0, Ub, self.params, problem.dt, substeps=self._n_sub)
            return Xb, Ub, np.zeros((H, NS)), np.zeros(lay.m)
        Xp, Up = self._X, self._U
        Xb = np.empty((H + 1, NX))
        Xb[:-1] = Xp[1:]
        Xb[-1] = step(Xp[-1], Up[-1], self.params, problem.dt, substeps=self._n_sub)
        Xb[:, 2] += _TWO_PI * round((x0[2] - Xb[0, 2]) / _TWO_PI)
        Ub = np.empty((H, NU))
        Ub[:-1] = Up[1:]
        Ub[-1] = Up[-1]
        S = np.empty((H, NS))
        S[:-1] = self._S[1:]
        S[-1] = self._S[-1]
        return Xb, Ub, S, self._y[lay.row_shift]

    def _values(
        self,
        problem: ControlProblem,
        x0: FloatArray,
        x_ref: FloatArray,
        u_prev: FloatArray,
        Xb: FloatArray,
        Ub: FloatArray,
    ) -> _QP:
        """The QP's values at the nominal (Xb, Ub): Hessian, gradient, A, l, u."""
        lay, st, dt, H = self._lay, self.settings, problem.dt, problem.H
        assert lay is not None
        # ---- dynamics: A_k, B_k and the defects d_k = f_d(x̄_k, ū_k) − x̄_{k+1} ----
        n_sub = self._n_sub
        A_k, B_k = jacobians_batch(Xb[:-1], Ub, self.params, dt, substeps=n_sub)
        d = step(Xb[:-1], Ub, self.params, dt, substeps=n_sub) - Xb[1:]

        # ---- road geometry ----
        nrm = np.array(problem.road[:, 0:2], dtype=np.float64)
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
        n1 = nrm[1:]  # (H, 2) steps 1..H
        nx_, ny_ = n1[:, 0], n1[:, 1]
        dp = Xb[1:, 0:2] - x_ref[1:, 0:2]
        lat_bar = np.einsum("ki,ki->k", n1, dp)

        # ---- envelope polygon at each step's operating point ----
        gx, gy, active = self._envelope_rows(problem, x_ref, Xb, Ub)
        vb, rb = Xb[1:, 3], Xb[1:, 5]

        # ---- A values ----
        Ax = lay.A_const.copy()
        Ax[lay.a_A] = A_k.ravel()
        Ax[lay.a_B] = B_k.ravel()
        Ax[lay.a_road] = np.repeat(n1[:, None, :], 2, axis=1).ravel()
        Ax[lay.a_env_ax] = gx.ravel()
        Ax[lay.a_env_v] = (gy * rb[:, None]).ravel()
        Ax[lay.a_env_r] = (gy * vb[:, None]).ravel()

        # ---- bounds ----
        lo = np.full(lay.m, -_INF)
        hi = np.full(lay.m, _INF)
        lo[lay.r_x0] = hi[lay.r_x0] = x0 - Xb[0]
        lo[lay.r_dyn] = hi[lay.r_dyn] = -d
        u_lo = np.array([st.a_min, -st.delta_max])
        u_hi = np.array([st.a_max, st.delta_max])
        lo[lay.r_u] = u_lo - Ub
        hi[lay.r_u] = u_hi - Ub
        dd = st.delta_rate_max * dt
        delta_before = np.concatenate(([u_prev[1]], Ub[:-1, 1]))
        lo[lay.r_rate] = -dd - (Ub[:, 1] - delta_before)
        hi[lay.r_rate] = dd - (Ub[:, 1] - delta_before)
        hi[lay.r_road[:, 0]] = problem.road[1:, 2] - lat_bar
        lo[lay.r_road[:, 1]] = problem.road[1:, 3] - lat_bar
        off = min(st.road_first_step, H + 1) - 1  # rows of steps 1 … road_first_step − 1
        hi[lay.r_road[:off, 0]] = _INF
        lo[lay.r_road[:off, 1]] = -_INF
        v_cap = min(st.v_max, float(problem.v_max))
        hi[lay.r_v[:, 0]] = v_cap - Xb[1:, 3]
        lo[lay.r_v[:, 1]] = st.v_min - Xb[1:, 3]
        a_y_bar = vb * rb
        env_hi = 1.0 - gx * Ub[:, 0:1] - gy * a_y_bar[:, None]
        hi[lay.r_env] = np.where(active[:, None], env_hi, _INF)
        lo[lay.r_s] = 0.0

        # ---- Hessian (2× the weights: OSQP minimises ½ zᵀPz + qᵀz) ----
        w = np.ones(H)
        w[-1] = st.terminal_scale
        Q_xx = 2.0 * w * (st.q_lat * nx_**2 + st.q_lon * ny_**2)
        Q_xy = 2.0 * w * (st.q_lat - st.q_lon) * nx_ * ny_
        Q_yy = 2.0 * w * (st.q_lat * ny_**2 + st.q_lon * nx_**2)
        q_rest = 2.0 * np.array([st.q_psi, st.q_v, st.q_vy, st.q_r])
        R = np.array([st.r_a_x, st.r_delta])
        Pd = np.array([st.p_a_x, st.p_delta])
        n_diff = np.full((H, 1), 2.0)
        n_diff[-1] = 1.0  # u_{H−1} appears in one Δu only
        Pv = np.empty(lay.P_perm.size)
        Pv[lay.p_pos] = np.stack((Q_xx, Q_xy, Q_yy), axis=1).ravel()
        Pv[lay.p_diag] = (w[:, None] * q_rest).ravel()
        Pv[lay.p_u] = (2.0 * (R + n_diff * Pd)).ravel()
        Pv[lay.p_du] = np.broadcast_to(-2.0 * Pd, (H - 1, NU)).ravel()
        Pv[lay.p_s] = np.broadcast_to(2.0 * self._rho2_qp, (H, NS)).ravel()

        # ---- gradient at the nominal ----
        q = np.zeros(lay.n)
        e = Xb[1:] - x_ref[1:]
        q[lay.ix[1:, 0]] = Q_xx * e[:, 0] + Q_xy * e[:, 1]
        q[lay.ix[1:, 1]] = Q_xy * e[:, 0] + Q_yy * e[:, 1]
        q[lay.ix[1:, 2:]] = w[:, None] * q_rest * e[:, 2:]
        du = np.diff(np.vstack((u_prev, Ub)), axis=0)  # (H, 2) Δū_k
        g_u = 2.0 * R * (Ub - problem.u_ref) + 2.0 * Pd * du
        g_u[:-1] -= 2.0 * Pd * du[1:]
        q[lay.iu] = g_u
        q[lay.isl] = self._rho1_qp

        return _QP(Px=Pv[lay.P_perm], q=q, Ax=Ax[lay.A_perm], lo=lo, hi=hi, A_dyn=A_k)

    def _envelope_rows(
        self, problem: ControlProblem, x_ref: FloatArray, Xb: FloatArray, Ub: FloatArray
    ) -> tuple[FloatArray, FloatArray, npt.NDArray[np.bool_]]:
        """Sides g_j (H, M) of the inscribed M-gon: ``gx a_x + gy a_y ≤ 1``, and which steps.

        At step k (state x_k, input u_{k−1}) with limits (A, D, B, c) of E_t at v̄_x,k, the
        boundary is |ξ|^c + |ζ|^c = 1 in ξ = a_x/A (a_x ≥ 0) or a_x/D (a_x < 0), ζ = a_y/B,
        parametrised by φ as (sgn cos φ |cos φ|^{2/c}, sgn sin φ |sin φ|^{2/c}). The vertices
        are φ_j = φ̄ + 2πj/M with φ̄ the φ of the operating point (ā_x, v̄_x r̄) — or of the
        reference's (a_x,ref, v_ref r_ref) where that is nearer the limit — so one vertex lies
        on that ray. Side j joins vertices j and j+1 (counter-clockwise).

        Returns:
            gx, gy (H, M) [s²/m] and ``active`` (H,): steps with v̄_x ≥ env_v_thr whose
            nominal or reference reaches η_env ≥ env_screen_eta (the others' rows are off).
        """
        st, M, env = self.settings, self.settings.env_sides, problem.envelope
        vb = np.maximum(Xb[1:, 3], 0.0)
        lim = env.limits(vb)
        A, D, B, c = (
            np.asarray(a, dtype=np.float64) for a in (lim.a_x_acc, lim.a_x_dec, lim.a_y, lim.c)
        )
        # the vertex goes in the direction of whichever is nearer the limit: nominal or reference
        ax_bar, ay_bar = Ub[:, 0], vb * Xb[1:, 5]
        ax_ref, ay_ref = problem.u_ref[:, 0], x_ref[1:, 3] * x_ref[1:, 5]
        eta_bar = env.eta(ax_bar, ay_bar, vb)
        eta_ref = env.eta(ax_ref, ay_ref, vb)
        use_ref = eta_ref > eta_bar
        ax_bar = np.where(use_ref, ax_ref, ax_bar)
        ay_bar = np.where(use_ref, ay_ref, ay_bar)
        active = (vb >= st.env_v_thr) & (np.maximum(eta_bar, eta_ref) >= st.env_screen_eta)
        xi = ax_bar / np.where(ax_bar >= 0.0, A, D)
        zeta = ay_bar / B
        half_c = 0.5 * c
        phi_bar = np.arctan2(
            np.sign(zeta) * np.abs(zeta) ** half_c, np.sign(xi) * np.abs(xi) ** half_c
        )
        phi = phi_bar[:, None] + (_TWO_PI / M) * np.arange(M)[None, :]
        cs, sn = np.cos(phi), np.sin(phi)
        e = (2.0 / c)[:, None]
        vx_ = np.sign(cs) * np.abs(cs) ** e
        vy_ = np.sign(sn) * np.abs(sn) ** e
        vx_ = vx_ * np.where(vx_ >= 0.0, A[:, None], D[:, None])
        vy_ = vy_ * B[:, None]
        ex = np.roll(vx_, -1, axis=1) - vx_
        ey = np.roll(vy_, -1, axis=1) - vy_
        nxo, nyo = ey, -ex  # outward normal of a counter-clockwise polygon
        b = nxo * vx_ + nyo * vy_
        return nxo / b, nyo / b, active

    def _solve_qp(self, qp: _QP, x_ws: FloatArray, y_ws: FloatArray) -> SimpleNamespace:
        """Set up OSQP on the first call (fixed pattern), update values afterwards."""
        lay, st = self._lay, self.settings
        assert lay is not None
        if self._solver is None:
            solver = osqp.OSQP()
            P0 = lay.P0.copy()
            P0.data = qp.Px.copy()
            A0 = lay.A0.copy()
            A0.data = qp.Ax.copy()
            solver.setup(
                P0,
                qp.q,
                A0,
                qp.lo,
                qp.hi,
                verbose=False,
                eps_abs=st.eps_abs,
                eps_rel=st.eps_rel,
                max_iter=st.max_iter,
                rho=st.rho,
                adaptive_rho=st.adaptive_rho,
                adaptive_rho_interval=st.adaptive_rho_interval,
                polishing=st.polishing,
                scaling=st.scaling,
                warm_starting=st.warm_starting,
                check_dualgap=st.check_dualgap,
                **({"time_limit": st.time_limit_s} if st.time_limit_s > 0.0 else {}),
            )
            self._solver = solver
            self.setup_count += 1
        else:
            self._solver.update(q=qp.q, l=qp.lo, u=qp.hi, Px=qp.Px, Ax=qp.Ax)
        if st.warm_starting:
            self._solver.warm_start(x=x_ws, y=y_ws)
        return self._solver.solve(raise_error=False)

    def _clamp(self, U: FloatArray, u_prev: FloatArray, dt: float) -> FloatArray:
        """Hard clamp to the boxes and the steering rate, in time order (S6.5)."""
        st = self.settings
        out = np.empty_like(U)
        out[:, 0] = np.clip(U[:, 0], st.a_min, st.a_max)
        dd = st.delta_rate_max * dt
        before = float(u_prev[1])
        for k in range(U.shape[0]):
            lo = max(-st.delta_max, before - dd)
            hi = min(st.delta_max, before + dd)
            before = min(max(float(U[k, 1]), lo), hi)
            out[k, 1] = before
        return out

    def _cost(
        self,
        problem: ControlProblem,
        X: FloatArray,
        U: FloatArray,
        x_ref: FloatArray,
        u_prev: FloatArray,
        S: FloatArray,
    ) -> float:
        """J of the module docstring for the returned (rollout) trajectory."""
        st, H = self.settings, problem.H
        nrm = np.array(problem.road[1:, 0:2], dtype=np.float64)
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
        e = X[1:] - x_ref[1:]
        lat = np.einsum("ki,ki->k", nrm, e[:, 0:2])
        lon = nrm[:, 1] * e[:, 0] - nrm[:, 0] * e[:, 1]
        w = np.ones(H)
        w[-1] = st.terminal_scale
        stage = (
            st.q_lat * lat**2
            + st.q_lon * lon**2
            + st.q_psi * e[:, 2] ** 2
            + st.q_v * e[:, 3] ** 2
            + st.q_vy * e[:, 4] ** 2
            + st.q_r * e[:, 5] ** 2
        )
        du = np.diff(np.vstack((u_prev, U)), axis=0)
        R = np.array([st.r_a_x, st.r_delta])
        Pd = np.array([st.p_a_x, st.p_delta])
        l1 = np.array([st.rho_road_l1, st.rho_v_l1, st.rho_env_l1])
        l2 = np.array([st.rho_road_l2, st.rho_v_l2, st.rho_env_l2])
        J = (
            float(np.dot(w, stage))
            + float(np.sum(R * (U - problem.u_ref) ** 2))
            + float(np.sum(Pd * du**2))
            + float(np.sum(l1 * S + l2 * S**2))
        )
        return J
