"""``limitrace bench recording``: does a replay reproduce the run, and is a fleet recording as
good to train on as the npz recorder?

Three parts (``--parts``):

* ``replay``: the first ``--replay-s`` of a recording replayed into a dashboard process
  alone; its ``/api/state`` (ego pose, mode) against the recorded messages, and the same
  lags on the live fleet's dashboard;
* ``data_path``: the npz recorder's protocol (``limitrace record``: seeded scenarios, the
  controller on each seed's randomised racing line) driven by the fleet's own processes
  over Zenoh and written by the ``recorder`` service (:func:`record_fleet_protocol`), against
  the same scenarios from ``limitrace record`` on LocalBus. Same driving, two data paths;
* ``racing``: the racing fleet's own recordings (``--recordings``, ``LIMITRACE_RECORD=1
  make up``) against as many seconds of the npz recorder. Different driving: this measures
  what the fleet's data teach, not the data path.

In both training parts the ego-dynamics model (S4.1, eq. supp_s7_update_dyn) is trained on
each data set with the same settings, ``--train-seeds`` times (one training seed's RMSE
moves by about ±5 %), and measured on the held-out npz episodes (``--test``, the default
held-out set): the mean multi-step RMSE per channel (vx, vy, r, a_x, a_y) over 0.5 s and
1 s, and the ratio of the means.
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
PARTS = {
    "replay": "Replay into a dashboard",
    "data_path": "Training on recordings: the npz protocol driven by the fleet",
    "racing": "Training on recordings of the racing fleet",
}


@dataclass(frozen=True)
class RecordingBenchSettings(ReportSettings):
    recordings: tuple[str, ...] = ("runs/recordings",)  # MCAP files or folders of the fleet
    npz: str = "runs/recording_bench/npz"  # npz episodes of equal duration (recorded if absent)
    test: str = "data/world_model/test"  # held-out npz episodes (recorded if absent)
    seed: int = 0  # first training seed of both models
    epochs_scale: float = 1.0  # × the default epochs
    parts: tuple[str, ...] = ("replay", "data_path", "racing")  # what to measure
    train_seeds: int = 5  # training seeds per data set (their mean RMSE is compared)
    protocol_episodes: int = 40  # scenarios of the npz protocol driven by the fleet
    protocol_dir: str = "runs/recording_bench/fleet_protocol"  # their MCAP (recorded if absent)
    replay_s: float = 60.0  # [s] of the first recording replayed into a dashboard
    replay_rate: float = 1.0  # × the recorded speed

    def __post_init__(self) -> None:
        if not self.recordings:
            raise ValueError("--recordings needs at least one MCAP file or folder")
        if not self.epochs_scale > 0:
            raise ValueError(f"--epochs-scale must be > 0, not {self.epochs_scale}")
        unknown = set(self.parts) - set(PARTS)
        if unknown or not self.parts:
            raise ValueError(f"--parts takes some of {list(PARTS)}, not {sorted(unknown)}")
        if self.train_seeds < 1 or self.protocol_episodes < 2:
            raise ValueError("--train-seeds must be >= 1 and --protocol-episodes >= 2")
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


def record_fleet_protocol(
    out: Path, seeds: list[int], log_dir: Path, *, timeout_s: float = 60.0
) -> list[Path]:
    """The npz recorder's protocol (:func:`services.train.record.record_episode`) driven by
    the fleet's own processes over a real Zenoh router and written by the ``recorder``
    service into ``out``: the sim_bridge waiting (``--mode idle``), and per seed a fresh
    controller process on that seed's racing line from the truth
    (:func:`~services.train.record.episode_controller`), then ``sim/control reset`` to the
    seed until its episode ends. Returns the MCAP files written."""
    import threading

    import zenoh

    from schemas import (
        Episode,
        SimCommand,
        SimControlReply,
        SimControlRequest,
        TrackRequest,
        decode,
        encode,
        key,
        topic,
    )
    from services.fleet.observe import free_port, wait_until
    from services.harness.processes import ProcessFleet
    from services.runtime import ZenohSettings, zenoh_config
    from services.train.record import RecordSettings, episode_controller

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(zenoh_config(ZenohSettings(mode="router", listen=(endpoint,))))
    session = zenoh.open(zenoh_config(ZenohSettings(connect=(endpoint,))))
    ended: dict[int, Episode] = {}
    commanded = threading.Event()

    def on_episode(sample: Any) -> None:
        ep = decode(bytes(sample.payload.to_bytes()), Episode)
        if ep.status.value not in ("idle", "running"):
            ended[ep.episode_id] = ep

    def query(name: str, req: Any) -> Any:
        for reply in session.get(key(name), payload=encode(req), timeout=5.0):
            if reply.ok is not None:
                return decode(bytes(reply.ok.payload.to_bytes()), topic(name).reply)
        return None

    subs = [
        session.declare_subscriber(key("sim/episode"), on_episode),
        session.declare_subscriber(key("control/command"), lambda _s: commanded.set()),
    ]
    out.mkdir(parents=True, exist_ok=True)
    before = set(out.glob("*.mcap"))
    # one episode at a time: the loop never starts the next scenario by itself
    sim_args = ["--mode", "idle", "--rate", "1.0", "--no-point-clouds", "--truth-hz", "50",
                "--pause-s", "1e9"]  # fmt: skip
    base = ProcessFleet(
        {"sim_bridge": sim_args, "recorder": ["--out", str(out), "--no-views"]},
        router_endpoint=endpoint,
        log_dir=log_dir,
    )
    t0 = time.perf_counter()
    try:
        if not wait_until(lambda: query("sim/track", TrackRequest()) is not None, timeout_s):
            raise RuntimeError("the sim_bridge did not answer sim/track")
        time.sleep(2.0)  # the recorder's tap reaches the router
        for i, seed in enumerate(seeds, start=1):
            ctl = episode_controller(seed, RecordSettings())
            flags = [
                f"--{name.replace('_', '-')}={getattr(ctl, name)}"
                for name in ("reference", "state_source", "line_rho_dec", "line_rho_acc",
                             "line_rho_y", "line_margin")
            ]  # fmt: skip
            commanded.clear()
            with ProcessFleet(
                {"controller": flags}, router_endpoint=endpoint, log_dir=log_dir / f"seed{seed}"
            ) as driver:
                proc = driver.procs["controller"]
                if not wait_until(
                    lambda p=proc: commanded.is_set() or p.poll() is not None, timeout_s
                ):
                    raise RuntimeError(f"the controller of seed {seed} sent no command")
                if not commanded.is_set():  # its line is planned when it drives
                    log = (log_dir / f"seed{seed}" / "controller.log").read_text()[-2000:]
                    raise RuntimeError(f"the controller of seed {seed} exited:\n{log}")
                reply = query("sim/control", SimControlRequest(command=SimCommand.reset, seed=seed))
                if not isinstance(reply, SimControlReply) or not reply.ok:
                    raise RuntimeError(f"sim/control reset {seed} failed: {reply}")
                episode = reply.episode_id
                if not wait_until(lambda e=episode: e in ended, 20.0 + timeout_s):
                    raise RuntimeError(f"the episode of seed {seed} did not end")
            progress_bar(
                i, len(seeds), f"fleet {i}/{len(seeds)} episodes ({time.perf_counter() - t0:.0f} s)"
            )
        print()
    finally:
        base.stop()
        for sub in subs:
            sub.undeclare()
        session.close()
        router.close()
    return sorted(set(out.glob("*.mcap")) - before)


def _compare(
    label_a: str, a: list[Any], label_b: str, b: list[Any], held: dict[str, list[Any]],
    st: RecordingBenchSettings,
) -> tuple[str, dict[str, float]]:  # fmt: skip
    """The ego-dynamics model trained on ``a`` and on ``b``, ``st.train_seeds`` times each
    (training seeds ``st.seed`` …): the mean multi-step RMSE per channel on each held-out
    set, the spread over the training seeds, and the ratio a / b of the means."""
    import numpy as np

    from racing.world_model import dynamics as dyn

    base = dyn.DynamicsSettings(seed=st.seed)
    base = replace(base, epochs=max(1, round(base.epochs * st.epochs_scale)))
    runs: dict[str, list[dict[str, Any]]] = {label_a: [], label_b: []}
    for k in range(st.train_seeds):
        for label, eps in ((label_a, a), (label_b, b)):
            runs[label].append(_train(f"{label}, seed {st.seed + k}", eps, held,
                                      replace(base, seed=st.seed + k)))  # fmt: skip
    rows: list[list[Any]] = []
    metrics: dict[str, float] = {}
    for held_name in held:
        for horizon in ("0.5s", "1s"):
            mean = {
                label: {c: float(np.mean([r[held_name][horizon][c] for r in rs]))
                        for c in CHANNELS}
                for label, rs in runs.items()
            }  # fmt: skip
            for label, rs in runs.items():
                spread = [
                    f"{mean[label][c]:.4g} ({min(r[held_name][horizon][c] for r in rs):.3g}–"
                    f"{max(r[held_name][horizon][c] for r in rs):.3g})"
                    for c in CHANNELS
                ]
                rows.append([held_name, horizon, label, *spread])
            ratios = [mean[label_a][c] / mean[label_b][c] for c in CHANNELS]
            rows.append([held_name, horizon, "ratio of the means", *(f"{r:.3f}" for r in ratios)])
            tag = f"{held_name}_{horizon}"
            for c, r in zip(CHANNELS, ratios, strict=True):
                metrics[f"rmse_{c}_{tag}_ratio"] = r
            metrics[f"rmse_{tag}_ratio_mean"] = sum(ratios) / len(ratios)
            metrics[f"rmse_{tag}_ratio_max"] = max(ratios)
            metrics[f"rmse_{tag}_ratio_min"] = min(ratios)
    table = format_table(
        ["held out", "horizon", "trained on", "vx [m/s]", "vy [m/s]", "r [rad/s]",
         "a_x [m/s²]", "a_y [m/s²]"],
        rows,
    )  # fmt: skip
    text = (
        f"Multi-step RMSE, the mean over {st.train_seeds} training seeds (from {st.seed}; "
        f"min–max in brackets), {base.epochs} epochs each:\n\n{table}"
    )
    return text, metrics


def _npz_like(st: RecordingBenchSettings, seconds: float) -> list[Any]:
    """The first episodes of the npz recorder (the default training set's seeds, recorded
    into ``st.npz`` as needed) that hold ``seconds`` of driving."""
    from racing.world_model import load_episodes
    from services.train.record import TRAIN_SEEDS, ensure_recorded

    # as many seconds of npz driving: its episodes end early too (a boundary, a collision)
    n_npz = max(1, math.ceil(seconds / EPISODE_S))
    while True:
        ensure_recorded(st.npz, (TRAIN_SEEDS[0], n_npz))
        npz = load_episodes(st.npz)
        if _duration_s(npz) >= seconds or n_npz >= MAX_NPZ:
            break
        n_npz = min(MAX_NPZ, math.ceil(n_npz * 1.3 * seconds / max(_duration_s(npz), 1.0)))
        (Path(st.npz) / "manifest.json").unlink()  # record the missing episodes too
    return _first_seconds(npz, seconds)


def _held_out_npz(st: RecordingBenchSettings) -> list[Any]:
    from racing.world_model import load_episodes
    from services.train.record import TEST_SEEDS, ensure_recorded

    ensure_recorded(st.test, TEST_SEEDS)
    return load_episodes(st.test)


def _data_path_part(st: RecordingBenchSettings) -> tuple[str, dict[str, float]]:
    from racing.world_model import load_episodes, load_manifest
    from services.recording.dataset import episodes_from_recordings
    from services.train.record import TRAIN_SEEDS, ensure_recorded

    seeds = list(range(TRAIN_SEEDS[0], TRAIN_SEEDS[0] + st.protocol_episodes))
    folder = Path(st.protocol_dir)
    if not list(folder.glob("*.mcap")):
        print(f"{folder}: recording {len(seeds)} episodes with the fleet's processes")
        record_fleet_protocol(folder, seeds, folder / "logs")
    fleet = episodes_from_recordings([folder])
    by_seed = {int(ep.meta["seed"]): ep for ep in fleet}
    manifest = Path(st.npz) / "manifest.json"
    if manifest.is_file() and len(load_manifest(st.npz)["episodes"]) < st.protocol_episodes:
        manifest.unlink()  # record the missing seeds too (the recorded ones are kept)
    ensure_recorded(st.npz, (TRAIN_SEEDS[0], st.protocol_episodes))
    npz = {int(ep.meta["seed"]): ep for ep in load_episodes(st.npz)}
    common = sorted(set(by_seed) & set(npz))
    fleet_eps, npz_eps = [by_seed[s] for s in common], [npz[s] for s in common]
    test = _held_out_npz(st)
    print(
        f"{len(common)} scenarios both ways: {_duration_s(fleet_eps):.0f} s recorded by the "
        f"fleet, {_duration_s(npz_eps):.0f} s by the npz recorder; {len(test)} held out"
    )
    text, metrics = _compare("fleet (MCAP)", fleet_eps, "npz recorder", npz_eps, {"npz": test}, st)
    metrics.update(
        episodes=len(common),
        fleet_seconds=_duration_s(fleet_eps),
        npz_seconds=_duration_s(npz_eps),
    )
    intro = (
        f"The npz recorder's protocol driven by the fleet: scenarios {common[0]}–{common[-1]} "
        f"({len(common)} of them, the first seeds of the default training set), each with a "
        "fresh `controller` process on the scenario's racing line (ρ × E0 and edge margin "
        "drawn from the seed, tracked from the truth) beside the `sim_bridge` and the "
        "`recorder` processes on a Zenoh router at real time; the same scenarios from "
        f"`limitrace record` on LocalBus. {_duration_s(fleet_eps):.0f} s of driving in the "
        f"recordings, {_duration_s(npz_eps):.0f} s in the npz files. Held out: the "
        f"{len(test)} episodes of the default held-out set."
    )
    return f"{intro}\n\n{text}", metrics


def _racing_part(st: RecordingBenchSettings) -> tuple[str, dict[str, float]]:
    from services.recording.dataset import episodes_from_recordings

    episodes = episodes_from_recordings(st.recordings)
    fleet = [ep for i, ep in enumerate(episodes) if i % HOLDOUT_EVERY != HOLDOUT_EVERY - 1]
    fleet_test = [ep for i, ep in enumerate(episodes) if i % HOLDOUT_EVERY == HOLDOUT_EVERY - 1]
    seconds = _duration_s(fleet)
    npz = _npz_like(st, seconds)
    test = _held_out_npz(st)
    print(
        f"{len(fleet)} fleet episodes ({seconds:.0f} s) against {len(npz)} npz episodes "
        f"({_duration_s(npz):.0f} s); held out: {len(test)} npz and {len(fleet_test)} fleet "
        "episodes"
    )
    text, metrics = _compare(
        "racing fleet (MCAP)", fleet, "npz recorder", npz,
        {"npz": test, "fleet": fleet_test}, st,
    )  # fmt: skip
    metrics.update(
        fleet_episodes=len(fleet),
        fleet_seconds=seconds,
        npz_episodes=len(npz),
        npz_seconds=_duration_s(npz),
    )
    intro = (
        f"The racing fleet's own recordings (`LIMITRACE_RECORD=1 limitrace up`, the planner "
        f"racing opponents): {len(fleet)} episodes ({seconds:.0f} s of driving) against the "
        f"first {len(npz)} episodes of the npz recorder ({_duration_s(npz):.0f} s). Held out: "
        f"the {len(test)} episodes of the default held-out set and {len(fleet_test)} fleet "
        f"episodes (every {HOLDOUT_EVERY}th of the recordings, not trained on). The two drive "
        "differently, so this measures the data, not the data path."
    )
    return f"{intro}\n\n{text}", metrics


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
        for part, measure in (("data_path", _data_path_part), ("racing", _racing_part)):
            if part in st.parts:
                texts[part], m = measure(st)
                metrics.update({f"{part}_{k}": v for k, v in m.items()})
    except (FileNotFoundError, RecordingError) as exc:
        print(f"limitrace bench recording: {exc}", file=sys.stderr)
        return 2
    print("\n\n".join(texts.values()))
    if st.json:
        write_json(st.json, metrics)
    if st.doc:
        for part, text in texts.items():
            update_doc_section(
                st.doc,
                f"recording_{part}",
                f"## {PARTS[part]}, measured\n\n"
                f"`limitrace bench recording --recordings {' '.join(st.recordings)} "
                f"--parts {part}`.\n\n{text}\n",
            )
    return 0


if __name__ == "__main__":
    sys.exit(script(add_arguments, main, __doc__))
