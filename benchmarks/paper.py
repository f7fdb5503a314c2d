"""``limitrace report``: the paper's evaluation as one report, ``docs/report/index.html`` and
its Markdown twin ``docs/report/index.md``.

Each part runs the benchmark that measures it, with that benchmark's own tables, figures
and bars, into the report's folder (figures in ``img/``, flat JSON in ``data/``):

========  ==========================================================  =====================
part      what                                                        benchmark
========  ==========================================================  =====================
fig3d     360 seeded trials × {ours, BC, SAC, rule, no-WM}: success   ``bench scenarios``
          with 95 % intervals, safe mileage, v_avg, overtakes/km,
          conversion
fig4      a flying lap in a_x–a_y–v_x with E_t (4a), the largest      ``bench lap``
          slip ratio and slip angle per corner T1–T8 (4b)
fig4c     the spin case: restart at the apex on cold tires, four      ``bench spin``
          limit-degradation mechanisms
fig5d     the lap-time surface over tire temperature × μ, with ρ_a    ``bench conditions``
fig5e     zero-shot on every shipped circuit                          ``bench circuits``
fig5abc   the agent's evolution through the closed-loop refinement:   ``refine``
          lap time and speed against world-model data, the reachable
          a_x–a_y–v_x coverage, the interaction metrics
========  ==========================================================  =====================

Every figure names the command that regenerates it. The trials and per-circuit results are
cached under ``runs/`` (``--runs``) as the benchmarks cache them, so a rerun only computes
what is missing (and ``--parts`` picks parts; the others keep their last sections). The
report's last section says when and on what it was made: the commit, the machine, the
engine, and each part's wall time this run.

Fig. 5a–c come from ``limitrace refine``'s rounds under ``runs/refine`` (a complete round is
not rerun), so the report draws the run that shipped the models.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import re
import subprocess
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from services.runtime.settings import add_settings_args, settings_from_args

__all__ = ["PARTS", "Part", "ReportRunSettings", "add_arguments", "fig3d_bars", "main"]

ROOT = Path(__file__).resolve().parents[1]
#: Fig. 3d's variants in the paper's order: ours, BC, SAC, the rule planner, no world model
FIG3D_PLANNERS = ("world_model", "bc", "sac", "rule", "no_world_model")
#: Fig. 3d's bars (issue text): ours ≥ 0.92, ≥ 30 points above BC, ≥ 20 above SAC, ≥ 6.4 km
FIG3D_BARS = {"success": 0.92, "over_bc": 0.30, "over_sac": 0.20, "safe_mileage_km": 6.4}


@dataclass(frozen=True)
class ReportRunSettings:
    parts: tuple[str, ...] = field(
        default=("fig3d", "fig4", "fig4c", "fig5d", "fig5e", "fig5abc"),
        metadata={"choices": ("fig3d", "fig4", "fig4c", "fig5d", "fig5e", "fig5abc")},
    )  # which parts to (re)compute
    out: str = "docs/report"  # the report's folder (index.html, index.md, img/, data/)
    runs: str = "runs"  # where the benchmarks cache their trials and per-circuit results
    trials: int = 360  # Fig. 3d: seeded scenarios per variant
    circuit_trials: int = 30  # Fig. 5e: seeded scenarios per circuit
    circuit_episodes: int = 30  # Fig. 5e: held-out episodes per circuit for ADE / FDE
    laps: int = 3  # Fig. 4a/4b: measured flying laps
    rounds: int = 4  # Fig. 5a–c: refinement rounds after the start
    workers: int = 2  # trials in parallel (processes, or a local Ray's CPUs)
    engine: Literal["local", "ray"] = "local"  # local process pool | Ray (limitrace[cluster])
    address: str = ""  # Ray head HOST:PORT to join ("": a local Ray)

    def __post_init__(self) -> None:
        if min(self.trials, self.circuit_trials, self.circuit_episodes, self.laps) < 1:
            raise ValueError("--trials, --circuit-trials, --circuit-episodes, --laps must be >= 1")


@dataclass(frozen=True)
class Part:
    """One part of the report: its heading and prose, the figures it draws, the benchmark
    that measures it (its module and arguments) and the doc sections that benchmark writes."""

    name: str
    title: str
    prose: str
    figures: tuple[tuple[str, str], ...]  # (file in img/, caption)
    module: str
    args: Callable[[ReportRunSettings, Path], list[str]]
    sections: tuple[str, ...]
    command: Callable[[ReportRunSettings], str]


def _engine_args(st: ReportRunSettings) -> list[str]:
    out = ["--workers", str(st.workers), "--engine", st.engine]
    return out + (["--address", st.address] if st.address else [])


def _outputs(out: Path, name: str) -> list[str]:
    return ["--plots", str(out / "img"), "--doc", str(out / "index.md"),
            "--json", str(out / "data" / f"{name}.json")]  # fmt: skip


PARTS: tuple[Part, ...] = (
    Part(
        "fig3d",
        "Fig. 3d: interaction benchmark, ours against the baselines",
        "Seeded 20 s scenarios of S8.3 (2–4 opponents of every behaviour, varied μ and tire "
        "temperature) with the whole decision stack in the loop on LocalBus, the same seeds "
        "for every variant: ours (`world_model`: the learned decision layer with the world "
        "model's futures), behaviour cloning, model-free SAC, the rule planner and the planner "
        "without the world model.",
        (
            (
                "scenarios.png",
                "outcome rates with 95 % intervals, v_avg, overtakes/km and conversion per variant",
            ),
        ),
        "benchmarks.scenarios",
        lambda st, out: [
            "--planner",
            *FIG3D_PLANNERS,
            "--trials",
            str(st.trials),
            "--out",
            str(Path(st.runs) / "scenarios"),
            *_engine_args(st),
            *_outputs(out, "fig3d"),
        ],
        ("scenarios_yas_north_ground_truth",),
        lambda st: (
            f"limitrace bench scenarios --planner {' '.join(FIG3D_PLANNERS)} --trials {st.trials}"
        ),
    ),
    Part(
        "fig4",
        "Fig. 4a–b: a flying lap near the limit",
        "Flying laps of Yas North with the CiLQR controller on the racing line (LocalBus, "
        "ground-truth state): every controller cycle in a_x–a_y–v_x with E_t's boundary at "
        "four speeds (4a), and in each corner T1–T8 the largest slip ratio and slip angle of "
        "each axle against the plant tire's pure-slip peaks (4b).",
        (
            ("lap_ggv_cilqr.png", "Fig. 4a: the lap in a_x–a_y–v_x with E_t"),
            ("lap_slips_cilqr.png", "Fig. 4b: the largest slips per corner T1–T8"),
        ),
        "benchmarks.lap",
        lambda st, out: ["--laps", str(st.laps), *_outputs(out, "fig4")],
        ("lap_cilqr",),
        lambda st: f"limitrace bench lap --laps {st.laps}",
    ),
    Part(
        "fig4c",
        "Fig. 4c: the spin case",
        "From safety-car pace on 30 °C tires, a hard acceleration command at the apex of the "
        "tightest corner, with the world model's four limit degradations (S10.3).",
        (("spin.png", "body slip angle, speed and ρ_a against the time since the restart"),),
        "benchmarks.spin",
        lambda st, out: _outputs(out, "fig4c"),
        ("spin",),
        lambda st: "limitrace bench spin",
    ),
    Part(
        "fig5d",
        "Fig. 5d: lap time over tire temperature and friction",
        "The racing line's minimum-time lap under E_t = ρ_a(μ, T̄) E0 over a grid of mean "
        "tire temperatures and road frictions, with ρ_a's contours, against the lap the "
        "plant's own grip allows.",
        (("lap_surface.png", "the planned lap-time surface and the cut at μ = 1"),),
        "benchmarks.conditions",
        lambda st, out: _outputs(out, "fig5d"),
        ("conditions",),
        lambda st: "limitrace bench conditions",
    ),
    Part(
        "fig5e",
        "Fig. 5e: zero-shot on every shipped circuit",
        "Trained on Yas North only: per circuit the racing line's preparation time, a flying "
        "lap, seeded scenarios with the fleet's planner and the interaction model's ADE/FDE "
        "on episodes recorded there.",
        (("circuits.png", "success, speed and interaction error per circuit"),),
        "benchmarks.circuits",
        lambda st, out: [
            "--trials",
            str(st.circuit_trials),
            "--episodes",
            str(st.circuit_episodes),
            "--out",
            str(Path(st.runs) / "circuits"),
            "--data",
            "data/circuits",
            *_engine_args(st),
            *_outputs(out, "fig5e"),
        ],
        ("circuits",),
        lambda st: (
            f"limitrace bench circuits --trials {st.circuit_trials} "
            f"--episodes {st.circuit_episodes}"
        ),
    ),
    Part(
        "fig5abc",
        "Fig. 5a–c: the agent's evolution through closed-loop refinement",
        "Algorithm alg:supp_closed_loop_refinement from a conservative identified start (E0 "
        "from the fitted tire, ρ_e = 0.8, the behaviour-cloned π): each round updates the "
        "world model on what the deployed agent recorded, imagines D_wm, retrains π, widens "
        "ρ_e by the S4.4 exploration (kept only where η_lim ≤ 1 in world-model rollouts and "
        "then on a lap of the car) and deploys again: 100 seeded trials and flying laps of "
        "Yas North (`docs/refine.md`).",
        (
            ("fig5a.png", "Fig. 5a: lap time and speed against cumulative world-model data"),
            (
                "fig5b.png",
                "Fig. 5b: the a_x–a_y reached per round and the coverage of the true limit",
            ),
            (
                "fig5c.png",
                "Fig. 5c: success, collision per interaction and overtakes per lap "
                "against cumulative world-model rollouts",
            ),
        ),
        "services.train.refine",
        lambda st, out: [
            "--rounds",
            str(st.rounds),
            "--out",
            str(Path(st.runs) / "refine"),
            *_engine_args(st),
            *_outputs(out, "fig5abc"),
        ],
        ("refine",),
        lambda st: f"limitrace refine --rounds {st.rounds}",
    ),
)


def fig3d_bars(metrics: dict[str, float]) -> list[tuple[str, bool]]:
    """Fig. 3d's bars against ``bench scenarios``' flat JSON: (what, met)."""
    ours = metrics["world_model_success_rate"]
    b = FIG3D_BARS
    return [
        (f"ours' success {ours:.3f} ≥ {b['success']}", ours >= b["success"]),
        (f"{100 * (ours - metrics['bc_success_rate']):.1f} points above BC ≥ "
         f"{100 * b['over_bc']:.0f}", ours - metrics["bc_success_rate"] >= b["over_bc"]),
        (f"{100 * (ours - metrics['sac_success_rate']):.1f} points above SAC ≥ "
         f"{100 * b['over_sac']:.0f}", ours - metrics["sac_success_rate"] >= b["over_sac"]),
        (f"ours' safe mileage {metrics['world_model_safe_mileage_km']:.2f} km ≥ "
         f"{b['safe_mileage_km']} km",
         metrics["world_model_safe_mileage_km"] >= b["safe_mileage_km"]),
    ]  # fmt: skip


def _sections(text: str) -> dict[str, str]:
    """The ``<!-- bench:NAME -->`` sections of a Markdown file: NAME → body."""
    pattern = re.compile(r"<!-- bench:(\S+) -->\n(.*?)\n?<!-- /bench:\1 -->", re.S)
    return {m.group(1): m.group(2) for m in pattern.finditer(text)}


def _skeleton(st: ReportRunSettings, old: dict[str, str], runs: dict[str, Any]) -> str:
    """index.md: the parts' headings, prose, figures and commands, with each benchmark's
    section (this run's, or the last report's for a part not run now)."""
    out = [
        "# limitrace: the paper's evaluation",
        "",
        "Generated by `limitrace report` (`benchmarks/paper.py`). Each figure names the "
        "command that regenerates it alone; `limitrace report --parts NAME` regenerates a "
        "part of this page.",
        "",
    ]
    for p in PARTS:
        if p.name not in runs and not any(old.get(n, "").strip() for n in p.sections):
            continue  # never run into this folder: no empty heading, no missing figure
        out += [f"## {p.title}", "", p.prose, ""]
        for file, caption in p.figures:
            again = f"`{p.command(st)} --plots DIR`, or `limitrace report --parts {p.name}`"
            out += [f"![{caption}](img/{file})", "", f"*{caption}.* Regenerate: {again}.", ""]
        bars = runs.get(p.name, {}).get("bars") or _old_bars(old, p.name)
        for name in p.sections:
            body = old.get(name, "").strip()
            out += [f"<!-- bench:{name} -->", body, f"<!-- /bench:{name} -->", ""]
        if bars:
            out += [f"<!-- bars:{p.name} -->", "Bars:", ""]
            out += [f"- {'met' if ok else '**missed**'}: {what}" for what, ok in bars]
            out += [f"<!-- /bars:{p.name} -->", ""]
    return "\n".join(out)


def _old_bars(old_text: dict[str, str], name: str) -> list[tuple[str, bool]]:
    body = old_text.get(f"__bars_{name}", "")
    out = []
    for line in body.splitlines():
        m = re.match(r"- (met|\*\*missed\*\*): (.*)", line)
        if m:
            out.append((m.group(2), m.group(1) == "met"))
    return out


def _read_old(path: Path) -> dict[str, str]:
    if not path.is_file():
        return {}
    text = path.read_text()
    old = _sections(text)
    pattern = re.compile(r"<!-- bars:(\S+) -->\n(.*?)\n<!-- /bars:\1 -->", re.S)
    old.update({f"__bars_{m.group(1)}": m.group(2) for m in pattern.finditer(text)})
    return old


def _git(*a: str) -> str:
    try:
        done = subprocess.run(["git", *a], cwd=ROOT, capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return done.stdout.strip()


def _commit() -> str:
    """HEAD's short hash, with ``+`` if tracked files differ from it (taken before the
    report writes its own files)."""
    dirty = _git("status", "--porcelain", "--untracked-files=no")
    return _git("rev-parse", "--short", "HEAD") + ("+" if dirty else "")


def _record(out: Path, runs: dict[str, Any], commit: str) -> dict[str, Any]:
    """``data/report_runs.json``: per part, when it was last computed, at which commit, its
    wall time and exit, merged with what earlier runs recorded."""
    path = out / "data" / "report_runs.json"
    log = json.loads(path.read_text()) if path.is_file() else {}
    when = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    for name, r in runs.items():
        log[name] = {"when": when, "commit": commit, "wall_s": round(r["wall_s"], 1),
                     "exit": r["rc"]}  # fmt: skip
    path.write_text(json.dumps(log, indent=1, sort_keys=True) + "\n")
    return dict(log)


def _provenance(st: ReportRunSettings, log: dict[str, Any], total_s: float) -> str:
    rows = [
        "| part | last run | commit | wall of that run [s] | benchmark's exit |",
        "|---|---|---|---|---|",
        *(f"| {n} | {r['when']} | `{r['commit']}` | {r['wall_s']:.0f} | {r['exit']} |"
          for n, r in sorted(log.items())),
    ]  # fmt: skip
    return "\n".join(
        [
            "## How this report was made",
            "",
            f"This run: `limitrace report --parts {' '.join(st.parts)}` on {platform.machine()} "
            f"with {os.cpu_count()} CPUs, engine `{st.engine}` with {st.workers} workers, "
            f"{total_s:.0f} s. Trials and per-circuit results cached under `{st.runs}/` are "
            "reused, not rerun (what a run from nothing costs: `docs/scaling.md`); a `+` "
            "after a commit marks uncommitted changes.",
            "",
            *rows,
            "",
        ]
    )


def _html(markdown_text: str) -> str:
    import markdown

    body = markdown.markdown(markdown_text, extensions=["tables", "fenced_code"])
    return (
        "<!doctype html>\n<html lang='en'><head><meta charset='utf-8'>"
        "<title>limitrace: the paper's evaluation</title>"
        "<style>body{font-family:system-ui,sans-serif;max-width:72rem;margin:2rem auto;"
        "padding:0 1rem;line-height:1.45}img{max-width:100%;border:1px solid #ddd}"
        "table{border-collapse:collapse;font-size:.85rem;margin:1rem 0}"
        "td,th{border:1px solid #ccc;padding:.2rem .5rem}code{background:#f4f4f4}</style>"
        f"</head><body>\n{body}\n</body></html>\n"
    )


def _run_part(p: Part, st: ReportRunSettings, out: Path) -> dict[str, Any]:
    """Run one benchmark into the report's folder; its wall time, exit code and bars."""
    import importlib

    mod = importlib.import_module(p.module)
    parser = argparse.ArgumentParser(prog=p.command(st))
    mod.add_arguments(parser)
    t0 = time.perf_counter()
    rc = int(mod.main(parser.parse_args(p.args(st, out))) or 0)
    run: dict[str, Any] = {"wall_s": time.perf_counter() - t0, "rc": rc}
    data = out / "data" / f"{p.name}.json"
    if p.name == "fig3d" and data.is_file():
        run["bars"] = fig3d_bars(json.loads(data.read_text()))
    elif p.name == "fig4c" and data.is_file():
        m = json.loads(data.read_text())
        run["bars"] = [
            ("without adaptation the car spins", m.get("none_spin") == 1.0),
            ("with the synergistic mechanism it does not", m.get("synergistic_spin") == 0.0),
        ]
    elif p.name == "fig5e":
        run["bars"] = [(f"every bar of `{p.command(st)}` (listed above)", rc == 0)]
    elif p.name == "fig5abc" and rc == 0:
        from services.train.refine import run_bars

        run["bars"] = run_bars(Path(st.runs) / "refine")
    return run


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_settings_args(p, ReportRunSettings)


def main(args: argparse.Namespace) -> int:
    st = settings_from_args(ReportRunSettings, args)
    out = Path(st.out)
    (out / "img").mkdir(parents=True, exist_ok=True)
    (out / "data").mkdir(parents=True, exist_ok=True)
    md = out / "index.md"
    commit = _commit()
    runs: dict[str, Any] = {}
    t0 = time.perf_counter()
    todo = [p for p in PARTS if p.name in st.parts]
    for i, p in enumerate(todo, start=1):
        print(f"\n=== [{i}/{len(todo)}] {p.title} ({time.perf_counter() - t0:.0f} s so far)")
        runs[p.name] = {"wall_s": 0.0, "rc": "running"}  # its heading and section markers
        md.write_text(_skeleton(st, _read_old(md), runs))
        try:
            runs[p.name] = _run_part(p, st, out)
        except Exception as exc:  # one benchmark's failure must not lose the others' parts
            traceback.print_exc()
            runs[p.name] = {"wall_s": 0.0, "rc": f"error: {type(exc).__name__}",
                            "bars": [(f"the benchmark ran ({exc})", False)]}  # fmt: skip
        # the benchmark filled its sections in index.md; keep them and add the bars
        md.write_text(_skeleton(st, _read_old(md), runs))
    total = time.perf_counter() - t0
    text = md.read_text().rstrip() + "\n\n" + _provenance(st, _record(out, runs, commit), total)
    md.write_text(text + "\n")
    (out / "index.html").write_text(_html(text))
    print(f"\nwrote {md} and {out / 'index.html'} in {total:.0f} s")
    missed = [(n, w) for n, r in runs.items() for w, ok in r.get("bars", []) if not ok]
    for n, w in missed:
        print(f"missed ({n}): {w}")
    return 1 if missed else 0


if __name__ == "__main__":
    from benchmarks.report import script

    sys.exit(script(add_arguments, main, __doc__))
