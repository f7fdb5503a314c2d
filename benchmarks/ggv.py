"""The simulator plant's quasi-steady g-g-v envelope: figure and table (``docs/simulator.md``).

Runs :func:`racing.sim.ggv.ggv_envelope` (and, with ``--manoeuvres``,
:func:`racing.sim.ggv.measure_plant_limits`, the open-loop manoeuvres on the plant itself),
draws the a_x-a_y curves by speed and the pure-direction limits, and prints the table::

    python -m benchmarks.ggv --out docs/img/ggv_sim.png [--mu 1.0] [--temp 90] [--manoeuvres]
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass

import numpy as np

from racing.sim import GGVEnvelope, ggv_envelope, measure_plant_limits
from services.runtime.settings import add_settings_args, settings_from_args


@dataclass(frozen=True)
class GgvBenchSettings:
    out: str = "docs/img/ggv_sim.png"  # figure path (png)
    mu: float = 1.0  # [-] road friction
    temp: float | None = None  # [°C] tire temperature
    angles: int = 72  # directions per speed
    manoeuvres: bool = False  # also run the plant's open-loop manoeuvres

    def __post_init__(self) -> None:
        if not self.mu > 0 or self.angles < 3:
            raise ValueError(f"--mu must be > 0 and --angles >= 3, not {self.mu}, {self.angles}")


def plot_ggv(env: GGVEnvelope, out: str) -> None:
    """Write the envelope figure (a_x-a_y curves by speed, limits over speed) to ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 5))
    cmap = plt.get_cmap("viridis")
    n = env.speeds.size
    for i, v in enumerate(env.speeds):
        col = cmap(i / max(n - 1, 1))
        xs = np.append(env.ay[i], env.ay[i, 0])
        ys = np.append(env.ax[i], env.ax[i, 0])
        ax0.plot(xs, ys, color=col, label=f"{v:.0f} m/s")
    ax0.set_xlabel("a_y [m/s²] (left +)")
    ax0.set_ylabel("a_x [m/s²]")
    ax0.set_aspect("equal")
    ax0.grid(True, alpha=0.3)
    ax0.legend(fontsize=8, loc="lower left")
    ax0.set_title(f"plant g-g-v envelope (mu={env.mu:g}, T={env.T_tire_c:g} °C)")
    ax1.plot(env.speeds, env.a_y_max, "o-", label="a_y max")
    ax1.plot(env.speeds, env.a_x_dec_max, "s-", label="braking |a_x| max")
    ax1.plot(env.speeds, env.a_x_acc_max, "^-", label="traction a_x max")
    ax1.set_xlabel("speed [m/s]")
    ax1.set_ylabel("[m/s²]")
    ax1.grid(True, alpha=0.3)
    ax1.legend(fontsize=8)
    ax1.set_title("pure-direction limits")
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_settings_args(p, GgvBenchSettings)


def main(args: argparse.Namespace) -> int:
    """The envelope figure at ``--out`` and its table on stdout."""
    st = settings_from_args(GgvBenchSettings, args)
    env = ggv_envelope(n_angles=st.angles, mu=st.mu, T_tire_c=st.temp)
    plot_ggv(env, st.out)
    lines = ["speed [m/s]  a_x_acc_max  a_x_dec_max  a_y_max  c  [m/s²]"]
    for i, v in enumerate(env.speeds):
        lines.append(
            f"{v:10.1f}  {env.a_x_acc_max[i]:11.2f}  {env.a_x_dec_max[i]:11.2f}  "
            f"{env.a_y_max[i]:7.2f}  {env.c[i]:.2f}"
        )
    if st.manoeuvres:
        lim = measure_plant_limits(mu=st.mu, T_tire_c=st.temp)
        lines.append(f"plant top speed {lim.top_speed:.2f} m/s")
        lines.append(
            f"plant peak braking {lim.braking_peak:.2f} m/s² at {lim.braking_peak_speed:.1f} m/s"
        )
        lines.append("speed [m/s]  plant a_x peak  plant |a_y| peak  [m/s²]")
        for i, v in enumerate(lim.speeds):
            lines.append(f"{v:10.1f}  {lim.a_x_acc_peak[i]:14.2f}  {lim.a_y_peak[i]:16.2f}")
    lines.append(f"wrote {st.out}")
    sys.stdout.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    from benchmarks.report import script

    sys.exit(script(add_arguments, main, __doc__))
