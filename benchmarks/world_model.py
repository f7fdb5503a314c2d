"""``limitrace bench world-model``: the trained world model on held-out episodes (S4, S5.4).

* ego dynamics: multi-step RMSE of vx, vy, r, a_x, a_y (eq. supp_ego_rmse) over 0.5 s and
  1 s, with the residual and with the backbone alone;
* interaction: ADE / FDE over 3 s (S3.1) of the opponents within 100 m, against constant
  velocity in Frenet coordinates;
* rollout time of 36 candidates × 30 steps with 4 opponents from held-out world states:
  in-process, through the ``wm/rollout`` Zenoh queryable of a ``world_model`` process, and
  through its HTTP ``POST /v1/rollout``.

Writes ``docs/world_model.md`` (section ``world_model``) and, with ``--plots``, Fig. 2b-like
prediction traces and the ADE distributions.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.report import (
    PlotReportSettings,
    format_table,
    progress_bar,
    update_doc_section,
    write_json,
)
from racing.track import DEFAULT_TRACK
from services.fleet.observe import free_port
from services.harness.synthetic import candidate_set
from services.runtime.settings import add_settings_args, settings_from_args

__all__ = ["WorldModelBenchSettings", "add_arguments", "bench_states", "main"]


@dataclass(frozen=True)
class WorldModelBenchSettings(PlotReportSettings):
    models: str = "models/world_model"  # bundle folder
    test: str = "data/world_model/test"  # held-out episodes
    n_rollouts: int = 300  # timed rollouts per path
    port: int = 7461  # Zenoh router port of the bench
    seed: int = 0  # seed of the sampled states

    def __post_init__(self) -> None:
        if self.n_rollouts < 1:
            raise ValueError(f"--n-rollouts must be >= 1, not {self.n_rollouts}")
        if not 0 < self.port < 65536:
            raise ValueError(f"--port must be in 1..65535, not {self.port}")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_settings_args(p, WorldModelBenchSettings)


def bench_states(episodes: list[Any], h: int, dt: float, n: int, seed: int) -> list[Any]:
    """Held-out world states with four opponents: WorldState, the episode's track name."""
    from racing.world_model import WORLD_HZ, WorldState, ego_sequence
    from racing.world_model.dataset import world_accelerations

    rng = np.random.default_rng(seed)
    pool = []
    for ep in episodes:
        present = ep.world[:, 1:, 4] > 0.5
        if present.sum(axis=1).max() < 4:
            continue
        states, controls = ego_sequence(ep, dt)
        accel = world_accelerations(ep.world)[:, 1:]
        step = round(1.0 / (WORLD_HZ * dt))
        for k in range(h, min(states.shape[0], ep.world.shape[0] * step) - 1, step):
            row = ep.world[k // step]
            if int(present[k // step].sum()) == 4:
                pool.append(
                    (ep, states[k - h + 1 : k + 1], controls[k - h : k], row, accel[k // step])
                )
    if not pool:
        raise ValueError("no held-out world state with four opponents")
    picks = rng.choice(len(pool), size=min(n, len(pool)), replace=len(pool) < n)
    out = []
    for i in picks:
        ep, xh, uh, row, a = pool[int(i)]
        opp = row[1:, :4]
        w = WorldState(xh, uh, (float(row[0, 0]), float(row[0, 1])), opp, np.arange(1, 5), a)
        out.append((w, ep.meta.get("track", DEFAULT_TRACK)))
    return out


def _percentiles(ms: list[float]) -> dict[str, float]:
    a = np.asarray(ms)
    return {
        "p50": float(np.percentile(a, 50)),
        "p95": float(np.percentile(a, 95)),
        "max": float(a.max()),
    }


def _ego_msg(w: Any) -> Any:
    from schemas import EgoState

    x = w.x
    return EgoState(
        x=x[0],
        y=x[1],
        psi=x[2],
        vx=x[3],
        vy=x[4],
        r=x[5],
        s=w.ego_frenet[0],
        l=w.ego_frenet[1],
        cov=np.zeros((6, 6)),
    )


def _service_paths(
    states: list[Any], track: Any, models: str, st: WorldModelBenchSettings
) -> dict[str, list[float]]:
    """Time wm/rollout and POST /v1/rollout of a world_model process."""
    import zenoh

    from racing.world_model import objects_from_opponents
    from schemas import RolloutReply, RolloutRequest, decode, encode, key
    from services.runtime import ZenohSettings, zenoh_config

    endpoint = f"tcp/127.0.0.1:{st.port}"
    http_port = free_port()
    router = zenoh.open(zenoh_config(ZenohSettings(mode="router", listen=(endpoint,))))
    session = zenoh.open(zenoh_config(ZenohSettings(connect=(endpoint,))))
    log = tempfile.NamedTemporaryFile(  # noqa: SIM115 - kept for the reader after the run
        prefix="bench_world_model_", suffix=".log", delete=False
    )
    env = {**os.environ, "LIMITRACE_ZENOH_CONNECT": endpoint}
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services",
            "run",
            "world_model",
            "--models",
            models,
            "--http-port",
            str(http_port),
            "--http-host",
            "127.0.0.1",
            # back-to-back timed rollouts: the per-address rate limit (10/s) would answer 429
            "--http-post-hz",
            "1000",
            "--http-post-burst",
            "1000",
            "--track-timeout-s",
            "0.2",
        ],
        stdout=log,
        stderr=subprocess.STDOUT,
        env=env,
    )
    times: dict[str, list[float]] = {"zenoh": [], "http": []}
    try:
        reqs = []
        for w, _ in states:
            ego = _ego_msg(w)
            cands = candidate_set(w.ego_frenet[0], w.ego_frenet[1], float(w.x[3]))
            reqs.append(
                (
                    RolloutRequest(
                        ego=ego,
                        objects=objects_from_opponents(w.opponents, w.ids, ego, track),
                        candidates=cands,
                    ),
                    w,
                    cands,
                )
            )
        k_rollout = key("wm/rollout")
        t_end = time.monotonic() + 60.0
        while time.monotonic() < t_end:  # wait until the service answers
            ok = [
                r
                for r in session.get(k_rollout, payload=encode(reqs[0][0]), timeout=2.0)
                if r.ok is not None
            ]
            if ok:
                break
            if proc.poll() is not None:
                raise RuntimeError(f"world_model exited early; see {log.name}")
            time.sleep(0.5)
        else:
            raise RuntimeError(f"world_model did not answer wm/rollout; see {log.name}")
        for i, (req, _, _) in enumerate(reqs):
            payload = encode(req)
            t0 = time.perf_counter()
            got = None
            for r in session.get(k_rollout, payload=payload, timeout=5.0):
                got = r
                break  # the first reply, as a node's query takes it
            if got is None or got.ok is None:
                raise RuntimeError(f"wm/rollout failed: {got.err if got else 'no reply'}")
            decode(bytes(got.ok.payload.to_bytes()), RolloutReply)
            times["zenoh"].append((time.perf_counter() - t0) * 1e3)
            progress_bar(i + 1, 2 * len(reqs), f"service rollouts: zenoh {i + 1}/{len(reqs)}")
        url = f"http://127.0.0.1:{http_port}/v1/rollout"
        for i, (_, w, cands) in enumerate(reqs):
            body = json.dumps(
                {
                    "candidates": cands.tolist(),
                    "ego": {
                        "x": w.x[0],
                        "y": w.x[1],
                        "psi": w.x[2],
                        "vx": w.x[3],
                        "vy": w.x[4],
                        "r": w.x[5],
                        "s": w.ego_frenet[0],
                        "l": w.ego_frenet[1],
                    },
                    "opponents": [
                        {"id": int(j), "s": o[0], "l": o[1], "v_s": o[2], "v_l": o[3]}
                        for j, o in zip(w.ids, w.opponents.tolist(), strict=True)
                    ],
                }
            ).encode()
            rq = urllib.request.Request(
                url, data=body, headers={"content-type": "application/json"}
            )
            t0 = time.perf_counter()
            with urllib.request.urlopen(rq, timeout=10) as resp:
                json.loads(resp.read())
            times["http"].append((time.perf_counter() - t0) * 1e3)
            progress_bar(
                len(reqs) + i + 1, 2 * len(reqs), f"service rollouts: http {i + 1}/{len(reqs)}"
            )
        print()
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
        session.close()
        router.close()
    return times


def _plots(folder: Path, model: Any, backbone: Any, episodes: list[Any], imodel: Any) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch

    from racing.world_model import ego_sequence
    from racing.world_model import interaction as inter

    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    dt = model.settings.dt
    ep = max(episodes, key=lambda e: e.ego.shape[0])
    S, U = ego_sequence(ep, dt)
    h, H = model.h, round(1.0 / dt)
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    names = ("vx [m/s]", "vy [m/s]", "r [rad/s]")
    t = np.arange(S.shape[0]) * dt
    for ax, j, name in zip(axes, (3, 4, 5), names, strict=True):
        ax.plot(t, S[:, j], "k-", lw=1.2, label="simulator (truth)")
        ax.set_ylabel(name)
    with torch.no_grad():
        for k0 in range(h, S.shape[0] - H, H):
            xh = torch.as_tensor(S[None, k0 - h + 1 : k0 + 1])
            uh = torch.as_tensor(U[None, k0 - h : k0])
            uf = torch.as_tensor(U[None, k0 : k0 + H])
            for m, style, lab in (
                (model, "C0-", "with residual"),
                (backbone, "C3--", "backbone only"),
            ):
                P = m.rollout(
                    xh.to(next(m.parameters()).dtype),
                    uh.to(next(m.parameters()).dtype),
                    uf.to(next(m.parameters()).dtype),
                    dt,
                )[0].numpy()
                tt = t[k0 + 1 : k0 + 1 + H]
                for ax, j in zip(axes, (3, 4, 5), strict=True):
                    ax.plot(tt, P[:, j], style, lw=1.0, label=lab if k0 == h and j == 3 else None)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(
        f"1 s open-loop predictions on held-out episode {ep.meta.get('seed')} (cf. Fig. 2b)"
    )
    fig.tight_layout()
    p1 = out / "world_model_ego.png"
    fig.savefig(p1, dpi=110)
    plt.close(fig)

    errs = inter.displacement_errors(imodel, episodes)
    ade, ade_cv = errs.ade, errs.ade_cv
    fig, ax = plt.subplots(figsize=(7, 4))
    bins = np.linspace(0, max(np.percentile(ade_cv, 99), 1e-3), 40)
    ax.hist(ade_cv, bins=bins, alpha=0.6, label=f"constant velocity (mean {np.mean(ade_cv):.2f} m)")
    ax.hist(ade, bins=bins, alpha=0.6, label=f"interaction model (mean {np.mean(ade):.2f} m)")
    ax.set_xlabel("ADE over 3 s [m]")
    ax.set_ylabel("opponent trajectories")
    ax.legend()
    fig.tight_layout()
    p2 = out / "world_model_ade.png"
    fig.savefig(p2, dpi=110)
    plt.close(fig)
    return [str(p1), str(p2)]


def main(args: argparse.Namespace) -> int:
    import torch

    from racing.track import load_track
    from racing.world_model import dynamics as dyn
    from racing.world_model import ego_sequence, load_bundle, load_episodes
    from racing.world_model import interaction as inter
    from services.nodes.world_model.node import WorldModelCore

    st = settings_from_args(WorldModelBenchSettings, args)
    torch.set_num_threads(1)
    from services.train.record import TEST_SEEDS, ensure_recorded

    try:
        bundle = load_bundle(st.models)
        ensure_recorded(st.test, TEST_SEEDS)  # a fresh clone has no held-out episodes yet
        episodes = load_episodes(st.test)
    except (FileNotFoundError, ValueError) as exc:
        print(f"limitrace bench world-model: {exc}")
        return 2
    model = bundle.dynamics
    backbone = dyn.load(Path(st.models) / "ego_dynamics_backbone.pt").model
    dt = model.settings.dt
    seqs = [ego_sequence(ep, dt) for ep in episodes]
    metrics: dict[str, float] = {}
    rmse_rows = []
    for name, m in (("", model), ("_backbone", backbone)):
        for horizon_s in (0.5, 1.0):
            r = dyn.evaluate_rmse(m, seqs, horizon=round(horizon_s / dt))
            tag = "" if horizon_s == 0.5 else "_1s"
            metrics.update(
                {
                    f"rmse_vx_mps{name}{tag}": r.vx,
                    f"rmse_vy_mps{name}{tag}": r.vy,
                    f"rmse_r_radps{name}{tag}": r.r,
                    f"rmse_ax_mps2{name}{tag}": r.a_x,
                    f"rmse_ay_mps2{name}{tag}": r.a_y,
                }
            )
            rmse_rows.append(
                [
                    ("with residual" if not name else "backbone only"),
                    f"{horizon_s:g} s",
                    r.vx,
                    r.vy,
                    r.r,
                    r.a_x,
                    r.a_y,
                ]
            )
    im = inter.evaluate(bundle.interaction, episodes)
    metrics.update(
        {
            "ade_mean_m": im.ade_mean_m,
            "ade_median_m": im.ade_median_m,
            "fde_mean_m": im.fde_mean_m,
            "fde_median_m": im.fde_median_m,
            "ade_cv_baseline_m": im.ade_cv_mean_m,
            "ade_cv_baseline_median_m": im.ade_cv_median_m,
            "fde_cv_baseline_m": im.fde_cv_mean_m,
            "fde_cv_baseline_median_m": im.fde_cv_median_m,
            "interaction_samples": im.n_samples,
        }
    )

    # ---- rollout timings
    states = bench_states(episodes, model.h, dt, st.n_rollouts, st.seed)
    track = load_track(states[0][1])
    core = WorldModelCore(bundle, track)
    env = core.envelope()
    local = []
    for i, (w, _) in enumerate(states):
        c = candidate_set(w.ego_frenet[0], w.ego_frenet[1], float(w.x[3]))
        t0 = time.perf_counter()
        core.model.rollout(w, c, env, 0.1)
        local.append((time.perf_counter() - t0) * 1e3)
        progress_bar(i + 1, len(states), f"in-process rollouts {i + 1}/{len(states)}")
    print()
    service = _service_paths(states, track, st.models, st)
    for name, ms in (
        ("rollout", local),
        ("rollout_zenoh", service["zenoh"]),
        ("rollout_http", service["http"]),
    ):
        p = _percentiles(ms)
        metrics.update(
            {f"{name}_p50_ms": p["p50"], f"{name}_p95_ms": p["p95"], f"{name}_max_ms": p["max"]}
        )

    meta = bundle.metadata
    table_rmse = format_table(
        ["model", "horizon", "vx [m/s]", "vy [m/s]", "r [rad/s]", "a_x [m/s²]", "a_y [m/s²]"],
        [*rmse_rows, ["paper (Fig. 2b)", "", 0.197, 0.099, 0.042, 1.514, 1.983]],
    )
    table_int = format_table(
        ["predictor", "ADE mean [m]", "ADE median [m]", "FDE mean [m]", "FDE median [m]"],
        [
            ["interaction model", im.ade_mean_m, im.ade_median_m, im.fde_mean_m, im.fde_median_m],
            [
                "constant velocity",
                im.ade_cv_mean_m,
                im.ade_cv_median_m,
                im.fde_cv_mean_m,
                im.fde_cv_median_m,
            ],
            ["paper (bar)", 1.58, "", 2.55, ""],
        ],
    )
    table_t = format_table(
        ["path", "p50 [ms]", "p95 [ms]", "max [ms]", "budget p95 [ms]"],
        [
            [
                "in-process",
                metrics["rollout_p50_ms"],
                metrics["rollout_p95_ms"],
                metrics["rollout_max_ms"],
                15,
            ],
            [
                "Zenoh wm/rollout",
                metrics["rollout_zenoh_p50_ms"],
                metrics["rollout_zenoh_p95_ms"],
                metrics["rollout_zenoh_max_ms"],
                25,
            ],
            [
                "HTTP POST /v1/rollout",
                metrics["rollout_http_p50_ms"],
                metrics["rollout_http_p95_ms"],
                metrics["rollout_http_max_ms"],
                50,
            ],
        ],
    )
    text = "\n\n".join(
        [
            f"Model `{bundle.version}` (trained by `{meta.get('command', '?')}`, "
            f"{meta.get('total_train_s', math.nan):.0f} s), held-out data `{st.test}` "
            f"({len(episodes)} episodes). Command: `limitrace bench world-model"
            f"{f' --plots {st.plots}' if st.plots else ''} --doc {st.doc}`.",
            "**Ego dynamics**, multi-step RMSE (eq. supp_ego_rmse) of recursive open-loop "
            f"predictions from every held-out sample (step {dt:g} s):\n\n{table_rmse}",
            f"**Interaction**, {im.n_samples} opponent trajectories of {im.horizon_s:g} s "
            f"(opponents within 100 m of the ego):\n\n{table_int}",
            f"**Rollout time**, 36 candidates × 30 steps of 0.1 s with 4 opponents, "
            f"{len(states)} held-out world states per path:\n\n{table_t}",
        ]
    )
    print(text)
    if st.plots:
        for p in _plots(st.plots, model, backbone, episodes, bundle.interaction):
            print(f"wrote {p}")
    if st.doc:
        update_doc_section(st.doc, "world_model", text)
    if st.json:
        write_json(st.json, metrics)
    return 0


if __name__ == "__main__":
    from benchmarks.report import script

    sys.exit(script(add_arguments, main, __doc__))
