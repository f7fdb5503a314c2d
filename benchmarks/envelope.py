"""E0 of the car against the simulator plant's quasi-steady envelope (``docs/envelope.md``).

Runs Algorithm alg_nominal_ggv (:func:`racing.vehicle.nominal_envelope`) and
:func:`racing.sim.ggv.ggv_envelope`, prints the comparison tables (limits per speed; the
exponent c and the radial reach per exponent rule) and optionally draws the figure::

    python -m benchmarks.envelope [--plot docs/img/envelope_e0.png] [--c-rule median] [--mu-ref 1]
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from racing.sim import GGVEnvelope, ggv_envelope
from racing.vehicle import (
    Envelope,
    EnvelopeGrid,
    NominalEnvelope,
    NominalSettings,
    nominal_envelope,
)
from racing.vehicle.nominal import C_RULES, fit_exponent
from services.runtime.settings import add_settings_args, settings_from_args

FloatArray = npt.NDArray[np.float64]


def _super_ellipse_radius(env: Envelope, v: float, phi: FloatArray) -> FloatArray:
    """Radius [m/s²] of E_t's boundary at speed v in directions phi (from +a_x to +a_y)."""
    a_acc, a_dec, a_y, c = env.limits_at(v)
    cs, sn = np.abs(np.cos(phi)), np.abs(np.sin(phi))
    ax_lim = np.where(np.cos(phi) >= 0.0, a_acc, a_dec)
    return np.asarray(((cs / ax_lim) ** c + (sn / a_y) ** c) ** (-1.0 / c), dtype=np.float64)


def _rule_c(nom: NominalEnvelope) -> dict[str, FloatArray]:
    """c(v) of every exponent rule on the same boundary points."""
    P, g = nom.points, nom.E0
    out = {}
    for rule in C_RULES:
        st = replace(nom.settings, c_rule=rule)
        out[rule] = fit_exponent(
            P.a_x, P.a_y, P.recorded, g.a_x_max_acc, g.a_x_max_dec, g.a_y_max, st
        )[1]
    return out


def _comparison_tables(nom: NominalEnvelope, plant: GGVEnvelope) -> str:
    """Markdown: E0 vs the plant per speed; c and radial reach per exponent rule."""
    g = nom.E0
    rows = [
        "| v [m/s] | a_x,max^acc E0 / plant | a_x,max^dec E0 / plant | a_y,max E0 / plant "
        f"| c E0 ({nom.settings.c_rule}) / plant least squares |",
        "|---|---|---|---|---|",
    ]
    idx = [int(np.argmin(np.abs(g.speeds - v))) for v in plant.speeds]
    for j, (v, i) in enumerate(zip(plant.speeds, idx, strict=True)):
        rows.append(
            f"| {v:.0f} | {g.a_x_max_acc[i]:.2f} / {plant.a_x_acc_max[j]:.2f} "
            f"| {g.a_x_max_dec[i]:.2f} / {plant.a_x_dec_max[j]:.2f} "
            f"| {g.a_y_max[i]:.2f} / {plant.a_y_max[j]:.2f} "
            f"| {g.c[i]:.2f} / {plant.c[j]:.2f} |"
        )
    rules = _rule_c(nom)
    rows += [
        "",
        "| v [m/s] | "
        + " | ".join(f"{r}: c, reach min–max" for r in rules)
        + " | plant least-squares c |",
        "|---|" + "---|" * (len(rules) + 1),
    ]
    r_plant = np.hypot(plant.ax, plant.ay)
    for j, (v, i) in enumerate(zip(plant.speeds, idx, strict=True)):
        cells = []
        for c in rules.values():
            env = Envelope(EnvelopeGrid(g.speeds, g.a_x_max_acc, g.a_x_max_dec, g.a_y_max, c))
            q = _super_ellipse_radius(env, float(v), plant.angles) / r_plant[j]
            cells.append(f"{c[i]:.2f}, {q.min():.2f}–{q.max():.2f}")
        rows.append(f"| {v:.0f} | " + " | ".join(cells) + f" | {plant.c[j]:.2f} |")
    return "\n".join(rows)


def _plot(nom: NominalEnvelope, plant: GGVEnvelope, out: str, show: Sequence[float]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = nom.E0
    env = Envelope(g)
    fig, (ax0, ax1, ax2) = plt.subplots(
        1, 3, figsize=(15, 6.0), gridspec_kw={"width_ratios": [1.25, 1.0, 0.75]}
    )
    cmap = plt.get_cmap("viridis")
    phi = np.linspace(0.0, 2.0 * math.pi, 721)
    for k, v in enumerate(show):
        col = cmap(0.9 * k / max(len(show) - 1, 1))
        r = _super_ellipse_radius(env, v, phi)
        c = float(env.limits(v).c)
        ax0.plot(
            r * np.sin(phi), r * np.cos(phi), color=col, lw=2.0, label=f"E0 {v:.0f} m/s, c={c:.2f}"
        )
        j = int(np.argmin(np.abs(plant.speeds - v)))
        if abs(plant.speeds[j] - v) < 1e-6:
            ax0.plot(
                np.append(plant.ay[j], plant.ay[j, 0]),
                np.append(plant.ax[j], plant.ax[j, 0]),
                color=col,
                ls="--",
                lw=1.0,
            )
        i = int(np.argmin(np.abs(nom.points.speeds - v)))
        rec = nom.points.recorded[i]
        ax0.plot(nom.points.a_y[i, rec], nom.points.a_x[i, rec], "o", color=col, ms=2.5, zorder=5)
    ax0.plot([], [], "k--", lw=1.0, label="plant ggv_envelope")
    ax0.plot([], [], "ko", ms=2.5, label="P_lim (Alg. alg_nominal_ggv)")
    ax0.set_xlabel("a_y [m/s²] (left +)")
    ax0.set_ylabel("a_x [m/s²]")
    ax0.set_aspect("equal")
    ax0.grid(True, alpha=0.3)
    ax0.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2)
    ax0.set_title(f"E0 ({nom.settings.c_rule}) vs plant, μ_ref={g.mu_ref:g}, T_opt")
    for y0, yp, lab, mk in (
        (g.a_y_max, plant.a_y_max, "a_y,max", "o"),
        (g.a_x_max_dec, plant.a_x_dec_max, "a_x,max^dec", "s"),
        (g.a_x_max_acc, plant.a_x_acc_max, "a_x,max^acc", "^"),
    ):
        (line,) = ax1.plot(g.speeds, y0, "-", lw=2.0, label=f"E0 {lab}")
        ax1.plot(plant.speeds, yp, mk, color=line.get_color(), mfc="none", label=f"plant {lab}")
    ax1.plot(g.speeds, nom.a_x_max_eng, ":", color="grey", lw=1.2, label="Engine(v)")
    ax1.plot(g.speeds, nom.a_x_max_brk, "-.", color="grey", lw=1.0, label="brake-torque limit")
    ax1.set_ylim(0.0, 1.12 * float(np.max(g.a_x_max_dec)))
    ax1.set_xlabel("speed v_x [m/s]")
    ax1.set_ylabel("[m/s²]")
    ax1.grid(True, alpha=0.3)
    ax1.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=3)
    ax1.set_title("pure-direction limits vs speed")
    for rule, c_v in _rule_c(nom).items():
        ax2.plot(g.speeds, c_v, "-", lw=2.0 if rule == nom.settings.c_rule else 1.2, label=rule)
    ax2.plot(plant.speeds, plant.c, "ko", mfc="none", label="plant least squares")
    ax2.set_xlabel("speed v_x [m/s]")
    ax2.set_ylabel("super-ellipse exponent c [-]")
    ax2.grid(True, alpha=0.3)
    ax2.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2)
    ax2.set_title("exponent c(v) by rule")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


@dataclass(frozen=True)
class EnvelopeBenchSettings:
    plot: str | None = None  # write the E0-vs-plant figure here (png)
    c_rule: str = field(default="enclose", metadata={"choices": sorted(C_RULES)})  # exponent rule
    mu_ref: float = 1.0  # [-] reference friction

    def __post_init__(self) -> None:
        if self.c_rule not in C_RULES:
            raise ValueError(
                f"unknown --c-rule {self.c_rule!r}; known: {', '.join(sorted(C_RULES))}"
            )
        if not self.mu_ref > 0:
            raise ValueError(f"--mu-ref must be > 0, not {self.mu_ref}")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_settings_args(p, EnvelopeBenchSettings)


def main(args: argparse.Namespace) -> int:
    """The E0-vs-plant tables on stdout (and the figure with ``--plot``)."""
    st = settings_from_args(EnvelopeBenchSettings, args)
    nom = nominal_envelope(mu_ref=st.mu_ref, settings=NominalSettings(c_rule=st.c_rule))
    plant = ggv_envelope(speeds=np.arange(10.0, 71.0, 10.0), mu=st.mu_ref)
    lines = [_comparison_tables(nom, plant)]
    if st.plot:
        _plot(nom, plant, st.plot, (10.0, 30.0, 50.0, 70.0))
        lines.append(f"wrote {st.plot}")
    sys.stdout.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    from benchmarks.report import script

    sys.exit(script(add_arguments, main, __doc__))
