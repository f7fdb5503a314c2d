"""Error-state EKF with a history of motion states (S2.1–S2.4).

State ``x = (R, p, v, b_g, b_a, g)`` (eq. supp_state_def), propagated by the IMU with
eq. supp_disc_model; error state ``δx = [δθ, δp, δv, δb_g, δb_a, δg]`` (18,).

**Delayed measurements (S2.3).** The filter keeps a short history 𝒳_k of nodes, newest
first, bounded by ``T_hist`` and ``N_max`` (eq. supp_hist_def). Each node holds the
state, its covariance factor and the IMU sample that propagates it to the next node. A
measurement stamped ``t_j`` is associated with the closest node ``i*`` (eq.
supp_assoc_idx) if ``|t_i* − t_j| < τ_max``, else discarded and counted. Measurements
that arrive between two IMU samples form an ensemble: grouped by node, each group is
updated jointly at its node, oldest first, and the history is re-propagated from the
oldest updated node to the present with the stored IMU samples. The result is the same
as if every measurement had been processed in time order (tested), at the cost of
re-propagating ``i*`` steps.

**Square-root covariance.** Each node's covariance is a factor ``P = Sᵀ S``
(eq. supp_factorized_cov, :mod:`racing.estimation.factor`): propagation stacks
``[S Fᵀ; Q^½]`` and keeps the triangular factor of its QR decomposition; the update
QR-factorises the pre-whitened Jacobian stacked with ``S``.

**Robust update (S2.4).** Each measurement's Mahalanobis norm (its residual against
the nominal covariance of that residual, ``H P Hᵀ + R_j``) gives the Huber weight of
eq. supp_huber_weight; the ensemble is then updated once with ``R_j / w_j``
(one reweighting step). The paper writes ``w R_j``; with ``w ≤ 1`` that would *shrink*
an outlier's covariance, so we use the iteratively-reweighted-least-squares form the
Huber cost of eq. supp_huber_cost implies (docs/localization.md). A norm above
``gate`` rejects the measurement outright, unless its channel has been rejected for
``gate_release_s`` in a row (then the filter, not the sensor, is the suspect).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from racing.estimation import kernels
from racing.estimation.factor import Covariance, FullCovariance, SqrtCovariance
from racing.estimation.measurements import N_ERR, Ensemble, Measurement, NavState

__all__ = [
    "ChannelReport",
    "Eskf",
    "EskfSettings",
    "Node",
    "huber_weight",
    "process_noise_factor",
    "propagate",
]

FloatArray = NDArray[np.float64]
G = 9.81  # [m/s²]


@dataclass(frozen=True)
class EskfSettings:
    """Noise, history and robustness settings of the filter (S2.1–S2.4)."""

    sigma_gyro: float = 0.003  # [rad/s] gyro white noise w_g per IMU sample
    sigma_acc: float = 0.25  # [m/s²] accelerometer noise w_a per sample, incl. model error
    sigma_bg_rw: float = 5e-5  # [rad/s/√s] gyro bias random walk
    sigma_ba_rw: float = 0.005  # [m/s²/√s] accelerometer bias random walk
    sigma_g_rw: float = 1e-4  # [m/s²/√s] gravity vector random walk (≈ constant)
    T_hist: float = 0.4  # [s] history span t_{k,1} − t_{k,N}
    N_max: int = 100  # [-] history capacity (≥ T_hist × IMU rate)
    tau_max: float = 0.003  # [s] largest node–measurement time offset accepted
    budget: int = 8  # [-] node propagations + updates per IMU sample; the rest waits
    catch_up_samples: int = 4  # [-] ... unless a delayed update would take longer to reach now
    huber_delta: float = 3.0  # [-] Huber threshold δ on the Mahalanobis norm
    gate: float = 30.0  # [-] Mahalanobis norm above which a measurement is rejected
    gate_release_s: float = 1.0  # [s] a channel rejected this long is accepted again
    form: Literal["sqrt", "full"] = "sqrt"  # covariance representation
    init_sigma_theta: tuple[float, float, float] = (0.01, 0.01, 0.02)  # [rad] roll, pitch, yaw
    init_sigma_p: float = 0.5  # [m]
    init_sigma_v: float = 0.5  # [m/s]
    init_sigma_bg: float = 0.002  # [rad/s]
    init_sigma_ba: float = 0.1  # [m/s²]
    init_sigma_g: float = 0.01  # [m/s²]

    def __post_init__(self) -> None:
        positive = {k: v for k, v in vars(self).items() if isinstance(v, float) and v <= 0.0}
        if positive:
            raise ValueError(f"EskfSettings: must be positive: {positive}")
        if self.N_max < 2:
            raise ValueError(f"EskfSettings: N_max must be ≥ 2, got {self.N_max}")
        if self.budget < 2 or self.catch_up_samples < 1:
            raise ValueError(
                f"EskfSettings: budget must be ≥ 2 and catch_up_samples ≥ 1, got "
                f"{self.budget}, {self.catch_up_samples}"
            )
        if self.form not in ("sqrt", "full"):
            raise ValueError(f"EskfSettings: form must be 'sqrt' or 'full', got {self.form!r}")
        if self.gate <= self.huber_delta:
            raise ValueError("EskfSettings: gate must exceed huber_delta")

    def initial_std(self) -> FloatArray:
        """(18,) one-sigma of the initial error state."""
        return np.concatenate(
            (
                self.init_sigma_theta,
                [self.init_sigma_p] * 3,
                [self.init_sigma_v] * 3,
                [self.init_sigma_bg] * 3,
                [self.init_sigma_ba] * 3,
                [self.init_sigma_g] * 3,
            )
        )


def huber_weight(norm: float, delta: float) -> float:
    """Eq. supp_huber_weight: 1 inside δ, δ/‖r‖ beyond."""
    return 1.0 if norm <= delta else delta / norm


_I3 = np.eye(3)


def propagate(
    x: NavState,
    omega_m: FloatArray,
    a_m: FloatArray,
    dt: float,
    st: EskfSettings,
    *,
    F: FloatArray | None = None,
) -> tuple[NavState, FloatArray, FloatArray]:
    """One IMU step of eq. supp_disc_model and its error-state linearisation.

    Args:
        x: state at t_k.
        omega_m: (3,) gyro sample at t_k [rad/s].
        a_m: (3,) accelerometer sample (specific force) at t_k [m/s²].
        dt: t_{k+1} − t_k [s].
        F: optional (18, 18) float64 buffer for the transition, overwritten.

    Returns:
        The state at t_{k+1}, the error transition F (18, 18) and a square-root
        factor Gq (15, 18) of the process noise (``Q = Gqᵀ Gq``)::

            δθ' = Exp(−ω̂ dt) δθ − J_r dt δb_g            + J_r dt w_g
            δv' = δv − R̂ â^ dt δθ − R̂ dt δb_a + dt δg     + R̂ dt w_a
            δp' = δp + dt δv + ½dt² (−R̂ â^ δθ − R̂ δb_a + δg) + ½dt² R̂ w_a

        with ``ω̂ = ω_m − b_g``, ``â = a_m − b_a`` (:func:`kernels.propagate`).
    """
    if F is None:
        F = np.empty((N_ERR, N_ERR))
    om, am = np.asarray(omega_m, np.float64), np.asarray(a_m, np.float64)
    nxt = NavState.from_buf(kernels.propagate(x.buf, om, am, float(dt), F))
    return nxt, F, process_noise_factor(dt, st)


@lru_cache(maxsize=64)
def _noise_factor(dt: float, st: EskfSettings) -> FloatArray:
    Gq = np.zeros((15, N_ERR))
    Gq[0:3, 0:3] = (st.sigma_gyro * dt) * _I3
    Gq[3:6, 3:6] = (st.sigma_acc * 0.5 * dt * dt) * _I3
    Gq[3:6, 6:9] = (st.sigma_acc * dt) * _I3
    sq = math.sqrt(dt)
    Gq[6:9, 9:12] = (st.sigma_bg_rw * sq) * _I3
    Gq[9:12, 12:15] = (st.sigma_ba_rw * sq) * _I3
    Gq[12:15, 15:18] = (st.sigma_g_rw * sq) * _I3
    Gq.setflags(write=False)
    return Gq


def process_noise_factor(dt: float, st: EskfSettings) -> FloatArray:
    """Gq (15, 18) with ``Q = Gqᵀ Gq``: rows w_g, w_a, then the b_g, b_a, g walks.

    The white noises are isotropic, so ``R̂ w_a`` and ``J_r w_g`` have the covariances of
    ``w_a`` and (to O(|ω dt|)) ``w_g``: Q does not depend on the state and is cached
    per ``dt``.
    """
    return _noise_factor(round(dt, 9), st)


@dataclass
class Node:
    """One history node: state, covariance, the IMU sample taken at ``t``, and the
    ensembles already fused at this node (replayed when the history is re-propagated)."""

    t: float  # [s]
    x: NavState
    cov: Covariance
    omega_m: FloatArray  # (3,) [rad/s]
    a_m: FloatArray  # (3,) [m/s²]
    applied: list[Ensemble] = field(default_factory=list)
    queued: list[Ensemble] = field(default_factory=list)  # not yet fused


@dataclass
class ChannelReport:
    """What one measurement did (S2.4, S9.3): its innovation and weight."""

    name: str
    group: str
    t_meas: float  # [s]
    innovation: FloatArray  # (m,) z − h(x̂⁻), channel units
    nis: float  # [-] normalised innovation squared
    huber_weight: float  # [-] eq. supp_huber_weight
    accepted: bool  # False: too late, too far from a node, or gated
    reason: str = ""  # why it was not accepted


@dataclass
class _Counters:
    updates: int = 0
    discarded_late: int = 0
    gated: int = 0
    repropagated_steps: int = 0
    gated_since: dict[str, float] = field(default_factory=dict)


class Eskf:
    """The estimator of S2.1–S2.4. Feed IMU samples and measurements; read the state.

    Example::

        f = Eskf(EskfSettings())
        f.initialize(t0, R0, p0, v0)
        f.on_imu(t, gyro, acc)          # propagate; processes what was added since
        f.add(measurement)              # delayed or not
        f.x, f.P, f.t                   # newest state, (18, 18) covariance, time
    """

    def __init__(self, settings: EskfSettings | None = None) -> None:
        self.settings = settings or EskfSettings()
        self.history: deque[Node] = deque()
        self.pending: list[Measurement] = []
        self.counters = _Counters()
        self._F = np.empty((N_ERR, N_ERR))  # transition buffer of _step
        self._Gq, self._Gq_dt = process_noise_factor(0.005, self.settings).copy(), 0.005
        self._next: int | None = None  # re-propagation cursor: next node to bring up to date
        self._reprop = False  # whether that node must first be re-propagated
        self._reports: list[ChannelReport] = []

    # ---- state ---------------------------------------------------------------------------
    @property
    def initialized(self) -> bool:
        return bool(self.history)

    @property
    def newest(self) -> Node:
        if not self.history:
            raise RuntimeError("the filter is not initialised")
        return self.history[0]

    @property
    def t(self) -> float:
        return self.newest.t

    @property
    def x(self) -> NavState:
        return self.newest.x

    @property
    def P(self) -> FloatArray:
        return self.newest.cov.P

    def _new_cov(self, std: FloatArray) -> Covariance:
        if self.settings.form == "sqrt":
            return SqrtCovariance.from_std(std)
        return FullCovariance.from_std(std)

    def initialize(
        self,
        t: float,
        R: FloatArray,
        p: FloatArray,
        v: FloatArray,
        *,
        omega_m: FloatArray | None = None,
        a_m: FloatArray | None = None,
        std: FloatArray | None = None,
        b_g: FloatArray | None = None,
        b_a: FloatArray | None = None,
        g: FloatArray | None = None,
    ) -> None:
        """Start (or restart) at ``t`` with the given state and one-sigma ``std`` (18,)."""
        x = NavState(
            R=np.array(R, dtype=np.float64),
            p=np.array(p, dtype=np.float64),
            v=np.array(v, dtype=np.float64),
            b_g=np.zeros(3) if b_g is None else np.array(b_g, dtype=np.float64),
            b_a=np.zeros(3) if b_a is None else np.array(b_a, dtype=np.float64),
            g=np.array([0.0, 0.0, -G]) if g is None else np.array(g, dtype=np.float64),
        )
        s = self.settings.initial_std() if std is None else np.asarray(std, dtype=np.float64)
        self.history.clear()
        self.pending.clear()
        self._next, self._reprop = None, False
        self.history.appendleft(
            Node(
                t=t,
                x=x,
                cov=self._new_cov(s),
                omega_m=np.zeros(3) if omega_m is None else np.array(omega_m, dtype=np.float64),
                a_m=np.array([0.0, 0.0, G]) if a_m is None else np.array(a_m, dtype=np.float64),
            )
        )

    # ---- propagation ---------------------------------------------------------------------
    def _step(self, node: Node, t: float) -> tuple[NavState, Covariance]:
        dt = t - node.t
        if dt != self._Gq_dt:  # Q depends on dt only (process_noise_factor)
            self._Gq, self._Gq_dt = process_noise_factor(dt, self.settings).copy(), dt
        cov = node.cov
        if type(cov) is SqrtCovariance:  # state, F and factor in one compiled call
            buf, S = kernels.sqrt_step(
                node.x.buf, node.omega_m, node.a_m, dt, cov.S, self._Gq, self._F
            )
            return NavState.from_buf(buf), SqrtCovariance(S)
        buf = kernels.propagate(node.x.buf, node.omega_m, node.a_m, dt, self._F)
        return NavState.from_buf(buf), cov.propagated(self._F, self._Gq)

    def on_imu(self, t: float, omega_m: FloatArray, a_m: FloatArray) -> list[ChannelReport]:
        """Associate what arrived since the last IMU sample (one ensemble, S2.3), propagate
        to the IMU sample at ``t`` (eq. supp_disc_model), append a node, and advance the
        re-propagation by at most ``budget`` node operations. Returns the reports of the
        measurements fused."""
        self._associate_pending()
        last = self.newest
        if t <= last.t:
            raise ValueError(f"IMU sample at {t:.6f} s is not after the newest node {last.t:.6f}")
        x, cov = self._step(last, t)
        node = Node(
            t=t,
            x=x,
            cov=cov,
            omega_m=np.array(omega_m, dtype=np.float64),
            a_m=np.array(a_m, dtype=np.float64),
        )
        self.history.appendleft(node)
        if self._next is not None:
            self._next += 1  # indices count from the newest node
        st = self.settings
        while len(self.history) > st.N_max or t - self.history[-1].t > st.T_hist:
            self.history.pop()
        if self._next is not None and self._next >= len(self.history):
            self._next, self._reprop = len(self.history) - 1, False
        self._associate_pending()  # measurements stamped at the new node that came first
        budget = st.budget
        if self._next is not None:  # about 1.5 units per node (propagation + replays)
            budget = max(budget, math.ceil(1.5 * (self._next + 1) / st.catch_up_samples))
        return self._catch_up(budget)

    # ---- measurements --------------------------------------------------------------------
    def add(self, meas: Measurement) -> None:
        """Queue a measurement for the next ensemble (fused at the next IMU sample, or by
        :meth:`flush`)."""
        self.pending.append(meas)

    def flush(self) -> list[ChannelReport]:
        """Fuse everything pending now, without a work budget, and bring the whole history
        up to date."""
        self._associate_pending()
        return self._catch_up(None)

    @property
    def up_to_date(self) -> bool:
        """False while a delayed update is still being re-propagated towards the present."""
        return self._next is None

    def _associate(self, t_meas: float) -> int | None:
        """Index of the closest node (eq. supp_assoc_idx), or None beyond τ_max."""
        h = self.history
        # nodes are newest first and about one IMU period apart: scan from the front
        best, best_dt = 0, abs(h[0].t - t_meas)
        for i in range(1, len(h)):
            d = abs(h[i].t - t_meas)
            if d > best_dt:
                break
            best, best_dt = i, d
        return best if best_dt < self.settings.tau_max else None

    def _associate_pending(self) -> None:
        """Attach each pending measurement to its node; nodes get one ensemble each time."""
        if not self.pending or not self.history:
            return
        newest_t = self.history[0].t
        keep: list[Measurement] = []
        groups: dict[int, list[Measurement]] = {}
        for meas in self.pending:
            if meas.t_meas > newest_t + self.settings.tau_max:
                keep.append(meas)  # newer than the newest IMU sample: wait for it
                continue
            i = self._associate(meas.t_meas)
            if i is None:
                self.counters.discarded_late += 1
                self._reports.append(
                    ChannelReport(
                        meas.name,
                        meas.group,
                        meas.t_meas,
                        np.zeros_like(meas.z),
                        0.0,
                        0.0,
                        accepted=False,
                        reason="outside the history",
                    )
                )
                continue
            groups.setdefault(i, []).append(meas)
        self.pending = keep
        for i, ensemble in groups.items():
            self.history[i].queued.append(Ensemble(ensemble))
            if self._next is None or i > self._next:  # older than the cursor: start there
                self._next, self._reprop = i, False

    def _catch_up(self, budget: int | None) -> list[ChannelReport]:
        """Walk the cursor from the oldest node with news towards the present: re-propagate
        each node from the one before it (when that one changed), replay the ensembles
        fused there, fuse the queued ones. One propagation or update = one unit of work."""
        work = 0
        while self._next is not None and (budget is None or work < budget):
            i = self._next
            node = self.history[i]
            if self._reprop:
                node.x, node.cov = self._step(self.history[i + 1], node.t)
                self.counters.repropagated_steps += 1
                work += 1
                for ensemble in node.applied:
                    self._update(node, ensemble, replay=True)
                    work += 1
            for ensemble in node.queued:
                self._reports.extend(self._update(node, ensemble))
                node.applied.append(ensemble)
                work += 1
            node.queued = []
            self._next, self._reprop = (i - 1, True) if i > 0 else (None, False)
        reports, self._reports = self._reports, []
        return reports

    def _update(
        self, node: Node, ensemble: Ensemble, *, replay: bool = False
    ) -> list[ChannelReport]:
        """Joint robust update of the measurements associated with one node (S2.3–S2.4).
        ``replay``: the ensemble was fused here before; do not count or report it again."""
        st = self.settings
        r, Hw, rw = ensemble.residuals(node.x)  # (M,), (M, 18) and (M,), whitened by R^½
        # normalised innovation of each measurement against its nominal cov. H P Hᵀ + R_j
        nis_j = node.cov.block_nis(Hw, rw, ensemble.start)
        start = ensemble.start.tolist()
        scale: list[float] = []  # per measurement: √w if accepted, else 0 (R_j / w)
        reports = []
        gated_since = self.counters.gated_since
        for b, meas in enumerate(ensemble.measurements):
            nis = float(nis_j[b])
            if not math.isfinite(nis):
                raise np.linalg.LinAlgError("innovation covariance not positive definite")
            norm = math.sqrt(nis)
            w = huber_weight(norm, st.huber_delta)
            accepted, reason = True, ""
            if norm > st.gate:
                since = gated_since.get(meas.name, meas.t_meas)
                if meas.t_meas - since < st.gate_release_s:
                    accepted, reason = False, f"gated: norm {norm:.1f} > {st.gate:g}"
                if not replay:
                    gated_since.setdefault(meas.name, meas.t_meas)
                    self.counters.gated += not accepted
            elif not replay:
                gated_since.pop(meas.name, None)
            scale.append(math.sqrt(w) if accepted else 0.0)
            if not replay:
                r_j = r[start[b] : start[b + 1]]
                reports.append(
                    ChannelReport(meas.name, meas.group, meas.t_meas, r_j, nis, w, accepted, reason)
                )
        if any(c != 1.0 for c in scale):  # whiten by √w / σ, drop the rejected rows
            rows = np.repeat(np.asarray(scale), np.diff(ensemble.start))
            keep = rows > 0.0
            if not keep.any():
                return reports
            Hw, rw = Hw[keep] * rows[keep, None], rw[keep] * rows[keep]
        dx, _ = node.cov.update(Hw, rw)
        node.x.inject(dx)
        self.counters.updates += not replay
        return reports
