"""Recorded world-model data, D_real of S7.1 (written by ``limitrace record``, read here).

One ``episode_{seed:05d}.npz`` per simulated episode (numpy's zip-of-``.npy`` format)::

    ego     (T, 14)      at the ego rate (50 Hz by default): EGO_COLUMNS, SI units, the true
                         state and the latest command received
    world   (T10, 5, 5)  at WORLD_HZ (S8.2): per agent (the ego first, then up to
                         MAX_OPPONENTS opponents by id) WORLD_COLUMNS; s is the lap distance
                         in [0, L) of the episode's track
    action  (T10, 2)     the ego command a_t = [a_x, δ] at the world samples
    meta    JSON text    seed, track, ρ, margin, μ, tire temperature, behaviours, outcome

and a ``manifest.json`` per folder with every file's sha256 and one ``data_hash``.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = [
    "EGO_COLUMNS",
    "HISTORY_S",
    "MAX_OPPONENTS",
    "WORLD_COLUMNS",
    "WORLD_HZ",
    "RecordedEpisode",
    "ego_sequence",
    "load_episodes",
    "load_manifest",
    "observed_acceleration",
    "world_accelerations",
]

FloatArray = npt.NDArray[np.float64]

EGO_COLUMNS: tuple[str, ...] = (
    "t",
    "x",
    "y",
    "psi",
    "vx",
    "vy",
    "r",
    "a_x",
    "a_y",
    "delta",
    "s",
    "l",
    "a_x_cmd",
    "delta_cmd",
)
WORLD_COLUMNS: tuple[str, ...] = ("s", "l", "v_s", "v_l", "present")
MAX_OPPONENTS = 4  # [-] opponent slots of a world row
WORLD_HZ = 10.0  # [Hz] world-state rate (S8.2)
HISTORY_S = 0.2  # [s] an opponent's observed acceleration is its v_s slope over this window
A_OBS_MAX = 30.0  # [m/s²] |a_obs| is clipped to this (differenced tracker noise)

_EGO = {name: i for i, name in enumerate(EGO_COLUMNS)}


@dataclass(frozen=True)
class RecordedEpisode:
    """One recorded episode (arrays as written, see the module docstring)."""

    path: Path
    ego: FloatArray  # (T, 14)
    world: FloatArray  # (T10, 1 + MAX_OPPONENTS, 5)
    action: FloatArray  # (T10, 2)
    meta: dict[str, Any]

    @property
    def ego_hz(self) -> float:
        """[Hz] sample rate of ``ego`` (from its time column)."""
        t = self.ego[:, 0]
        return float(1.0 / np.median(np.diff(t))) if t.size > 1 else float("nan")


def observed_acceleration(t: npt.ArrayLike, v_s: npt.ArrayLike, valid: npt.ArrayLike) -> FloatArray:
    """An agent's observed along-track acceleration a_obs [m/s²] (…,) from its history
    (S4.2's w_{t−h:t}): the least-squares slope of ``v_s`` (…, n) [m/s] over the samples at
    times ``t`` (…, n) [s] where ``valid`` (…, n); 0 where the valid samples span less than
    a quarter of :data:`HISTORY_S`. Clipped to ±A_OBS_MAX. The caller picks the samples of
    the last ``HISTORY_S``: the world rows (:func:`world_accelerations`) and the fleet's
    tracked opponents (``racing.world_model.online``) alike."""
    t_, v, m = np.broadcast_arrays(
        np.asarray(t, dtype=np.float64),
        np.asarray(v_s, dtype=np.float64),
        np.asarray(valid, dtype=bool),
    )
    w = m.astype(np.float64)
    n = np.maximum(w.sum(-1, keepdims=True), 1.0)
    t_mean = (w * t_).sum(-1, keepdims=True) / n
    v_mean = (w * v).sum(-1, keepdims=True) / n
    dt = np.where(m, t_ - t_mean, 0.0)
    sxx = (dt * dt).sum(-1)
    slope = (dt * (v - v_mean)).sum(-1) / np.maximum(sxx, 1e-12)
    span = np.where(m, t_, -np.inf).max(-1) - np.where(m, t_, np.inf).min(-1)
    ok = np.isfinite(span) & (span >= 0.25 * HISTORY_S) & np.isfinite(slope)
    return np.where(ok, np.clip(slope, -A_OBS_MAX, A_OBS_MAX), 0.0)


def world_accelerations(world: npt.ArrayLike) -> FloatArray:
    """(T10, 1 + MAX_OPPONENTS) a_obs [m/s²] of every agent at every world row of an
    episode (``world`` (T10, 1 + MAX_OPPONENTS, 5), WORLD_COLUMNS): the
    :func:`observed_acceleration` over the rows of the last HISTORY_S in which it was
    present; 0 where it is absent now or was not seen before."""
    w = np.asarray(world, dtype=np.float64)
    k = round(HISTORY_S * WORLD_HZ)  # rows behind
    n_t = w.shape[0]
    v = np.zeros((n_t, w.shape[1], k + 1))
    seen = np.zeros((n_t, w.shape[1], k + 1), dtype=bool)
    for i in range(k + 1):  # column i: the row i steps before, oldest first
        lag = k - i
        v[lag:, :, i] = w[: n_t - lag, :, 2]
        seen[lag:, :, i] = w[: n_t - lag, :, 4] > 0.5
    t = (np.arange(k + 1) - k) / WORLD_HZ
    a = observed_acceleration(t, v, seen)
    return np.where(seen[..., -1], a, 0.0)


def _paths(source: str | Path | Iterable[str | Path]) -> list[Path]:
    if isinstance(source, str | Path):
        p = Path(source)
        if p.is_dir():
            found = sorted(p.glob("episode_*.npz"))
            if not found:
                raise FileNotFoundError(f"{p}: no episode_*.npz files (run `limitrace record`)")
            return found
        return [p]
    return [Path(s) for s in source]


def load_episodes(source: str | Path | Iterable[str | Path]) -> list[RecordedEpisode]:
    """Read a dataset folder (all its ``episode_*.npz``) or the given files, in name order.

    Raises FileNotFoundError for a missing folder or file and ValueError for a file whose
    arrays do not have the documented shapes.
    """
    episodes = []
    for path in _paths(source):
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such episode file")
        with np.load(path, allow_pickle=False) as d:
            ego = np.asarray(d["ego"], dtype=np.float64)
            world = np.asarray(d["world"], dtype=np.float64)
            action = np.asarray(d["action"], dtype=np.float64)
            meta = json.loads(str(d["meta"]))
        if ego.ndim != 2 or ego.shape[1] != len(EGO_COLUMNS):
            raise ValueError(f"{path}: ego must be (T, {len(EGO_COLUMNS)}), got {ego.shape}")
        if world.ndim != 3 or world.shape[1:] != (1 + MAX_OPPONENTS, len(WORLD_COLUMNS)):
            raise ValueError(f"{path}: world must be (T10, 5, 5), got {world.shape}")
        if action.shape != (world.shape[0], 2):
            raise ValueError(f"{path}: action must be ({world.shape[0]}, 2), got {action.shape}")
        episodes.append(RecordedEpisode(path, ego, world, action, meta))
    return episodes


def load_manifest(folder: str | Path) -> dict[str, Any]:
    """The folder's ``manifest.json`` (``data_hash``, per-episode rows, the command)."""
    path = Path(folder) / "manifest.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no manifest (run `limitrace record --out {folder}`)")
    manifest: dict[str, Any] = json.loads(path.read_text())
    return manifest


def ego_sequence(ep: RecordedEpisode, dt: float) -> tuple[FloatArray, FloatArray]:
    """The episode's ego trajectory resampled to steps of ``dt`` [s] by decimation.

    Returns states (T', 6) ``[x, y, ψ, vx, vy, r]`` (ψ unwrapped, so differences are
    continuous) and controls (T', 2) ``[a_x_cmd, δ_cmd]``, where controls[k] is the command
    held from states[k] to states[k + 1] (the latest command at the sample). ``dt`` must be a
    whole multiple of the ego sample period.
    """
    hz = ep.ego_hz
    step = round(dt * hz)
    if step < 1 or abs(step / hz - dt) > 1e-6:
        raise ValueError(f"dt={dt} s is not a whole multiple of the ego period 1/{hz:.0f} s")
    e = ep.ego[::step]
    states = np.column_stack(
        (
            e[:, _EGO["x"]],
            e[:, _EGO["y"]],
            np.unwrap(e[:, _EGO["psi"]]),
            e[:, _EGO["vx"]],
            e[:, _EGO["vy"]],
            e[:, _EGO["r"]],
        )
    )
    controls = e[:, [_EGO["a_x_cmd"], _EGO["delta_cmd"]]].copy()
    return states, controls
