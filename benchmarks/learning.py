"""``limitrace bench learning``: the shipped decision policies' training record (S7.4, S8.4).

Reads ``models/policy/metadata.json`` (written by ``limitrace train policy``) and reports,
per policy, the data it was trained on (D_real and D_wm transitions, episodes, outcomes),
the held-out TD and BC errors, the critic's value of the policy against the data's actions,
and the training time; ``--plots DIR`` draws the training curves (critic TD error, CQL gap,
BC error and temperature per block of updates, and online SAC's episode return per round)
to ``DIR/learning_curves.png``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from benchmarks.report import PlotReportSettings, format_table, publish, save_figure
from services.runtime.settings import add_settings_args, settings_from_args

__all__ = ["LearningReportSettings", "add_arguments", "main"]

HEADERS = (
    "policy",
    "learner",
    "D_real / D_wm transitions",
    "episodes (held out)",
    "updates",
    "held-out TD error",
    "held-out BC error",
    "Q(s, π) − Q(s, a)",
    "train [s]",
)


@dataclass(frozen=True)
class LearningReportSettings(PlotReportSettings):
    models: str = ""  # policy folder ("": the shipped models/policy)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_settings_args(p, LearningReportSettings)


def _learner(m: dict[str, Any]) -> str:
    lr = m.get("learner", {})
    if lr.get("bc_only"):
        return "BC"
    if "online" in m:
        return "SAC (online)"
    return f"SAC + CQL (α {lr.get('cql_alpha')}) + BC (λ {lr.get('bc_weight')})"


def _row(name: str, m: dict[str, Any]) -> list[Any]:
    h = m.get("held_out", {})
    gap = h.get("q_policy", math.nan) - h.get("q_data", math.nan)
    if "online" in m:
        eps = sum(r["episodes"] for r in m["online"])
        data, episodes = "its own, online", f"{eps} online ({m['held_out_episodes']})"
    else:
        data = f"{m.get('transitions_real', m.get('transitions'))} / {m.get('transitions_wm', 0)}"
        # a refinement round's π trains on every episode it has (none held out)
        n = m.get("episodes", m.get("original_episodes", 0) + m.get("deployed_episodes", 0))
        episodes = f"{n} ({m.get('held_out_episodes', 0)})"
    return [
        name,
        _learner(m),
        data,
        episodes,
        m["steps"],
        h.get("td_error", math.nan),
        h.get("bc_error", math.nan),
        gap,
        m.get("train_s", math.nan),
    ]


def _plot(path: Path, meta: dict[str, dict[str, Any]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(16, 3.6))
    colours = dict(zip(sorted(meta), ("C0", "C1", "C2", "C3", "C4"), strict=False))
    for name, m in meta.items():
        c = m.get("curves", [])
        step = [p["step"] for p in c]
        for ax, key in zip(axes[:3], ("td", "bc", "cql_gap"), strict=True):
            if c and key in c[0]:
                ax.plot(step, [p[key] for p in c], label=name, color=colours[name])
        if "online" in m:
            r = m["online"]
            axes[3].plot(
                [p["round"] + 1 for p in r],
                [p["return_mean"] for p in r],
                "o-",
                color=colours[name],
                label=name,
            )
    for ax, title in zip(
        axes,
        ("critic TD error", "BC error ‖μ(s) − a^e‖²", "CQL gap", "online SAC: episode return"),
        strict=True,
    ):
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("round" if ax is axes[3] else "update")
        if ax is not axes[3] and ax.lines:
            ax.set_yscale("log")
            ax.legend(fontsize=8)
    save_figure(fig, path)


def main(args: argparse.Namespace) -> int:
    from racing.planning.learned import POLICY_DIR

    st = settings_from_args(LearningReportSettings, args)
    folder = Path(st.models) if st.models else POLICY_DIR
    index = folder / "metadata.json"
    if not index.exists():
        print(f"{index}: no trained policies (run `limitrace train policy`)", file=sys.stderr)
        return 2
    meta = json.loads(index.read_text())
    table = format_table(list(HEADERS), [_row(n, m) for n, m in meta.items()])
    first = next(iter(meta.values()))
    text = (
        f"Policies in `{folder.name}/`, trained by `{first['command'].strip()}` "
        f"(data hash {first['data_sha256']}, seed {first['seed']}).\n\n{table}"
    )
    held_out = {
        f"{n}_{k}": float(v) for n, m in meta.items() for k, v in m.get("held_out", {}).items()
    }
    publish(
        st, "learning", text, held_out, figures={"learning_curves.png": lambda p: _plot(p, meta)}
    )
    return 0


if __name__ == "__main__":
    from benchmarks.report import script

    sys.exit(script(add_arguments, main, __doc__))
