"""The controller's cycle (S6; DESIGN §1): pick the reference, obey the safety mode, solve,
and say what happened — independent of the bus that feeds it.

Inputs arrive as messages (``state``, ``trajectory``, ``envelope``, ``safety mode``); each
:meth:`ControlLoop.step` returns the command u = [a_x, δ] and the cycle's diagnostics.

- Normal: track the selected trajectory τ* (or, without a planner, the racing line) with
  the tracking controller chosen by name, under E_t.
- Degradation (S9.4): the speed limit drops to ``degraded_v_max`` and the envelope
  contracts by ``degraded_envelope``.
- Emergency stop: brake at the envelope's limit holding heading (:mod:`.emergency`),
  whatever the plan says.
- Stale inputs: a state older than ``state_timeout_s`` or a trajectory older than
  ``trajectory_timeout_s`` → brake along the last known path, and flag it; without a
  state, on the last one carried forward under the commands sent (dead reckoning, for
  ``dead_reckon_s``). In
  Degradation the last trajectory is followed (at the degraded speed limit) until all
  but ``trajectory_timeout_s`` of it has passed, then the car brakes along it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from racing.track import Track
from racing.vehicle.envelope import Envelope
from racing.vehicle.single_track import SingleTrackParams, step
from schemas import ControlCommand, ControlDiagnostics, ControlStatus, Mode, Trajectory

from .base import ControlSolution, TrackingController
from .emergency import EmergencySettings, EmergencyStop
from .reference import Path, Projection, ReferenceSettings, build_problem
from .registry import CONTROLLER_NAMES, check_controller, make_controller

__all__ = ["ControlLoop", "ControlLoopSettings", "EgoSample"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class ControlLoopSettings:
    controller: str = field(
        default="cilqr", metadata={"choices": CONTROLLER_NAMES}
    )  # tracking controller by name
    horizon: int = 25  # [-] steps H
    dt: float = 0.05  # [s] step of the horizon (H·dt = 1.25 s)
    state_timeout_s: float = 0.05  # [s] older ego states are stale
    trajectory_timeout_s: float = 0.5  # [s] older trajectories are stale
    v_max: float = 75.0  # [m/s] speed limit in Normal mode
    degraded_v_max: float = 30.0  # [m/s] speed limit in Degradation
    degraded_envelope: float = 0.7  # [-] envelope contraction in Degradation
    stale_decel: float = 8.0  # [m/s²] braking when the state itself is stale
    dead_reckon_s: float = 4.0  # [s] without a state, brake along the path on a state
    # predicted from the last one under the commands sent (after that: hold the steering)
    latency_s: float = 0.04  # [s] actuation delay + lag the state is predicted over (0: off)
    r_des_K: float = 0.0008  # [s²/m²] yaw-rate gain coefficient K of eq. supp_desired_yaw_rate
    e_y_th: float = 0.5  # [m] e_y^th of eq. supp_controller_limit_utilization
    e_v_th: float = 2.0  # [m/s] e_v^th
    r_th: float = 0.15  # [rad/s] r^th of eq. supp_stability_limit_utilization

    def __post_init__(self) -> None:
        check_controller(self.controller)
        if self.horizon < 2 or not self.dt > 0:
            raise ValueError("horizon must be >= 2 and dt > 0")


@dataclass(frozen=True)
class EgoSample:
    """The ego state the controller uses (estimate or ground truth), body frame."""

    t: float  # [s] stamp
    x: float
    y: float
    psi: float
    vx: float
    vy: float
    r: float
    a_x: float
    a_y: float

    @property
    def vector(self) -> FloatArray:
        return np.array([self.x, self.y, self.psi, self.vx, self.vy, self.r])


class ControlLoop:
    """One controller instance: feed it messages, call :meth:`step` at the control rate."""

    def __init__(
        self,
        track: Track,
        E0: Envelope,
        *,
        settings: ControlLoopSettings | None = None,
        params: SingleTrackParams | None = None,
        racing_line: FloatArray | None = None,
        emergency: EmergencySettings | None = None,
        reference: ReferenceSettings | None = None,
    ) -> None:
        self.settings = st = settings or ControlLoopSettings()
        self.track = track
        self.params = params or SingleTrackParams.from_vehicle()
        self.wheelbase = self.params.l_f + self.params.l_r
        self.controller: TrackingController = make_controller(st.controller, self.params)
        self.envelope = E0
        self.reference_settings = reference or ReferenceSettings()
        self.estop = EmergencyStop(emergency)
        self.raceline = (
            Path.from_points(racing_line, track_length=track.L, closed=True)
            if racing_line is not None
            else None
        )
        self.trajectory: Path | None = None
        self.trajectory_t = -math.inf
        self.trajectory_msg: Trajectory | None = None
        self.ego: EgoSample | None = None
        self.mode = Mode.normal
        self.u_prev = np.zeros(2)
        self._hint: int | None = None
        self._path_id = 0
        self.last_solution: ControlSolution | None = None
        self._dr: tuple[EgoSample, float, FloatArray] | None = None  # dead reckoning

    # ---- inputs -------------------------------------------------------------------------------
    def on_state(self, ego: EgoSample) -> None:
        self.ego = ego

    def on_trajectory(self, msg: Trajectory, t_now: float) -> None:
        try:
            self.trajectory = Path.from_points(msg.points, track_length=self.track.L)
        except ValueError:
            return
        self.trajectory_t = msg.header.stamp if msg.header.stamp > 0 else t_now
        self.trajectory_msg = msg
        self._hint = None

    def on_envelope(self, envelope: Envelope) -> None:
        self.envelope = envelope

    def on_mode(self, mode: Mode) -> None:
        if mode != Mode.emergency_stop:
            self.estop.reset()
            if self.mode == Mode.emergency_stop:  # the braking left the warm start behind
                self.controller.reset()
        self.mode = mode

    def reset(self) -> None:
        """Forget warm starts and path projections (an episode reset, a teleport)."""
        self.controller.reset()
        self.estop.reset()
        self._hint = None
        self.u_prev = np.zeros(2)

    # ---- the cycle ----------------------------------------------------------------------------
    def _path(self, t: float) -> tuple[Path | None, bool]:
        """The path to follow and whether it is fresh."""
        st = self.settings
        if self.trajectory is not None:
            age = t - self.trajectory_t
            fresh = age <= st.trajectory_timeout_s
            if not fresh and self.mode == Mode.degradation and self.trajectory_msg is not None:
                # Degradation (the planner may be gone): keep to the last plan, slowly, until
                # it runs out; then the stale branch brakes
                fresh = age <= float(self.trajectory_msg.points[-1, 0]) - st.trajectory_timeout_s
            if fresh or self.raceline is None:
                return self.trajectory, fresh
        return self.raceline, self.raceline is not None

    def step(self, t: float) -> tuple[ControlCommand, ControlDiagnostics]:
        """The command for time ``t`` [s] and the diagnostics of this cycle."""
        st = self.settings
        t0 = time.perf_counter()
        ego = self.ego
        stale: list[str] = []
        if ego is None or t - ego.t > st.state_timeout_s:
            stale.append("state")
        path, fresh = self._path(t)
        if path is None or not fresh:
            stale.append("trajectory")
        envelope = self.envelope
        v_max = st.v_max
        if self.mode == Mode.degradation:
            envelope = envelope.scaled(mode_scale=st.degraded_envelope)
            v_max = st.degraded_v_max
        proj: Projection | None = None
        sol: ControlSolution | None = None
        dead_reckoned = False
        if ego is not None and "state" in stale and t - ego.t <= st.dead_reckon_s:
            ego, dead_reckoned = self._dead_reckon(ego, t), True
        if ego is None or ("state" in stale and not dead_reckoned):
            a_x, delta = -st.stale_decel, float(self.u_prev[1])
            status, name = ControlStatus.stale_inputs, "stale"
        else:
            if path is not None:
                proj = path.project(
                    ego.x, ego.y, ego.psi, self._hint, self.reference_settings.window
                )
                self._hint = proj.index
            if self.mode == Mode.emergency_stop or "trajectory" in stale or dead_reckoned:
                kw = {}
                if proj is not None:
                    ref = path.sample(proj.sigma) if path is not None else None
                    if ref is not None:
                        kw = {
                            "psi_path": float(ref["psi"]),
                            "kappa_path": proj.kappa,
                            "e_y": proj.e_y,
                        }
                a_x, delta = self.estop.command(
                    psi=ego.psi, vx=ego.vx, r=ego.r, a_y=ego.a_y, envelope=envelope, **kw
                )
                status = (
                    ControlStatus.emergency_stop
                    if self.mode == Mode.emergency_stop
                    else ControlStatus.stale_inputs
                )
                name = "emergency"
            else:
                assert path is not None and proj is not None
                problem, _ = build_problem(
                    path,
                    self.track,
                    self._predicted(ego),
                    self.u_prev,
                    envelope,
                    H=st.horizon,
                    dt=st.dt,
                    wheelbase=self.wheelbase,
                    v_max=v_max,
                    hint=proj.index,
                    settings=self.reference_settings,
                )
                sol = self.controller.solve(problem)
                self.last_solution = sol
                a_x, delta = float(sol.u[0, 0]), float(sol.u[0, 1])
                status = (
                    ControlStatus.degraded
                    if self.mode == Mode.degradation
                    else ControlStatus.tracking
                )
                name = self.controller.name
        self.u_prev = np.array([a_x, delta])
        cmd = ControlCommand(
            a_x=a_x, delta=delta, status=status, state_stamp=self.ego.t if self.ego else 0.0
        )
        diag = self._diagnostics(ego, proj, sol, name, status, stale, envelope, t0, delta)
        return cmd, diag

    def _dead_reckon(self, ego: EgoSample, t: float) -> EgoSample:
        """The last state carried to ``t`` under the commands sent since (the single-track
        model, open loop): enough to brake along the path for a few seconds without one."""
        if self._dr is None or self._dr[0] is not ego:
            self._dr = (ego, ego.t, ego.vector)
        src, t_dr, x = self._dr
        dt = t - t_dr
        if dt > 0.0 and x[3] > 2.0:
            x = step(x, self.u_prev, self.params, dt, substeps=max(1, math.ceil(dt / 0.01)))
        self._dr = (src, t, x)
        px, py, psi, vx, vy, r = (float(v) for v in x)
        return EgoSample(t, px, py, psi, vx, vy, r, ego.a_x, ego.a_y)

    def _predicted(self, ego: EgoSample) -> FloatArray:
        """The state ``latency_s`` ahead under the last command (delay compensation): the
        command solved now acts on the car only after the actuators' delay and lag."""
        x = ego.vector
        lat = self.settings.latency_s
        if lat <= 0.0 or ego.vx < 5.0:
            return x
        return step(x, self.u_prev, self.params, lat, substeps=max(1, math.ceil(lat / 0.01)))

    def _diagnostics(
        self,
        ego: EgoSample | None,
        proj: Projection | None,
        sol: ControlSolution | None,
        name: str,
        status: ControlStatus,
        stale: list[str],
        envelope: Envelope,
        t0: float,
        delta: float,
    ) -> ControlDiagnostics:
        st, p = self.settings, self.params
        e_y = e_v = r_err = eta_env = eta_stab = eta_ctrl = eta_tire = 0.0
        if ego is not None:
            eta_env = float(envelope.eta(ego.a_x, ego.a_y, max(ego.vx, 0.0)))
            # eq. supp_desired_yaw_rate with the commanded steering as δ_fb
            r_des = ego.vx / self.wheelbase * math.tan(delta) / (1.0 + st.r_des_K * ego.vx**2)
            r_err = ego.r - r_des
            eta_stab = min(abs(r_err) / st.r_th, 2.0)
            if ego.vx > 1.0:
                a_f = delta - math.atan2(ego.vy + p.l_f * ego.r, ego.vx)
                a_r = -math.atan2(ego.vy - p.l_r * ego.r, ego.vx)
                eta_tire = min(0.5 * (abs(a_f) + abs(a_r)) / 0.12, 2.0)
            if proj is not None:
                e_y, e_v = proj.e_y, ego.vx - proj.v_ref
                eta_ctrl = min(max(abs(e_y) / st.e_y_th, abs(e_v) / st.e_v_th), 2.0)
        return ControlDiagnostics(
            controller=name,
            solve_ms=sol.solve_ms if sol else (time.perf_counter() - t0) * 1e3,
            iterations=sol.iterations if sol else 0,
            cost=float(sol.cost) if sol else 0.0,
            converged=bool(sol.converged) if sol else False,
            e_y=e_y,
            e_v=e_v,
            yaw_rate_err=r_err,
            eta_env=eta_env,
            eta_tire=eta_tire,
            eta_control=eta_ctrl,
            eta_stability=eta_stab,
            eta_lim=max(eta_tire, eta_ctrl, eta_stab),
            status=status,
            stale=stale,
        )
