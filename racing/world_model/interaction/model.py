"""The interaction model (S4.2) in torch (:class:`InteractionModel`, for training) and in
numpy float64 (:class:`InteractionKernel`, for the planner), the constant-velocity baseline
and the local track context; the math both run is :mod:`racing.world_model.interaction.equations`.

The weights hold no circuit: the track context (:class:`TrackContext`) of the circuit in
use is an input, built from its :class:`~racing.track.Track` when the model is deployed
(``InteractionModel.kernel(context)``), so one trained model predicts on any circuit.

Agent states are ``[s, l, v_s, v_l]`` [m, m, m/s, m/s] in track (Frenet) coordinates.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
import torch
from torch import Tensor, nn

from racing.world_model.interaction.equations import (
    _N_ENC_O,
    _NP,
    _TORCH,
    _check_inputs,
    _check_length,
    _constant_velocity,
    _context_table,
    _rollout,
)
from racing.world_model.interaction.settings import InteractionSettings

if TYPE_CHECKING:
    from racing.track import Track

__all__ = [
    "InteractionKernel",
    "InteractionModel",
    "TrackContext",
    "constant_velocity",
    "track_context",
]

FloatArray = npt.NDArray[np.float64]


def constant_velocity(
    opponents: npt.ArrayLike, H: int, dt: float, track_length: float | None = None
) -> FloatArray:
    """The constant-velocity baseline in track coordinates: ``s += v_s dt``, ``l += v_l dt``.

    Args:
        opponents: (B, J, 4) ``[s, l, v_s, v_l]`` at t [m, m, m/s, m/s].
        H: number of steps; dt: step [s]; track_length: L [m], to wrap ``s`` to [0, L)
            (``None``: ``s`` keeps counting).
    Returns (B, J, H+1, 4), index 0 the input state.
    """
    o = np.asarray(opponents, dtype=np.float64)
    if o.ndim != 3 or o.shape[-1] != 4:
        raise ValueError(f"opponents must be (B, J, 4), got {o.shape}")
    if H < 0:
        raise ValueError(f"H must be ≥ 0, got {H}")
    return _constant_velocity(_NP, o, H, dt, 0.0 if track_length is None else float(track_length))


@dataclass(frozen=True, eq=False)
class TrackContext:
    """The local track context of one circuit (S4.2's w_t), on its centerline grid
    ``s_i = i L / G``: ``table`` (G, 4) ``[v_p, κ, w_left, w_right]`` [m/s, 1/m, m, m]."""

    name: str
    length: float  # [m] L
    table: FloatArray  # (G, 4)

    def __post_init__(self) -> None:
        t = self.table
        if t.ndim != 2 or t.shape[1] != 4 or t.shape[0] < 3:
            raise ValueError(f"TrackContext.table must be (G ≥ 3, 4), got {t.shape}")
        if not (self.length > 0.0 and np.all(np.isfinite(t))):
            raise ValueError(f"TrackContext {self.name!r}: non-finite table or L ≤ 0")


def track_context(track: Track, settings: InteractionSettings | None = None) -> TrackContext:
    """The local track context of ``track`` (S4.2's w_t), for the model of ``settings``.

    ``κ`` [1/m] is the centerline curvature, ``w_left`` / ``w_right`` [m] the widths and
    ``v_p`` [m/s] the reference speed: a curvature-limited profile (``√(a_lat/|κ|)`` capped
    at ``v_max``, then acceleration / braking passes with the ``profile_*`` limits), where a
    racing car can go fast and where it must brake. The opponents' pace is predicted
    relative to it. Costs ~10 ms per km once per track and settings (cached by
    :func:`racing.sim.opponents.speed_profile`).
    """
    from racing.sim.opponents import OpponentSettings, speed_profile

    st = settings or InteractionSettings()
    v_p = speed_profile(
        track,
        OpponentSettings(
            a_lat=st.profile_a_lat,
            a_acc=st.profile_a_acc,
            a_brake=st.profile_a_brake,
            v_max=st.profile_v_max,
        ),
    )
    table = np.column_stack([v_p, track.kappa, track.w_left, track.w_right])
    return TrackContext(track.name, float(track.L), table.astype(np.float64))


class InteractionModel(nn.Module):
    """The interaction prediction model of S4.2 (torch, for training), as described in
    :mod:`racing.world_model.interaction.equations`."""

    def __init__(self, settings: InteractionSettings | None = None) -> None:
        super().__init__()
        self.settings = st = settings or InteractionSettings()
        torch.manual_seed(st.seed)
        self.p = nn.ParameterDict()
        for name, shape in self._shapes().items():
            if name in ("tr.W3", "gains", "pace_tau"):
                t = torch.zeros(shape)  # the untrained model is constant velocity
            elif ".b" in name:
                t = torch.zeros(shape)
            elif name == "slot":
                t = 0.1 * torch.randn(shape)
            else:
                t = torch.randn(shape) / math.sqrt(shape[0])
            self.p[name.replace(".", "__")] = nn.Parameter(t)

    def _shapes(self) -> dict[str, tuple[int, ...]]:
        st = self.settings
        d, z = st.hidden, st.latent
        return {
            "enc_o.W1": (_N_ENC_O, d),
            "enc_o.b1": (d,),
            "enc_o.W2": (d, d),
            "enc_o.b2": (d,),
            "slot": (st.sectors, d),
            "enc_e.W1": (5, d),
            "enc_e.b1": (d,),
            "enc_e.W2": (d, d),
            "enc_e.b2": (d,),
            "att.Wq": (d, d),
            "att.Wk": (d, d),
            "att.Wv": (d, d),
            "int.W1": (3 * d, d),
            "int.b1": (d,),
            "int.W2": (d, d),
            "int.b2": (d,),
            "int.W3": (d, 2 + z),
            "int.b3": (2 + z,),
            "tr.Wx": (7, d),
            "tr.Wc": (2 + z, d),
            "tr.Wa": (2, d),
            "tr.Wctx": (4, d),
            "tr.Wf": (2, d),
            "tr.b1": (d,),
            "tr.W2": (d, d),
            "tr.b2": (d,),
            "tr.W3": (d, 4),
            "tr.b3": (4,),
            "gains": (4,),  # k_v [1/s], k_l [1/s²], c_l [1/s], g_κ [-], each / _GAIN_SCALE
            "pace_tau": (1,),  # τ [s]: the pace estimate (v_s + τ a_obs) / v_p
        }

    def params(self) -> dict[str, Tensor]:
        """The parameters by their dotted names (the layout ``equations._rollout`` reads)."""
        return {k.replace("__", "."): v for k, v in self.p.items()}

    def rollout(
        self,
        ego_future: Tensor,
        opponents: Tensor,
        present: Tensor,
        context: TrackContext,
        accel: Tensor | None = None,
    ) -> Tensor:
        """Predicted opponent states (B, J, H+1, 4) [m, m, m/s, m/s] (eq. supp_wm_rollout).

        Args:
            ego_future: (B, H+1, 4) the ego candidate's ``[s, l, v_s, v_l]`` at t … t+H.
            opponents: (B, J, 4) opponent states at t, J ∈ 0…4.
            present: (B, J) bool, absent opponents do not influence the others.
            context: the circuit's :class:`TrackContext` (its L wraps ``s``).
            accel: (B, J) the opponents' observed along-track accelerations a_obs [m/s²]
                (``dataset.observed_acceleration``); ``None``: no history, zeros.
        Index 0 of the result is the input state; ``s`` is wrapped to [0, L); absent
        opponents' rows are their constant-velocity extrapolation. Computed in the
        parameters' dtype.
        """
        dtype = self.p["gains"].dtype
        if accel is None:
            accel = torch.zeros(opponents.shape[:2], dtype=dtype)
        _check_inputs(ego_future, opponents, present, accel, context.length)
        params = self.params()
        return _rollout(
            _TORCH,
            params,
            _context_table(_TORCH, params, torch.as_tensor(context.table, dtype=dtype)),
            ego_future.to(dtype),
            opponents.to(dtype),
            present.to(torch.bool),
            accel.to(dtype),
            context.length,
            self.settings.dt,
            self.settings.sectors,
        )

    def kernel(self, context: TrackContext) -> InteractionKernel:
        """A float64 numpy snapshot of the current weights, on the circuit of ``context``."""
        with torch.no_grad():
            weights = {
                k: v.detach().to(torch.float64).numpy().copy() for k, v in self.params().items()
            }
        return InteractionKernel(weights, context, self.settings)


class InteractionKernel:
    """The interaction model in numpy float64 on one circuit, for the planner (no torch in
    its methods).

    ``rollout`` takes and returns the shapes of :meth:`InteractionModel.rollout`; its
    ``track_length`` must be the context's L (a guard against the kernel of another
    circuit). :meth:`on` gives the same weights on another circuit.
    """

    def __init__(
        self,
        weights: Mapping[str, FloatArray],
        context: TrackContext,
        settings: InteractionSettings,
        *,
        compiled: bool = True,
    ) -> None:
        self.weights = {k: np.ascontiguousarray(v, dtype=np.float64) for k, v in weights.items()}
        self.compiled = compiled  # the transition compiled (``_jit``); False: numpy steps
        self.settings = settings
        self.context = context
        self.track_length = context.length  # [m] L of the context's circuit
        self.dt = float(settings.dt)  # [s] step
        self.sectors = int(settings.sectors)
        self._table = _context_table(_NP, self.weights, context.table)  # (3G, D + 4)

    def on(self, context: TrackContext) -> InteractionKernel:
        """The same weights on the circuit of ``context``."""
        return InteractionKernel(self.weights, context, self.settings, compiled=self.compiled)

    def rollout(
        self,
        ego_future: npt.ArrayLike,
        opponents: npt.ArrayLike,
        present: npt.ArrayLike,
        track_length: float,
        accel: npt.ArrayLike | None = None,
    ) -> FloatArray:
        """(B, J, H+1, 4) predicted opponent states; see :meth:`InteractionModel.rollout`
        (``accel`` (B, J) a_obs [m/s²], ``None`` zeros)."""
        e = np.asarray(ego_future, dtype=np.float64)
        o = np.asarray(opponents, dtype=np.float64)
        pr = np.asarray(present, dtype=bool)
        a = np.zeros(o.shape[:2]) if accel is None else np.asarray(accel, dtype=np.float64)
        _check_inputs(e, o, pr, a, track_length)
        _check_length(track_length, self.track_length, self.context.name)
        return _rollout(
            _NP,
            self.weights,
            self._table,
            e,
            o,
            pr,
            a,
            float(track_length),
            self.dt,
            self.sectors,
            self.compiled,
        )
