"""``limitrace bench conditions``: the lap-time surface over tire temperature × μ (Fig. 5d).

For every mean tire temperature T̄ and road friction μ of a grid, the online envelope the
world model would publish, E_t = ρ_a(μ, T̄) E0 with ρ_a = (μ / μ_ref) ψ(T̄) (eq.
supp_adaptive_factor at ε = 0), and the minimum-time lap of the racing line's geometry
under it (``racing.planning.raceline.speed_profile``): the lap the agent plans for in those
conditions. Both conditions act on the plan only through ρ_a, so the lap time is one
function of ρ_a and its contours are ρ_a's.

Beside it, the lap the plant's own grip allows: E0 scaled by μ and the simulator's
temperature factor f_T(T̄) = max(0.6, 1 − 4e-5 (T̄ − 90)²): where ψ and f_T part, the agent
plans a lap its tires cannot drive (ψ > f_T) or leaves time on the table (ψ < f_T).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from benchmarks.report import PlotReportSettings, format_table, publish, save_figure
from racing.track import DEFAULT_TRACK
from services.runtime.settings import add_settings_args, settings_from_args

__all__ = ["ConditionsSettings", "Surface", "add_arguments", "lap_surface", "main"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class ConditionsSettings(PlotReportSettings):
    track: str = DEFAULT_TRACK  # circuit name or track file
    temp_min_c: float = 20.0  # [°C] coldest mean tire temperature
    temp_max_c: float = 140.0  # [°C] hottest
    temp_step_c: float = 5.0  # [°C] grid step
    mu_min: float = 0.6  # [-] lowest road friction
    mu_max: float = 1.1  # [-] highest
    mu_step: float = 0.05  # [-] grid step

    def __post_init__(self) -> None:
        if not (self.temp_step_c > 0.0 and self.temp_min_c < self.temp_max_c):
            raise ValueError("need --temp-min-c < --temp-max-c and --temp-step-c > 0")
        if not (0.0 < self.mu_min < self.mu_max and self.mu_step > 0.0):
            raise ValueError("need 0 < --mu-min < --mu-max and --mu-step > 0")

    def grid(self) -> tuple[FloatArray, FloatArray]:
        """(T̄ (nT,) [°C], μ (nμ,) [-]) including both ends."""
        T = np.arange(self.temp_min_c, self.temp_max_c + 0.5 * self.temp_step_c, self.temp_step_c)
        mu = np.arange(self.mu_min, self.mu_max + 0.5 * self.mu_step, self.mu_step)
        return T, mu


@dataclass(frozen=True)
class Surface:
    """Lap times over the grid: arrays (nμ, nT)."""

    T: FloatArray  # (nT,) [°C]
    mu: FloatArray  # (nμ,) [-]
    rho_a: FloatArray  # (nμ, nT) [-] the world model's ρ_a
    lap_s: FloatArray  # (nμ, nT) [s] the planned lap under ρ_a E0
    plant_factor: FloatArray  # (nμ, nT) [-] μ f_T(T̄), the plant's own grip scale
    plant_lap_s: FloatArray  # (nμ, nT) [s] the lap under μ f_T E0


def _plant_grip(T: FloatArray) -> FloatArray:
    """The simulator's temperature grip factor f_T (racing.sim.vehicle)."""
    from racing.vehicle import VehicleParams

    p = VehicleParams()
    return np.maximum(p.f_T_min, 1.0 - p.k_T * (T - p.T_opt_c) ** 2)


def lap_surface(st: ConditionsSettings) -> Surface:
    """The planned and the plant-limited lap times over ``st``'s grid (module docstring)."""
    from racing.planning import racing_line
    from racing.planning.raceline import RacelineSettings, speed_profile
    from racing.track import load_track
    from racing.vehicle import adaptive_factor, car_envelope

    track = load_track(st.track)
    E0 = car_envelope()
    line = racing_line(track, E0)
    geo = line.geometry()
    cfg = RacelineSettings(use_nominal=False)
    laps: dict[float, float] = {}  # scale → lap time: many grid points share one

    def lap(scale: float) -> float:
        key = round(scale, 12)
        if key not in laps:
            laps[key] = speed_profile(geo, E0.scaled(rho_a=scale), cfg).lap_time
        return laps[key]

    T, mu = st.grid()
    rho = np.array([[adaptive_factor(m, 1.0, [t] * 4, 0.0, lambda_wm=0.0).rho_a for t in T]
                    for m in mu])  # fmt: skip
    plant = mu[:, None] * _plant_grip(T)[None, :]
    return Surface(
        T=T,
        mu=mu,
        rho_a=rho,
        lap_s=np.vectorize(lap)(rho),
        plant_factor=plant,
        plant_lap_s=np.vectorize(lap)(plant),
    )


def _plot(path: Path, s: Surface, track: str) -> None:
    """The planned lap-time surface with ρ_a's contours, and the cut at μ = 1 against the
    plant's."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a0, a1) = plt.subplots(1, 2, figsize=(13, 4.8))
    cf = a0.contourf(s.T, s.mu, s.lap_s, levels=20, cmap="viridis_r")
    fig.colorbar(cf, ax=a0, label="planned lap time [s]")
    cs = a0.contour(s.T, s.mu, s.rho_a, levels=np.arange(0.5, 1.15, 0.05), colors="w",
                    linewidths=0.7)  # fmt: skip
    a0.clabel(cs, fmt="ρ_a %.2f", fontsize=7)
    a0.set_xlabel("mean tire temperature T̄ [°C]")
    a0.set_ylabel("road friction μ [-]")
    a0.set_title(f"{track}: lap under E_t = ρ_a(μ, T̄) E0")
    j = int(np.argmin(np.abs(s.mu - 1.0)))
    a1.plot(s.T, s.lap_s[j], label="planned (world model's ψ)")
    a1.plot(s.T, s.plant_lap_s[j], "--", label="the plant's grip (f_T)")
    a1.set_xlabel("mean tire temperature T̄ [°C]")
    a1.set_ylabel(f"lap time at μ = {s.mu[j]:.2f} [s]")
    a1.grid(alpha=0.3)
    a1.legend(fontsize=8)
    save_figure(fig, path)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_settings_args(p, ConditionsSettings)


def main(args: argparse.Namespace) -> int:
    st = settings_from_args(ConditionsSettings, args)
    t0 = time.perf_counter()
    s = lap_surface(st)
    wall = time.perf_counter() - t0
    rows: list[list[Any]] = []
    for m in (1.0, 0.9, 0.8, 0.7):
        i = int(np.argmin(np.abs(s.mu - m)))
        for t in (30.0, 60.0, 90.0, 120.0):
            j = int(np.argmin(np.abs(s.T - t)))
            rows.append([f"{s.mu[i]:.2f}", f"{s.T[j]:.0f}", s.rho_a[i, j], s.lap_s[i, j],
                         s.plant_factor[i, j], s.plant_lap_s[i, j]])  # fmt: skip
    table = format_table(
        ["μ", "T̄ [°C]", "ρ_a", "planned lap [s]", "plant's μ f_T", "plant-limited lap [s]"],
        rows,
    )
    best = float(np.min(s.lap_s))
    text = (
        f"Lap-time surface of {st.track} over {s.T.size} tire temperatures × {s.mu.size} "
        f"frictions (ε = 0), {wall:.1f} s to compute; command: `limitrace bench conditions`. "
        f"Best planned lap {best:.2f} s (ρ_a ≥ 1).\n\n{table}"
    )
    i1, j90 = int(np.argmin(np.abs(s.mu - 1.0))), int(np.argmin(np.abs(s.T - 90.0)))
    metrics = {
        "lap_best_s": best,
        "lap_mu1_t90_s": float(s.lap_s[i1, j90]),
        "lap_worst_s": float(np.max(s.lap_s)),
        "plan_minus_plant_max_s": float(np.max(np.abs(s.lap_s - s.plant_lap_s))),
        "grid_points": float(s.lap_s.size),
        "wall_s": wall,
    }
    publish(st, "conditions", text, metrics,
            figures={"lap_surface.png": lambda p: _plot(p, s, st.track)})  # fmt: skip
    return 0


if __name__ == "__main__":
    from benchmarks.report import script

    sys.exit(script(add_arguments, main, __doc__))
