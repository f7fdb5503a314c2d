"""``limitrace bench recording``: is a fleet recording as good to train on as the npz recorder?

The ego-dynamics model (S4.1, eq. supp_s7_update_dyn) is trained twice with the same
settings and seed:

* on the episodes of MCAP recordings of the fleet (``--from``; ``LIMITRACE_RECORD=1 make
  up``), through :func:`services.recording.dataset.episodes_from_recordings`;
* on as many seconds of driving from ``limitrace record`` (LocalBus, the controller on
  randomised racing lines; the first seeds of the default training set, recorded into
  ``--npz`` if absent).

Both are measured on the same held-out npz episodes (``--test``, the default held-out set):
the multi-step RMSE per channel (vx, vy, r, a_x, a_y) over 0.5 s and 1 s. The ratio of the
two is the figure. The fleet drives differently (the planner racing opponents), so a ratio
near 1 says the data path loses nothing. It does not say the two data sets are the same.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from benchmarks.report import (
    ReportSettings,
    format_table,
    progress_bar,
    script,
    update_doc_section,
    write_json,
)
from services.runtime.settings import add_settings_args, settings_from_args

__all__ = ["RecordingBenchSettings", "add_arguments", "main"]

CHANNELS = ("vx", "vy", "r", "a_x", "a_y")
EPISODE_S = 20.0  # [s] a scenario of `limitrace record`
HOLDOUT_EVERY = 5  # every 5th fleet episode is held out
MAX_NPZ = 400  # [-] npz episodes recorded at most to match the fleet's seconds


@dataclass(frozen=True)
class RecordingBenchSettings(ReportSettings):
    recordings: tuple[str, ...] = ("runs/recordings",)  # MCAP files or folders of the fleet
    npz: str = "runs/recording_bench/npz"  # npz episodes of equal duration (recorded if absent)
    test: str = "data/world_model/test"  # held-out npz episodes (recorded if absent)
    seed: int = 0  # training seed of both models
    epochs_scale: float = 1.0  # × the default epochs
    parts: tuple[str, ...] = ("replay", "training")  # what to measure
    replay_s: float = 60.0  # [s] of the first recording replayed into a dashboard
    replay_rate: float = 1.0  # × the recorded speed

    def __post_init__(self) -> None:
        if not self.recordings:
            raise ValueError("--recordings needs at least one MCAP file or folder")
        if not self.epochs_scale > 0:
            raise ValueError(f"--epochs-scale must be > 0, not {self.epochs_scale}")
        unknown = set(self.parts) - {"replay", "training"}
        if unknown or not self.parts:
            raise ValueError(f"--parts takes replay and/or training, not {sorted(unknown)}")
        if not (self.replay_s > 0 and self.replay_rate > 0):
            raise ValueError("--replay-s and --replay-rate must be > 0")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_settings_args(p, RecordingBenchSettings)


def _duration_s(episodes: list[Any]) -> float:
    return float(sum(ep.ego[-1, 0] - ep.ego[0, 0] for ep in episodes if len(ep.ego) > 1))


def _first_seconds(episodes: list[Any], seconds: float) -> list[Any]:
    """The first episodes that together hold at least ``seconds`` [s] of driving."""
    out, total = [], 0.0
    for ep in episodes:
        if total >= seconds:
            break
        out.append(ep)
        total += _duration_s([ep])
    return out


def _train(label: str, episodes: list[Any], held: dict[str, list[Any]], st: Any) -> dict[str, Any]:
    from racing.world_model import dynamics as dyn
    from racing.world_model import ego_sequence
    from services.train.world_model import epoch_bar

    t0 = time.perf_counter()
    model = dyn.EgoDynamicsModel(st)
    seqs = [ego_sequence(ep, st.dt) for ep in episodes]
    dyn.train_dynamics(model, seqs, st, progress=epoch_bar(f"ego dynamics ({label})", st.epochs))
    print()
    out: dict[str, Any] = {"train_s": time.perf_counter() - t0}
    for name, eps in held.items():
        seqs_h = [ego_sequence(ep, st.dt) for ep in eps]
        out[name] = {
            f"{h:g}s": asdict(dyn.evaluate_rmse(model, seqs_h, horizon=round(h / st.dt)))
            for h in (0.5, 1.0)
        }
    return out


def measure_replay(path: Path, seconds: float, rate: float) -> dict[str, Any]:
    """Replay the first ``seconds`` of ``path`` at ``rate`` into a dashboard process (and
    nothing else) and poll its ``/api/state`` at 20 Hz. Each answer's ego pose must be the
    recorded ``state/ego`` of its stamp, and its mode the recorded ``safety/mode`` in force
    at the answer's bus time; the lags are the answer's bus time minus those stamps."""
    import subprocess
    import threading

    import numpy as np
    import zenoh

    from schemas import EgoState, SafetyMode, decode
    from services.fleet.observe import free_port, stop_process, wait_listening
    from services.recording.files import read_recording
    from services.recording.replay import SessionPublisher, replay
    from services.runtime import ZenohSettings, zenoh_config

    ego: dict[float, tuple[float, float, float]] = {}
    modes: list[tuple[float, str]] = []
    for m in read_recording(path, topics=["state/ego", "safety/mode"]):
        if m.topic.endswith("state/ego"):
            e = decode(m.payload, EgoState)
            ego[e.header.stamp] = (e.x, e.y, e.psi)
        else:
            sm = decode(m.payload, SafetyMode)
            modes.append((sm.header.stamp, sm.mode.name))
    modes.sort()
    port, http, viser = free_port(), free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = zenoh.open(zenoh_config(ZenohSettings(mode="router", listen=(endpoint,))))
    cmd = [sys.executable, "-m", "services", "run", "dashboard", "--connect", endpoint,
           "--http-port", str(http), "--viser-port", str(viser)]  # fmt: skip
    dash = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    session = zenoh.open(zenoh_config(ZenohSettings(connect=(endpoint,))))
    publish = SessionPublisher(session)
    answers: list[dict[str, Any]] = []
    stop = threading.Event()
    try:
        wait_listening(http, dash)
        time.sleep(2.0)  # the dashboard's subscriptions reach the router

        def run() -> None:
            replay(
                str(path),
                publish,
                rate=rate,
                stop=stop,
                sleep=lambda d: stop.wait(d),
            )

        player = threading.Thread(target=run, daemon=True)
        player.start()
        answers = _poll(f"http://127.0.0.1:{http}/api/state", seconds / rate, "replay")
        stop.set()
        player.join(timeout=10)
    finally:
        stop.set()
        publish.close()
        session.close()
        stop_process(dash)  # type: ignore[arg-type]
        router.close()
    mode_t = np.array([t for t, _ in modes])
    pose_bad = mode_bad = 0
    for a in answers:
        e, md = a.get("ego"), a.get("mode")
        if e is None or md is None:
            continue
        want = ego.get(e["t"])
        if want is None or max(abs(e["x"] - want[0]), abs(e["y"] - want[1])) > 1e-6:
            pose_bad += 1
        i = int(np.searchsorted(mode_t, a["t"], side="right")) - 1
        # the mode in force at the answer's time, or the one just before it (in flight)
        in_force = {modes[k][1] for k in (i - 1, i) if k >= 0}
        if md["mode"] not in in_force:
            mode_bad += 1
    return {
        **_lags(answers),
        "pose_mismatches": pose_bad,
        "mode_mismatches": mode_bad,
        "seconds": seconds,
        "rate": rate,
    }


def _lags(answers: list[dict[str, Any]]) -> dict[str, float]:
    """The ego's and the mode's stamps behind each ``/api/state`` answer's bus time [ms]."""
    import numpy as np

    ego = [a["t"] - a["ego"]["t"] for a in answers if a.get("ego") and a.get("mode")]
    mode = [a["t"] - a["mode"]["t"] for a in answers if a.get("ego") and a.get("mode")]
    if not ego:
        return {"answers": 0}
    return {
        "answers": len(ego),
        "ego_lag_p50_ms": 1e3 * float(np.percentile(ego, 50)),
        "ego_lag_p99_ms": 1e3 * float(np.percentile(ego, 99)),
        "ego_lag_max_ms": 1e3 * max(ego),
        "mode_lag_max_ms": 1e3 * max(mode),
    }


def _poll(url: str, seconds: float, label: str) -> list[dict[str, Any]]:
    """``/api/state`` at 20 Hz for ``seconds`` of wall time."""
    import httpx

    answers: list[dict[str, Any]] = []
    t0 = time.monotonic()
    with httpx.Client(timeout=2.0) as client:
        while (done := time.monotonic() - t0) < seconds:
            r = client.get(url)
            if r.status_code == 200:
                answers.append(r.json())
            progress_bar(done, seconds, f"{label} {done:4.0f}/{seconds:.0f} s")
            time.sleep(0.05)
    print()
    return answers


def measure_live(seconds: float, warmup_s: float = 30.0) -> dict[str, float]:
    """The same ``/api/state`` lags on the live compose fleet (``limitrace up``), for
    comparison with a replay: what the dashboard shows while the car races."""
    import os
    import secrets
    import subprocess

    import httpx

    from services.fleet.observe import free_port, stop_process, wait_listening

    port, dash = free_port(), free_port()
    env = {
        **os.environ,
        "LIMITRACE_TOKEN": secrets.token_urlsafe(12),
        "LIMITRACE_DASHBOARD_PORT": str(dash),
    }
    cmd = [sys.executable, "-m", "services", "up", "--router-port", str(port)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, env=env)
    url = f"http://127.0.0.1:{dash}/api/state"
    try:
        wait_listening(port, proc)
        deadline = time.monotonic() + 240.0
        while time.monotonic() < deadline:  # racing: an ego and a mode on the page
            try:
                a = httpx.get(url, timeout=1.0).json()
                if a.get("ego") and a.get("mode") and a["ego"]["vx"] > 5.0:
                    break
            except (httpx.HTTPError, ValueError):
                pass
            time.sleep(0.5)
        else:
            raise RuntimeError("the fleet did not start racing within 240 s")
        time.sleep(warmup_s)
        answers = _poll(url, seconds, "the live fleet's dashboard")
    finally:
        stop_process(proc)  # type: ignore[arg-type]
    return _lags(answers)


def _replay_part(st: RecordingBenchSettings, path: Path) -> tuple[str, dict[str, float]]:
    r = measure_replay(path, st.replay_s, st.replay_rate)
    live = measure_live(st.replay_s)
    lag = "ego stamp behind the bus time p50 / p99 / max [ms]"
    rows = [
        ["/api/state answers with an ego and a mode", r["answers"]],
        ["ego pose not the recorded state/ego of its stamp", r["pose_mismatches"]],
        ["mode not the recorded safety/mode of that time", r["mode_mismatches"]],
        [lag,
         f"{r['ego_lag_p50_ms']:.1f} / {r['ego_lag_p99_ms']:.1f} / {r['ego_lag_max_ms']:.1f}"],
        ["mode stamp behind the bus time, max [ms]", f"{r['mode_lag_max_ms']:.1f}"],
        [f"the live fleet's dashboard ({live.get('answers', 0)} answers): {lag}",
         f"{live.get('ego_lag_p50_ms', math.nan):.1f} / {live.get('ego_lag_p99_ms', math.nan):.1f}"
         f" / {live.get('ego_lag_max_ms', math.nan):.1f}"],
        ["the live fleet's dashboard: mode stamp behind the bus time, max [ms]",
         f"{live.get('mode_lag_max_ms', math.nan):.1f}"],
    ]  # fmt: skip
    text = (
        f"The first {st.replay_s:g} s of `{path.name}` replayed at {st.replay_rate:g}× into a "
        "dashboard process alone, `/api/state` polled at 20 Hz (times are simulated):\n\n"
        + format_table(["figure", "value"], rows)
    )
    text += (
        "\n\nThe live rows: the compose fleet through `limitrace up`, 30 s after it started "
        f"racing, its dashboard polled the same way for {st.replay_s:g} s."
    )
    return text, {
        **{f"replay_{k}": v for k, v in r.items()},
        **{f"live_{k}": v for k, v in live.items()},
    }


def _training_part(st: RecordingBenchSettings) -> tuple[str, dict[str, float]]:
    from racing.world_model import dynamics as dyn
    from racing.world_model import load_episodes
    from services.recording.dataset import episodes_from_recordings
    from services.train.record import TEST_SEEDS, TRAIN_SEEDS, ensure_recorded

    episodes = episodes_from_recordings(st.recordings)
    fleet = [ep for i, ep in enumerate(episodes) if i % HOLDOUT_EVERY != HOLDOUT_EVERY - 1]
    fleet_test = [ep for i, ep in enumerate(episodes) if i % HOLDOUT_EVERY == HOLDOUT_EVERY - 1]
    seconds = _duration_s(fleet)
    # as many seconds of npz driving: its episodes end early too (a boundary, a collision)
    n_npz = max(1, math.ceil(seconds / EPISODE_S))
    while True:
        ensure_recorded(st.npz, (TRAIN_SEEDS[0], n_npz))
        npz = load_episodes(st.npz)
        if _duration_s(npz) >= seconds or n_npz >= MAX_NPZ:
            break
        n_npz = min(MAX_NPZ, math.ceil(n_npz * 1.3 * seconds / max(_duration_s(npz), 1.0)))
        (Path(st.npz) / "manifest.json").unlink()  # record the missing episodes too
    npz = _first_seconds(npz, seconds)
    ensure_recorded(st.test, TEST_SEEDS)
    test = load_episodes(st.test)
    base = dyn.DynamicsSettings(seed=st.seed)
    base = replace(base, epochs=max(1, round(base.epochs * st.epochs_scale)))
    print(
        f"{len(fleet)} fleet episodes ({seconds:.0f} s) against {len(npz)} npz episodes "
        f"({_duration_s(npz):.0f} s); held out: {len(test)} npz and {len(fleet_test)} fleet "
        "episodes"
    )
    held = {"npz": test, "fleet": fleet_test}
    res = {
        "fleet": _train("fleet recordings", fleet, held, base),
        "npz": _train("npz recorder", npz, held, base),
    }
    rows: list[list[Any]] = []
    metrics: dict[str, float] = {}
    for held_name in ("npz", "fleet"):
        for horizon in ("0.5s", "1s"):
            a, b = res["fleet"][held_name][horizon], res["npz"][held_name][horizon]
            ratios = [a[c] / b[c] for c in CHANNELS]
            tag = f"{held_name}_{horizon}"
            for c, r in zip(CHANNELS, ratios, strict=True):
                metrics[f"rmse_{c}_{tag}_ratio"] = r
            metrics[f"rmse_{tag}_ratio_mean"] = sum(ratios) / len(ratios)
            metrics[f"rmse_{tag}_ratio_max"] = max(ratios)
            for name, r in (("fleet recordings (MCAP)", a), ("npz recorder", b)):
                rows.append([held_name, horizon, name, *(r[c] for c in CHANNELS)])
            rows.append([held_name, horizon, "ratio MCAP / npz", *ratios])
    metrics.update(
        fleet_episodes=len(fleet),
        fleet_seconds=seconds,
        npz_episodes=len(npz),
        npz_seconds=_duration_s(npz),
    )
    table = format_table(
        ["held out", "horizon", "trained on", "vx [m/s]", "vy [m/s]", "r [rad/s]",
         "a_x [m/s²]", "a_y [m/s²]"],
        rows,
    )  # fmt: skip
    text = (
        f"The ego-dynamics model trained on {len(fleet)} fleet episodes ({seconds:.0f} s of "
        f"driving) and on the first {len(npz)} episodes of the npz recorder "
        f"({_duration_s(npz):.0f} s), the same settings and seed ({base.epochs} epochs); "
        f"multi-step RMSE on {len(test)} held-out npz episodes (the default held-out set) and "
        f"on {len(fleet_test)} held-out fleet episodes (every {HOLDOUT_EVERY}th of the "
        f"recordings, not trained on):\n\n{table}"
    )
    return text, metrics


def main(args: argparse.Namespace) -> int:
    from services.recording.files import RecordingError, recording_files

    st = settings_from_args(RecordingBenchSettings, args)
    files = recording_files(st.recordings)
    if not files:
        print(f"limitrace bench recording: no .mcap in {list(st.recordings)}", file=sys.stderr)
        return 2
    texts: dict[str, str] = {}
    metrics: dict[str, float] = {}
    try:
        if "replay" in st.parts:
            texts["replay"], m = _replay_part(st, files[0])
            metrics.update(m)
        if "training" in st.parts:
            texts["training"], m = _training_part(st)
            metrics.update(m)
    except (FileNotFoundError, RecordingError) as exc:
        print(f"limitrace bench recording: {exc}", file=sys.stderr)
        return 2
    print("\n\n".join(texts.values()))
    if st.json:
        write_json(st.json, metrics)
    if st.doc:
        titles = {"replay": "Replay into a dashboard", "training": "Training on recordings"}
        for part, text in texts.items():
            update_doc_section(
                st.doc,
                f"recording_{part}",
                f"## {titles[part]}, measured\n\n"
                f"`limitrace bench recording --recordings {' '.join(st.recordings)} "
                f"--parts {part}`.\n\n{text}\n",
            )
    return 0


if __name__ == "__main__":
    sys.exit(script(add_arguments, main, __doc__))
