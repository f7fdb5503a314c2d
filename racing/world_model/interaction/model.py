"""The interaction model (S4.2) in torch (:class:`InteractionModel`, for training) and in
numpy float64 (:class:`InteractionKernel`, for the planner), the constant-velocity baseline
and the local track context; the math both run is :mod:`racing.world_model.interaction.equations`.

Agent states are ``[s, l, v_s, v_l]`` [m, m, m/s, m/s] in track (Frenet) coordinates.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
import numpy.typing as npt
import torch
from torch import Tensor, nn

from racing.world_model.interaction.equations import (
    _CTX_OFFSETS,
    _NP,
    _TORCH,
    _check_inputs,
    _check_length,
    _constant_velocity,
    _context_table,
    _rollout,
)
from racing.world_model.interaction.settings import InteractionSettings

__all__ = ["InteractionKernel", "InteractionModel", "constant_velocity", "track_context"]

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


def track_context(settings: InteractionSettings) -> tuple[FloatArray, float]:
    """The local track context of ``settings.track`` (S4.2's w_t): (G, 2) ``[v_p, κ]`` on
    the centerline grid ``s_i = i L / G`` and L [m].

    ``κ`` [1/m] is the centerline curvature, ``v_p`` [m/s] a curvature-limited speed
    profile (``√(a_lat/|κ|)`` capped at ``v_max``, then acceleration / braking passes with
    the ``profile_*`` limits) — where a racing car can go fast and where it must brake.
    """
    from racing.sim.opponents import OpponentSettings, speed_profile
    from racing.track import load_track

    track = load_track(settings.track)
    v_p = speed_profile(
        track,
        OpponentSettings(
            a_lat=settings.profile_a_lat,
            a_acc=settings.profile_a_acc,
            a_brake=settings.profile_a_brake,
            v_max=settings.profile_v_max,
        ),
    )
    return np.column_stack([v_p, track.kappa]).astype(np.float64), float(track.L)


class InteractionModel(nn.Module):
    """The interaction prediction model of S4.2 (torch, for training), as described in
    :mod:`racing.world_model.interaction.equations`."""

    def __init__(self, settings: InteractionSettings | None = None) -> None:
        super().__init__()
        self.settings = st = settings or InteractionSettings()
        ctx, self.track_length = track_context(st)
        self.ctx: Tensor
        self.register_buffer("ctx", torch.as_tensor(ctx, dtype=torch.float32), persistent=False)
        torch.manual_seed(st.seed)
        self.p = nn.ParameterDict()
        for name, shape in self._shapes().items():
            if name in ("tr.W3", "gains"):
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
            "enc_o.W1": (8 + len(_CTX_OFFSETS), d),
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
            "tr.Wctx": (2, d),
            "tr.Wf": (2, d),
            "tr.b1": (d,),
            "tr.W2": (d, d),
            "tr.b2": (d,),
            "tr.W3": (d, 4),
            "tr.b3": (4,),
            "gains": (4,),  # k_v [1/s], k_l [1/s²], c_l [1/s], g_κ [-], each / _GAIN_SCALE
        }

    def params(self) -> dict[str, Tensor]:
        """The parameters by their dotted names (the layout ``equations._rollout`` reads)."""
        return {k.replace("__", "."): v for k, v in self.p.items()}

    def rollout(
        self, ego_future: Tensor, opponents: Tensor, present: Tensor, track_length: float
    ) -> Tensor:
        """Predicted opponent states (B, J, H+1, 4) [m, m, m/s, m/s] (eq. supp_wm_rollout).

        Args:
            ego_future: (B, H+1, 4) the ego candidate's ``[s, l, v_s, v_l]`` at t … t+H.
            opponents: (B, J, 4) opponent states at t, J ∈ 0…4.
            present: (B, J) bool, absent opponents do not influence the others.
            track_length: L [m].
        Index 0 of the result is the input state; ``s`` is wrapped to [0, L); absent
        opponents' rows are their constant-velocity extrapolation. Computed in the
        parameters' dtype.
        """
        _check_inputs(ego_future, opponents, present, track_length)
        _check_length(track_length, self.track_length, self.settings.track)
        dtype = self.p["gains"].dtype
        params = self.params()
        return _rollout(
            _TORCH,
            params,
            _context_table(_TORCH, params, self.ctx.to(dtype)),
            ego_future.to(dtype),
            opponents.to(dtype),
            present.to(torch.bool),
            float(track_length),
            self.settings.dt,
            self.settings.sectors,
        )

    def kernel(self) -> InteractionKernel:
        """A float64 numpy snapshot of the current weights."""
        with torch.no_grad():
            weights = {
                k: v.detach().to(torch.float64).numpy().copy() for k, v in self.params().items()
            }
        return InteractionKernel(
            weights,
            self.ctx.to(torch.float64).numpy().copy(),
            self.track_length,
            dt=self.settings.dt,
            sectors=self.settings.sectors,
            track=self.settings.track,
        )


class InteractionKernel:
    """The interaction model in numpy float64, for the planner (no torch in its methods).

    ``rollout`` takes and returns the shapes of :meth:`InteractionModel.rollout`.
    """

    def __init__(
        self,
        weights: Mapping[str, FloatArray],
        ctx: FloatArray,
        track_length: float,
        *,
        dt: float,
        sectors: int,
        track: str,
        compiled: bool = True,
    ) -> None:
        self.weights = {k: np.ascontiguousarray(v, dtype=np.float64) for k, v in weights.items()}
        self.compiled = compiled  # the transition compiled (``_jit``); False: numpy steps
        self.ctx = np.ascontiguousarray(ctx, dtype=np.float64)  # (G, 2) [v_p, κ]
        self.track_length = float(track_length)  # [m] L of the context's track
        self.dt = float(dt)  # [s] step
        self.sectors = int(sectors)
        self.track = track
        self._table = _context_table(_NP, self.weights, self.ctx)  # (3G, D + 2)

    def rollout(
        self,
        ego_future: npt.ArrayLike,
        opponents: npt.ArrayLike,
        present: npt.ArrayLike,
        track_length: float,
    ) -> FloatArray:
        """(B, J, H+1, 4) predicted opponent states; see :meth:`InteractionModel.rollout`."""
        e = np.asarray(ego_future, dtype=np.float64)
        o = np.asarray(opponents, dtype=np.float64)
        pr = np.asarray(present, dtype=bool)
        _check_inputs(e, o, pr, track_length)
        _check_length(track_length, self.track_length, self.track)
        return _rollout(
            _NP,
            self.weights,
            self._table,
            e,
            o,
            pr,
            float(track_length),
            self.dt,
            self.sectors,
            self.compiled,
        )
