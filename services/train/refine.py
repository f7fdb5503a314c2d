"""``limitrace refine``: closed-loop refinement (Algorithm alg:supp_closed_loop_refinement,
S7.6) from a conservative, identified start, with S4.4's envelope exploration.

**The start (round 0).** W is the shipped world model. Its envelope is identified, not
copied from the simulated car: E0(θ̂_dyn) is Algorithm alg_nominal_ggv on the car's prior
(mass, geometry, aero, power: what a spec sheet gives) with the tire's peak friction scaled
by the backbone's fitted μ̂ (the peak the recorded driving supports), and ρ_e starts at
``--rho-start`` in every direction. π_0 is ``--start-policy`` of ``models/policy`` (by
default the behaviour-cloned actor: the policy before any reinforcement learning).

**Round r ≥ 1** (the paper's loop body, on round r − 1's agent):

1. *deploy* (done at the end of the previous round): ``--trials`` seeded scenarios (seeds
   0…M − 1, the benchmark's, with the planner ``world_model`` deciding by π) and ``--laps``
   flying laps of Yas North with the controller under ρ_e ⊙ E0(θ̂). Together D_real^r: the
   truth and the commands (for W), the planning cycles (for π), the laps' slips and
   accelerations (for the limit criterion and the coverage);
2. *update W*: the ego dynamics fine-tuned on every lap deployed so far, plus a share of
   the original training set where it is on disk (eq. supp_s7_update_dyn), from round
   r − 1's weights; θ̂_dyn and E0(θ̂_dyn) re-identified; the interaction model fine-tuned
   on the trials (eq. supp_s7_update_int). The trials do not train the ego model: their
   scenarios draw μ and tire temperatures it has no input for, and fitted on them its μ̂
   is the average car over the scenarios (0.86 → 0.63 in one round), not the car at μ_ref
   that E0 describes;
3. *D_wm = Rollout(W, π, φ, E)*: ``--wm-episodes`` imagined episodes in the new W under
   ρ_e ⊙ E0(θ̂) with π sampled (racing.planning.imagination);
4. *D = D_real ∪ D_wm*: every deployed episode so far, the original D_real of
   ``limitrace train policy`` and this round's D_wm;
5. *update π*: SAC + CQL + BC (eqs. supp_cql_loss, supp_policy_loss) on D;
6. *refine E* (S4.4, racing.world_model.exploration): the safe-RL exploration proposes
   per-segment expansions, each accepted only if η_lim^max ≤ 1 in world-model rollouts of
   the whole lap; then the deployed check: ``--laps`` laps on the car under the new factor
   (what the round will deploy), kept only if their hybrid η_lim (tire slips, tracking
   errors, yaw-rate mismatch, S3.2) and their η_env against the agent's own E_t stay ≤ 1;
   on a miss each direction is tried alone at a half, a quarter and an eighth of its step,
   and the directions that pass are added one by one, each sum checked again; if none
   passes the last factor stays. At most ``--max-checks`` checks a round.

The check's thresholds are the car's: the tire's peak slips, and for the three engineering
thresholds of S3.2 (e_y^th, e_v^th, r^th) the largest 0.1 s value the car shows on laps
driven on its own true envelope, never less than the planner's defaults
(:func:`calibrated_limits`). With the defaults the true envelope's own laps read η_lim 1.5
(their yaw-rate mismatch at 41 m/s corner exits, where the yaw rate lags the unwinding
steering: r^des is the steady-state gain), so η_lim ≤ 1 would stop the factor well short
of the limit it measures. E0(θ̂) is re-identified only when μ̂ moves by more than
``--mu-tol``: a refit wanders by about 1 %, and each move shifts the envelope that ρ_e,
checked on the car, scales.

Then round r's agent is deployed (step 1 of round r + 1) and measured: success, collision
per interaction and overtakes of the trials, lap time and speed, the coverage of the true
limit's a_x–a_y–v_x region by the laps (Fig. 5b).

φ is not updated: the agent deploys the geometric delta manifold (the fleet's default), so
φ is not in its loop. ``--candidates learned`` does not exist here for that reason.

Every round has its folder (``round_NN``: ``models/`` with the world model and the policy,
``deploy/`` with the data, ``explore.csv``, ``round.json`` with the data hashes and
metrics); ``metrics.csv`` and ``summary.json`` sum the run up, and ``fig5a.png`` …
``fig5c.png`` draw it. A run resumes from its last complete round; seeded throughout.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import itertools
import json
import math
import shutil
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.report import format_table, progress_bar, update_doc_section, write_json
from racing.track import DEFAULT_TRACK
from services.runtime.settings import add_settings_args, settings_from_args

__all__ = [
    "SUMMARY_KEYS",
    "RefineSettings",
    "add_arguments",
    "calibrated_limits",
    "deployed_limits",
    "e0_friction",
    "identified_envelope",
    "main",
    "metric_rows",
    "refine",
    "refine_bars",
    "run_bars",
    "ship",
    "summary_of",
]

#: the keys of ``--json`` and ``models/refine/summary.json``
SUMMARY_KEYS = (
    "rounds",
    "lap_time_first_s",
    "lap_time_last_s",
    "lap_time_true_envelope_s",
    "success_first",
    "success_last",
    "coverage_first",
    "coverage_last",
)
ORIGINAL_POLICY_DATA = "data/policy/real"  # D_real of `limitrace train policy`
ORIGINAL_WM_DATA = "data/world_model/train"  # the recorded episodes the shipped W learnt


@dataclass(frozen=True)
class RefineSettings:
    """``limitrace refine``: rounds, data per round, learners and the engine."""

    rounds: int = 4  # refinement rounds after the start
    out: str = "runs/refine"  # one folder per round, metrics.csv, summary.json, figures
    trials: int = 100  # M seeded scenarios deployed per round (seeds 0..M-1)
    laps: int = 2  # flying laps of Yas North deployed per round
    rho_start: float = 0.8  # [-] ρ_e of the conservative start, every direction
    start_policy: str = "bc"  # π_0: an actor of models/policy
    dyn_epochs: int = 6  # ego-dynamics fine-tuning epochs per round
    dyn_original: int = 40  # episodes of the original training set mixed in (forgetting)
    int_epochs: int = 3  # interaction fine-tuning epochs per round
    wm_episodes: int = 100  # D_wm imagined episodes per round
    policy_steps: int = 4000  # SAC + CQL + BC updates per round
    passes: int = 2  # exploration passes over the lap's segments per round
    max_checks: int = 16  # deployed checks (``--laps`` laps on the car each) per round at most
    mu_tol: float = 0.02  # [-] E0(θ̂) is re-identified only when μ̂ moves by more than this share
    seed: int = 0  # seeds of training and exploration
    from_round: int = -1  # recompute this round and the later ones (-1: resume where it stopped)
    redeploy: bool = False  # deploy the last round on record again with the code as it is now
    ship: bool = False  # copy the last round into models/ and write models/refine/summary.json
    engine: str = "local"  # trials on: local process pool | ray
    workers: int = 2  # processes (local) or CPUs of a local Ray
    address: str = ""  # Ray head HOST:PORT ("": a local Ray)
    threads: int = 1  # torch threads (1: bitwise reproducible)
    json: str = ""  # write the summary keys here
    plots: str = ""  # also copy Fig. 5a–c here
    doc: str = ""  # write the per-round table and the bars into this Markdown file

    def __post_init__(self) -> None:
        if self.rounds < 1:
            raise ValueError(f"--rounds must be >= 1, not {self.rounds}")
        if self.trials < 1 or self.laps < 1:
            raise ValueError("--trials and --laps must be >= 1")
        if not 0.1 <= self.rho_start <= 1.5:
            raise ValueError(f"--rho-start must be in [0.1, 1.5], not {self.rho_start}")
        if self.max_checks < 1:
            raise ValueError(f"--max-checks must be >= 1, not {self.max_checks}")
        if not 0.0 <= self.mu_tol < 0.5:
            raise ValueError(f"--mu-tol must be in [0, 0.5), not {self.mu_tol}")
        for name in ("dyn_epochs", "int_epochs", "wm_episodes", "policy_steps", "passes"):
            if getattr(self, name) < 0:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 0")
        if self.from_round > self.rounds:
            raise ValueError(f"--from-round {self.from_round} is beyond --rounds {self.rounds}")
        if self.redeploy and self.from_round >= 0:
            raise ValueError("--redeploy measures a run on record again: not with --from-round")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_settings_args(p, RefineSettings)


# --------------------------------------------------------------------------- the envelope
def identified_envelope(mu_hat: float) -> Any:
    """E0(θ̂_dyn) (an EnvelopeGrid): Algorithm alg_nominal_ggv on the car's prior with the
    tire's peak friction μ0 scaled by the backbone's identified μ̂ [-]."""
    from racing.vehicle import CAR_C_RULE, NominalSettings, dynamics_params, nominal_envelope

    prior = dynamics_params()
    theta = replace(prior, mu0=prior.mu0 * float(mu_hat))
    return nominal_envelope(theta, settings=NominalSettings(c_rule=CAR_C_RULE)).E0


def e0_friction(mu_fit: float, mu_e0: float, tol: float) -> float:
    """The μ̂ E0(θ̂) is identified at: the refit's ``mu_fit`` if it left the band of relative
    half-width ``tol`` around the last E0's ``mu_e0``, else ``mu_e0`` (it stays put)."""
    return mu_fit if abs(mu_fit - mu_e0) > tol * mu_e0 else mu_e0


def _rho(x: Any) -> tuple[float, float, float]:
    a = [float(v) for v in x]
    return (a[0], a[1], a[2])


# --------------------------------------------------------------------------- deployment
def _window(x: np.ndarray, k: int = 5) -> np.ndarray:
    """Means over k consecutive samples (k = 5 at the controller's 50 Hz: 0.1 s)."""
    return np.convolve(x, np.ones(k) / k, mode="valid") if x.size >= k else x


def _flying(rec: Any, t_from: float) -> Any:
    """The record's fields from ``t_from`` [s] on, as float arrays (``get(name)``)."""
    keep = np.asarray(rec.t) >= t_from
    if not keep.any():
        raise ValueError("the deployed record has no sample after its out-lap")
    return lambda name: np.asarray(getattr(rec, name), dtype=np.float64)[keep]


def calibrated_limits(rec: Any, t_from: float) -> Any:
    """The S3.2 thresholds the deployed check measures with (a ``LimitSettings``), from a lap
    record of the car on its own true envelope: η = 1 is the car at its limit.

    The tire thresholds are the tire's peaks already (physics). e_y^th, e_v^th and r^th are
    engineering choices; each becomes the largest 0.1 s value its quantity (|e_y|, |e_v|,
    |r − r^des(v_x, δ)|) reaches on that lap, never less than the default. The defaults
    stay what the planner scores with."""
    from racing.world_model.limits import LimitSettings, r_des

    st = LimitSettings()
    get = _flying(rec, t_from)
    vx = np.maximum(get("vx"), 1.0)
    yaw = _window(np.abs(get("r") - r_des(vx, get("delta"), st)))
    return replace(
        st,
        e_y_th=max(st.e_y_th, float(_window(np.abs(get("e_y"))).max())),
        e_v_th=max(st.e_v_th, float(_window(np.abs(get("e_v"))).max())),
        r_th=max(st.r_th, float(yaw.max())),
    )


def deployed_limits(
    rec: Any, agent: Any, true: Any, t_from: float, settings: Any = None
) -> dict[str, float]:
    """The S3.2 indicators of a deployed lap record (``services.harness.laps.LapRecord``) from
    ``t_from`` [s] on: hybrid η_lim from the plant's own slips, the controller's tracking
    errors and the yaw-rate mismatch r − r^des(v_x, δ) (thresholds of ``settings``, a
    ``LimitSettings``; its defaults if None); η_env against the agent's E_t (``agent``) and
    the true car (``true``); the coverage of the true limit (Fig. 5b)."""
    from racing.world_model.exploration import coverage
    from racing.world_model.limits import eta_control, eta_stability, eta_tire

    arr = _flying(rec, t_from)
    vx = np.maximum(arr("vx"), 1.0)
    # the indicators over 0.1 s (5 controller cycles), the world-model rollout's step: an
    # excursion lasts, one noisy 20 ms sample of a measured yaw rate is not one
    e_tire = _window(eta_tire(arr("slip_ratio"), arr("slip_angle"), settings))
    e_ctrl = _window(eta_control(arr("e_y"), arr("e_v"), settings))
    e_stab = _window(eta_stability(arr("r"), vx, arr("delta"), settings))
    e_lim = np.maximum(np.maximum(e_tire, e_ctrl), e_stab)
    ax, ay = arr("a_x"), arr("a_y")
    env_agent = _window(agent.eta(ax, ay, vx))
    env_true = _window(true.eta(ax, ay, vx))
    return {
        "eta_lim_max": float(e_lim.max()),
        "eta_lim_p99": float(np.percentile(e_lim, 99)),
        "eta_tire_max": float(e_tire.max()),
        "eta_control_max": float(e_ctrl.max()),
        "eta_stability_max": float(e_stab.max()),
        "eta_env_agent_max": float(env_agent.max()),
        "eta_env_true_max": float(env_true.max()),
        "eta_env_true_over_1_frac": float(np.mean(env_true > 1.0)),
        "coverage": coverage(ax, ay, vx, true),
    }


def _run_laps(
    models: str, laps: int, line_rho: float | None = None
) -> tuple[Any, list[float], float]:
    """``laps`` flying laps (after the out-lap) under the bundle's envelope, the racing line
    at the controller's default margin (or at ``line_rho`` of the envelope): the record (with
    the truth), the flying lap times and the time the first flying lap began."""
    import logging

    from services.harness.laps import run_laps

    logging.disable(logging.WARNING)
    rho = {} if line_rho is None else {f"line_rho_{k}": line_rho for k in ("dec", "acc", "y")}
    rec, times, sim, _ = run_laps(
        "cilqr", laps, models=models, keep_truth=True, max_s=120.0 * (laps + 1), **rho
    )
    if len(times) < laps + 1:
        raise RuntimeError(
            f"the deployed car did not finish {laps} flying laps ({sim.sim.status.value}: "
            f"{sim.sim.reason}); its envelope is beyond what it can drive"
        )
    return rec, list(times[1:]), sim.sim.t0 + times[0]


def _lap_episode(rec: Any, path: Path, meta: dict[str, Any]) -> None:
    """The laps' truth and commands as a recorded episode (``racing.world_model.dataset``)."""
    from racing.track import load_track
    from services.train.record import episode_arrays

    ego, world, action = episode_arrays(rec.truth, rec.commands, load_track(DEFAULT_TRACK), 100.0)
    np.savez_compressed(path, ego=ego, world=world, action=action, meta=np.array(json.dumps(meta)))


def deploy_trial(seed: int, models: str, policy: str, folder: str) -> dict[str, Any]:
    """One deployed scenario (an engine job): the ``world_model`` planner deciding by the
    round's π (its mean), the round's W and envelope. Writes the planning cycles
    (``cycles_{seed:05d}.npz``, the format of ``limitrace train policy``'s D_real) and the
    truth (``episode_{seed:05d}.npz``, a recorded episode); returns the trial's row."""
    from racing.planning.learned import load_actor
    from racing.track import load_track
    from services.harness.stack import Tape
    from services.train.policy import record_episode
    from services.train.record import episode_arrays

    cmds: list[tuple[float, float, float]] = []
    tape = Tape(
        ("sim/ground_truth",),
        on={"control/command": lambda c: cmds.append((c.header.stamp, c.a_x, c.delta))},
    )
    actor = load_actor("world_model", policy)
    ep = record_episode(
        seed, 0.0, planner="world_model", actor=actor, models=models, explore=False, extra=(tape,)
    )
    row = ep.pop("row")
    out = Path(folder)
    np.savez_compressed(out / f"cycles_{seed:05d}.npz", **ep, row=json.dumps(row), sigma=0.0)
    ego, world, action = episode_arrays(
        tape.of("sim/ground_truth"), cmds, load_track(DEFAULT_TRACK), 100.0
    )
    meta = {"seed": seed, "track": DEFAULT_TRACK, "status": row["status"], "source": "deployed"}
    np.savez_compressed(
        out / f"episode_{seed:05d}.npz",
        ego=ego,
        world=world,
        action=action,
        meta=np.array(json.dumps(meta)),
    )
    return row


def _move_aside(folder: Path) -> Path:
    """``folder`` renamed to ``<name>.replaced`` beside it (an older one there is removed)."""
    aside = folder.with_name(f"{folder.name}.replaced")
    shutil.rmtree(aside, ignore_errors=True)
    folder.rename(aside)
    return aside


def files_digest(paths: list[Path]) -> str:
    h = hashlib.sha256()
    for p in sorted(paths):
        h.update(p.name.encode())
        h.update(hashlib.sha256(p.read_bytes()).digest())
    return h.hexdigest()


# --------------------------------------------------------------------------- the loop
class Refinement:
    """The loop's state on disk (module docstring); each method one stage of a round."""

    def __init__(self, st: RefineSettings) -> None:
        from racing.vehicle import car_envelope

        self.st = st
        self.root = Path(st.out)
        self.root.mkdir(parents=True, exist_ok=True)
        self.true_envelope = car_envelope()
        self._true: dict[str, Any] | None = None

    def folder(self, r: int) -> Path:
        return self.root / f"round_{r:02d}"

    def models(self, r: int) -> Path:
        return self.folder(r) / "models" / "world_model"

    def policy(self, r: int) -> Path:
        return self.folder(r) / "models" / "policy"

    def done(self, r: int) -> bool:
        return (self.folder(r) / "round.json").is_file()

    def record(self, r: int) -> dict[str, Any]:
        return json.loads((self.folder(r) / "round.json").read_text())

    # ---- round 0 ---------------------------------------------------------------------------
    def start(self) -> dict[str, Any]:
        """The conservative, identified start: the shipped W, E0(θ̂), ρ_e = rho_start, π_0."""
        from racing.planning.learned import POLICY_DIR
        from racing.world_model import DEFAULT_BUNDLE, load_bundle, save_bundle

        b = load_bundle(DEFAULT_BUNDLE)
        mu_hat = float(b.dynamics.params().mu)
        rho = (self.st.rho_start,) * 3
        meta = {
            **b.metadata,
            "envelope": {
                "source": "Algorithm alg_nominal_ggv on the prior with the identified mu_hat",
                "mu_hat_backbone": mu_hat,
                "mu_hat_e0": mu_hat,
                "rho_e": list(rho),
                "refine_round": 0,
            },
        }
        b = replace(b, E0=identified_envelope(mu_hat), metadata=meta, rho_e=_rho(rho))
        save_bundle(b, self.models(0))
        pol = self.policy(0)
        if not (Path(POLICY_DIR) / f"{self.st.start_policy}.npz").is_file():
            raise FileNotFoundError(
                f"--start-policy {self.st.start_policy}: no {self.st.start_policy}.npz in "
                f"{POLICY_DIR} (`limitrace train policy` writes bc, sac and world_model)"
            )
        pol.mkdir(parents=True, exist_ok=True)
        shutil.copy(Path(POLICY_DIR) / f"{self.st.start_policy}.npz", pol / "world_model.npz")
        index = json.loads((Path(POLICY_DIR) / "metadata.json").read_text())
        start_meta = {**index[self.st.start_policy], "refine_round": 0}
        (pol / "metadata.json").write_text(json.dumps({"world_model": start_meta}, indent=2))
        return {"mu_hat": mu_hat, "rho_e": list(rho), "policy": self.st.start_policy}

    # ---- deployment ------------------------------------------------------------------------
    def deploy(self, r: int) -> dict[str, Any]:
        """Round r's agent on the car: the laps and the M trials (cached per seed)."""
        from racing.world_model import load_envelope
        from services.harness.engine import EngineSettings, run_jobs
        from services.harness.outcomes import summarize

        out = self.folder(r) / "deploy"
        out.mkdir(parents=True, exist_ok=True)
        models, policy = str(self.models(r)), str(self.policy(r))
        t0 = time.perf_counter()
        rec, laps, t_from = _run_laps(models, self.st.laps)
        agent = load_envelope(models)
        limits = deployed_limits(rec, agent, self.true_envelope, t_from, self.limits)
        meta = {"track": DEFAULT_TRACK, "round": r, "laps": laps, "source": "laps"}
        _lap_episode(rec, out / "laps.npz", meta)
        lap_s = time.perf_counter() - t0

        t0 = time.perf_counter()
        seeds = [s for s in range(self.st.trials) if not (out / f"cycles_{s:05d}.npz").is_file()]
        eng = EngineSettings(
            engine=self.st.engine,  # type: ignore[arg-type]
            workers=self.st.workers,
            address=self.st.address,
        )
        jobs = [(s, models, policy, str(out)) for s in seeds]
        for i, row in enumerate(
            run_jobs(deploy_trial, jobs, eng, track=DEFAULT_TRACK, models=models), start=1
        ):
            progress_bar(
                i,
                len(jobs),
                f"round {r}: trial {i}/{len(jobs)}, seed {row['seed']} {row['status']} "
                f"({time.perf_counter() - t0:.0f} s)",
            )
        if jobs:
            print()
        rows = []
        for s in range(self.st.trials):
            with np.load(out / f"cycles_{s:05d}.npz") as z:
                rows.append(json.loads(str(z["row"])))
        with (out / "trials.csv").open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
        summ = summarize(rows)
        from racing.track import load_track

        lap_km = load_track(DEFAULT_TRACK).L / 1000.0
        flying = np.asarray(rec.t) >= t_from
        return {
            "lap_time_s": float(np.mean(laps)),
            "lap_times_s": laps,
            "lap_v_avg_mps": float(np.mean(np.asarray(rec.vx)[flying])),
            **limits,
            "success": summ["success_rate"],
            "success_ci": [summ["success_rate_ci_lo"], summ["success_rate_ci_hi"]],
            "collision_per_interaction": summ["collision_per_interaction"],
            "overtakes_per_lap": summ["overtakes_per_km"] * lap_km,
            "scenario_v_avg_mps": summ["v_avg_mps"],
            "safe_mileage_km": summ["safe_mileage_km"],
            "deploy_laps_s": lap_s,
            "deploy_trials_s": time.perf_counter() - t0,
            "data_hash": files_digest(sorted(out.glob("*.npz"))),
        }

    # ---- W ---------------------------------------------------------------------------------
    def _real_episodes(self, upto: int) -> list[Path]:
        return [
            p
            for q in range(upto + 1)
            for p in sorted((self.folder(q) / "deploy").glob("*.npz"))
            if p.name.startswith(("episode_", "laps"))
        ]

    def update_world_model(self, r: int) -> tuple[Any, dict[str, Any]]:
        """Step 2: ego dynamics and interaction fine-tuned on D_real, θ̂ and E0(θ̂) anew."""
        import torch

        from racing.world_model import WorldModelBundle, ego_sequence, load_bundle, load_episodes
        from racing.world_model import dynamics as dyn
        from racing.world_model import interaction as inter
        from services.train.world_model import epoch_bar

        torch.set_num_threads(max(1, self.st.threads))
        prev = load_bundle(self.models(r - 1))
        real = load_episodes(self._real_episodes(r - 1))
        # θ_dyn is the car at μ_ref on warm tires (E0's conditions; ρ_a carries μ_t and T̄
        # online): the laps are driven there, the trials' scenarios draw μ and cold tires,
        # which the ego model has no input for, so they would identify an average car
        laps = [ep for ep in real if ep.meta.get("source") == "laps"]
        original = sorted(Path(ORIGINAL_WM_DATA).glob("episode_*.npz"))[: self.st.dyn_original]
        mixed = laps + (load_episodes(original) if original else [])
        model = prev.dynamics
        st = replace(model.settings, epochs=self.st.dyn_epochs, seed=self.st.seed + r)
        seqs = [ego_sequence(ep, st.dt) for ep in mixed]
        t0 = time.perf_counter()
        rep = dyn.train_dynamics(
            model, seqs, st, progress=epoch_bar(f"round {r}: W ego", st.epochs)
        )
        print()
        dyn_s = time.perf_counter() - t0
        mu_hat = float(model.params().mu)

        t0 = time.perf_counter()
        imodel = prev.interaction
        trials = [ep for ep in real if ep.meta.get("source") == "deployed"]
        ist = replace(
            imodel.settings, epochs=self.st.int_epochs, lr=imodel.settings.lr / 10, seed=r
        )
        irep: dict[str, Any] = {}
        if self.st.int_epochs and trials:
            try:
                out = inter.train_interaction(
                    imodel, trials, ist, progress=epoch_bar(f"round {r}: W interaction", ist.epochs)
                )
                print()
                irep = {"epoch_losses": list(getattr(out, "epoch_losses", []))}
            except ValueError as exc:  # no deployed trial met an opponent closely enough
                irep = {"skipped": str(exc)}
        int_s = time.perf_counter() - t0
        meta = {
            **prev.metadata,
            "version": f"refine-r{r}-{files_digest(self._real_episodes(r - 1))[:8]}",
            "command": f"limitrace refine --rounds {self.st.rounds} (round {r})",
            "dynamics": {
                **prev.metadata.get("dynamics", {}),
                "params": asdict(rep.params),
                "refine_epoch_losses": list(rep.epoch_losses),
                "refine_rmse_after": asdict(rep.rmse_after),
            },
            "interaction": {**prev.metadata.get("interaction", {}), "refine": irep},
        }
        # E0(θ̂) moves only when μ̂ does, clearly: a refit's ~1 % wander would move the
        # envelope ρ_e scales under the factor the last round checked on the car
        env_meta = prev.metadata.get("envelope", {})
        mu_prev = float(env_meta.get("mu_hat_e0", env_meta.get("mu_hat_backbone", mu_hat)))
        mu_e0 = e0_friction(mu_hat, mu_prev, self.st.mu_tol)
        bundle = WorldModelBundle(model, imodel, identified_envelope(mu_e0), meta, None, prev.rho_e)
        info = {
            "mu_hat": mu_hat,
            "mu_hat_e0": mu_e0,
            "e0_reidentified": mu_e0 != mu_prev,
            "dyn_train_s": dyn_s,
            "int_train_s": int_s,
            "dyn_rmse_after": asdict(rep.rmse_after),
            "real_episodes": len(real),
            "dyn_episodes": len(mixed),
            "real_hash": files_digest(self._real_episodes(r - 1)),
        }
        return bundle, info

    # ---- π ---------------------------------------------------------------------------------
    def update_policy(self, r: int, bundle: Any) -> dict[str, Any]:
        """Steps 3–5: D_wm in the new W with π sampled, D = D_real ∪ D_wm, SAC + CQL + BC."""
        import torch

        from racing.planning import ReferenceLine, racing_line
        from racing.planning.imagination import imagine_episode
        from racing.planning.learned import (
            RewardSettings,
            episode_transitions,
            load_actor,
            save_actor,
        )
        from racing.planning.policy import OfflineSAC, SACSettings, Transitions
        from racing.track import load_track
        from racing.vehicle import Envelope
        from services.train.policy import INCIDENTS, load_transitions

        torch.set_num_threads(max(1, self.st.threads))
        track = load_track(DEFAULT_TRACK)
        E = Envelope(bundle.E0, rho_e=bundle.rho_e)
        ref = ReferenceLine(racing_line(track, E), track)
        model = bundle.world_model(track)
        actor = load_actor("world_model", self.policy(r - 1))
        parts, outcomes = [], dict.fromkeys(("success", *INCIDENTS), 0)
        t0 = time.perf_counter()
        seeds = [400_000 + 1000 * r + i for i in range(self.st.wm_episodes)]
        for i, seed in enumerate(seeds, start=1):
            ep = imagine_episode(seed, track, ref, model, E, actor=actor)
            outcomes[ep.outcome] += 1
            if len(ep.cycles) >= 2:
                parts.append(
                    episode_transitions(
                        ep.cycles, ep.outcome in INCIDENTS, track.L, RewardSettings(macro_cycles=1)
                    )
                )
            progress_bar(
                i,
                len(seeds),
                f"round {r}: D_wm {i}/{len(seeds)} ({time.perf_counter() - t0:.0f} s)",
            )
        print()
        wm_s = time.perf_counter() - t0
        imagined = Transitions.concat(parts) if parts else None
        if imagined is not None:
            imagined = replace(imagined, source=np.ones(imagined.N, dtype=np.int8))
        deployed = [
            p for q in range(r) for p in sorted((self.folder(q) / "deploy").glob("cycles_*.npz"))
        ]
        original = sorted(Path(ORIGINAL_POLICY_DATA).glob("episode_*.npz"))
        real, _ = load_transitions(deployed + original, float(track.L))
        data = Transitions.concat([real, imagined]) if imagined is not None else real
        t0 = time.perf_counter()
        learner = OfflineSAC(data, SACSettings(), seed=self.st.seed + r)
        steps = self.st.policy_steps

        def progress(i: int, total: int) -> None:
            progress_bar(
                i, total, f"round {r}: π step {i}/{total} ({time.perf_counter() - t0:.0f} s)"
            )

        curves = learner.train(steps, every=max(1, steps // 20), progress=progress)
        print()
        meta = {
            "command": f"limitrace refine (round {r})",
            "refine_round": r,
            "transitions_real": int(real.N),
            "transitions_wm": int(data.N - real.N),
            "deployed_episodes": len(deployed),
            "original_episodes": len(original),
            "wm_episodes": len(seeds),
            "wm_outcomes": outcomes,
            "steps": steps,
            "curves": curves,
            "learner": asdict(SACSettings()),
            "data_sha256": files_digest(deployed + original)[:16],
        }
        save_actor(self.policy(r), "world_model", learner.nets.mean_actor(), meta)
        return {
            "wm_transitions": int(data.N - real.N),
            "wm_rollout_s": wm_s,
            "policy_train_s": time.perf_counter() - t0,
            "real_transitions": int(real.N),
            "wm_outcomes": outcomes,
        }

    # ---- E ---------------------------------------------------------------------------------
    def refine_envelope(self, r: int, bundle: Any) -> tuple[Any, dict[str, Any]]:
        """Step 6: S4.4 in world-model rollouts, then the deployed check (module docstring)."""
        from racing.planning import racing_line
        from racing.track import load_track
        from racing.vehicle import Envelope
        from racing.world_model import save_bundle
        from racing.world_model.exploration import (
            ExplorationPolicy,
            ExplorationSettings,
            SegmentProbe,
            explore,
            segment_features,
        )

        track = load_track(DEFAULT_TRACK)
        E0 = Envelope(bundle.E0)
        line = racing_line(track, E0)
        geo = line.geometry()
        est = ExplorationSettings(passes=self.st.passes)
        probe = SegmentProbe(bundle.world_model(track), geo, E0, est)
        prev_file = self.folder(r - 1) / "exploration_policy.npz"
        policy = ExplorationPolicy.load(prev_file) if prev_file.is_file() else ExplorationPolicy()
        # the deployed check: the round's laps on the car under the proposed factor; on a
        # miss, each direction alone at a half, a quarter, an eighth of its step (the largest
        # that passes), then the passing directions added one by one in the order of the lap
        # time each gains alone, each sum checked again
        t0 = time.perf_counter()
        checks: list[dict[str, Any]] = []
        trial_dir = self.folder(r) / "check"

        def passes(rho: Any) -> bool:
            cand = _rho(rho)
            if len(checks) >= self.st.max_checks:
                return False  # the round's budget of laps on the car is spent
            save_bundle(replace(bundle, rho_e=cand), trial_dir)
            try:
                # as many laps as the deployment drives: the check is what the round deploys
                rec, _, t_from = _run_laps(str(trial_dir), self.st.laps)
                lim = deployed_limits(
                    rec, Envelope(bundle.E0, rho_e=cand), self.true_envelope, t_from, self.limits
                )
                ok = lim["eta_lim_max"] <= est.eta_accept and lim["eta_env_agent_max"] <= 1.0
            except RuntimeError as exc:
                lim, ok = {"error": str(exc)}, False
            checks.append({"rho_e": list(cand), "accepted": ok, **lim})
            return ok

        rho0 = _rho(bundle.rho_e)
        backed_off = 0
        # the identified E0 changed with θ̂: the carried factor must pass the criterion too
        while probe(rho0).eta.max() > est.eta_accept and min(rho0) > 0.3:
            rho0 = _rho(np.asarray(rho0) - 0.02)
            backed_off += 1
        # ... and on the car: the last round's laps drove under the last E0(θ̂)
        backed_off_deployed = 0
        while not passes(rho0) and min(rho0) > 0.3:
            rho0 = _rho(np.asarray(rho0) - 0.02)
            backed_off_deployed += 1
        t0 = time.perf_counter()

        def progress(i: int, total: int) -> None:
            progress_bar(i, total, f"round {r}: exploration step {i}/{total}")

        res = explore(
            rho0, probe, segment_features(geo.kappa, est.segments), policy, est,
            seed=self.st.seed * 1000 + r, progress=progress,
        )  # fmt: skip
        print()
        explore_s = time.perf_counter() - t0
        with (self.folder(r) / "explore.csv").open("w", newline="") as f:
            rows = res.rows()
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
        policy.save(self.folder(r) / "exploration_policy.npz")
        t0 = time.perf_counter()  # the deployed check of the proposal

        start = np.asarray(rho0)
        step = np.asarray(res.rho_e) - start
        candidate = rho0
        if step.max() > 1e-9 and passes(res.rho_e):
            candidate = res.rho_e
        elif step.max() > 1e-9:
            moves = []
            for i in np.flatnonzero(step > 1e-9):
                for frac in (0.5, 0.25, 0.125):
                    m = frac * step[i] * np.eye(3)[i]
                    if passes(start + m):
                        moves.append(m)
                        break
            # the move that gains the most lap time first (the planned lap under it alone)
            total = start.copy()
            for k, m in enumerate(
                sorted(moves, key=lambda m: probe.profile(_rho(start + m)).lap_time)
            ):
                if k == 0 or passes(total + m):  # the first passed alone
                    total = total + m
            candidate = _rho(total)
        shutil.rmtree(trial_dir, ignore_errors=True)
        info = {
            "rho_e_before": list(rho0),
            "rho_e_backed_off_steps": backed_off,
            "rho_e_backed_off_steps_deployed": backed_off_deployed,
            "rho_e_proposed": list(res.rho_e),
            "rho_e": list(candidate),
            "explore_steps": len(res.steps),
            "explore_accepted": res.accepted,
            "explore_eta_max": res.eta_max,
            "explore_planned_lap_s": res.lap_time_s,
            "explore_s": explore_s,
            "deployed_checks": checks,
            "deployed_check_s": time.perf_counter() - t0,
            "wm_rollouts": len(probe._cache) * est.segments,
        }
        return replace(bundle, rho_e=candidate), info

    # ---- the loop --------------------------------------------------------------------------
    def set_aside(self) -> None:
        """``--from-round R``: rounds R and later are moved to ``round_NN.replaced``."""
        if self.st.from_round < 0:
            return
        for r in range(self.st.from_round, self.st.rounds + 1):
            if self.folder(r).is_dir():
                aside = _move_aside(self.folder(r))
                print(f"round {r}: recomputed; the old one is in {aside}")

    def redeploy(self) -> None:
        """``--redeploy``: the last round's agent (its W, π and E_t stay) deployed again with
        the code as it is now, after a change of the planner or the controller the loop did
        not train against. Its old deployment moves to ``deploy.replaced``; the round's
        record gets the new metrics and a ``redeployed`` entry with the old ones. Only the
        last round: an earlier round's deployment is data later rounds learnt from."""
        r = self.st.rounds
        if not self.done(r):
            raise RuntimeError(f"--redeploy: round {r} is not on record in {self.root}")
        out = self.folder(r) / "deploy"
        if out.is_dir():
            _move_aside(out)
        record = self.record(r)
        old = record["metrics"]
        record["metrics"] = self.deploy(r)
        record["redeployed"] = {
            "at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "metrics_before": old,
        }
        (self.folder(r) / "round.json").write_text(json.dumps(record, indent=2) + "\n")
        m = record["metrics"]
        print(
            f"round {r}: redeployed, success {old['success']:.2f} -> {m['success']:.2f}, lap "
            f"{old['lap_time_s']:.2f} -> {m['lap_time_s']:.2f} s"
        )

    def run(self) -> list[dict[str, Any]]:
        from racing.world_model import save_bundle

        st = self.st
        self.set_aside()
        if st.redeploy:
            self.redeploy()
        for r in range(st.rounds + 1):
            if self.done(r):
                print(f"round {r}: on record in {self.folder(r)}")
                continue
            t0 = time.perf_counter()
            self.folder(r).mkdir(parents=True, exist_ok=True)
            if r == 0:
                info: dict[str, Any] = {"start": self.start()}
            else:
                bundle, w_info = self.update_world_model(r)
                p_info = self.update_policy(r, bundle)
                bundle, e_info = self.refine_envelope(r, bundle)
                bundle.metadata["envelope"] = {
                    "source": "Algorithm alg_nominal_ggv on the prior with the identified mu_hat",
                    "mu_hat_backbone": w_info["mu_hat"],
                    "mu_hat_e0": w_info["mu_hat_e0"],
                    "rho_e": list(bundle.rho_e),
                    "refine_round": r,
                }
                save_bundle(bundle, self.models(r))
                info = {"world_model": w_info, "policy": p_info, "envelope": e_info}
            metrics = self.deploy(r)
            from racing.world_model import load_envelope

            env = load_envelope(self.models(r))
            record = {
                "round": r,
                "rho_e": list(env.rho_e),
                **info,
                "metrics": metrics,
                "round_s": time.perf_counter() - t0,
                "models_hash": files_digest(sorted((self.folder(r) / "models").rglob("*.*"))),
            }
            (self.folder(r) / "round.json").write_text(json.dumps(record, indent=2) + "\n")
            m = metrics
            print(
                f"round {r}: lap {m['lap_time_s']:.2f} s, success {m['success']:.2f}, coverage "
                f"{m['coverage']:.3f}, rho_e {np.round(env.rho_e, 3).tolist()}, "
                f"eta_lim {m['eta_lim_max']:.2f} ({record['round_s']:.0f} s)"
            )
        return [self.record(r) for r in range(st.rounds + 1)]

    def true_reference(self) -> dict[str, Any]:
        """``--laps`` laps on the simulated car's true envelope (E0 of its own θ, ρ_e = 1):
        their lap time (the bar's reference) and the thresholds the deployed check measures
        with, calibrated on them (:func:`calibrated_limits`); cached in true_envelope.json."""
        from racing.vehicle import car_envelope
        from racing.world_model import DEFAULT_BUNDLE, load_bundle, save_bundle

        if self._true is not None:
            return self._true
        cache = self.root / "true_envelope.json"
        if cache.is_file():
            rec = json.loads(cache.read_text())
            if "limits" in rec and rec.get("laps") == self.st.laps:
                self._true = rec
                return rec
        folder = self.root / "true_envelope"
        b = load_bundle(DEFAULT_BUNDLE)
        save_bundle(replace(b, E0=car_envelope().E0, rho_e=(1.0, 1.0, 1.0)), folder)
        lap_rec, laps, t_from = _run_laps(str(folder), self.st.laps)
        shutil.rmtree(folder, ignore_errors=True)
        limits = calibrated_limits(lap_rec, t_from)
        true = self.true_envelope
        self._true = {
            "lap_time_s": float(np.mean(laps)),
            "laps_s": laps,
            "laps": self.st.laps,
            "limits": asdict(limits),
            "indicators": deployed_limits(lap_rec, true, true, t_from, limits),
        }
        cache.write_text(json.dumps(self._true, indent=2) + "\n")
        return self._true

    def true_envelope_lap(self) -> float:
        """The mean lap [s] on the simulated car's true envelope (:meth:`true_reference`)."""
        return float(self.true_reference()["lap_time_s"])

    @property
    def limits(self) -> Any:
        """The deployed check's S3.2 thresholds (``LimitSettings``, :meth:`true_reference`)."""
        from racing.world_model.limits import LimitSettings

        return LimitSettings(**self.true_reference()["limits"])


# --------------------------------------------------------------------------- outputs
METRIC_COLUMNS = (
    "round", "lap_time_s", "lap_v_avg_mps", "success", "collision_per_interaction",
    "overtakes_per_lap", "scenario_v_avg_mps", "coverage", "eta_lim_max", "eta_env_agent_max",
    "eta_env_true_max", "rho_dec", "rho_acc", "rho_y", "mu_hat", "mu_hat_e0", "wm_data_cum",
    "wm_rollouts_cum", "real_transitions",
)  # fmt: skip


def metric_rows(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    rows, wm_data, wm_rollouts = [], 0, 0
    for rec in records:
        m = rec["metrics"]
        w = rec.get("world_model", {})
        p = rec.get("policy", {})
        e = rec.get("envelope", {})
        wm_data += int(p.get("wm_transitions", 0))
        wm_rollouts += int(e.get("wm_rollouts", 0)) + int(sum(p.get("wm_outcomes", {}).values()))
        mu = w.get("mu_hat", rec.get("start", {}).get("mu_hat", math.nan))
        rows.append(
            {
                "round": rec["round"],
                **{k: m[k] for k in METRIC_COLUMNS if k in m},
                "rho_dec": rec["rho_e"][0],
                "rho_acc": rec["rho_e"][1],
                "rho_y": rec["rho_e"][2],
                "mu_hat": mu,
                "mu_hat_e0": w.get("mu_hat_e0", mu),
                "wm_data_cum": wm_data,
                "wm_rollouts_cum": wm_rollouts,
                "real_transitions": p.get("real_transitions", 0),
            }
        )
    return rows


def summary_of(rows: list[dict[str, Any]], true_lap: float) -> dict[str, float]:
    first, last = rows[0], rows[-1]
    return {
        "rounds": float(len(rows) - 1),
        "lap_time_first_s": float(first["lap_time_s"]),
        "lap_time_last_s": float(last["lap_time_s"]),
        "lap_time_true_envelope_s": float(true_lap),
        "success_first": float(first["success"]),
        "success_last": float(last["success"]),
        "coverage_first": float(first["coverage"]),
        "coverage_last": float(last["coverage"]),
    }


def plot_evolution(
    root: Path, rows: list[dict[str, Any]], records: list[dict[str, Any]]
) -> list[Path]:
    """Fig. 5a–c of the run: lap time and speed against cumulative world-model data, the
    reachable a_x–a_y region per round against the true limit, and the interaction metrics
    against cumulative world-model rollouts."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from racing.vehicle import car_envelope
    from racing.world_model import load_episodes

    out = []
    x = [r["wm_data_cum"] for r in rows]
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    ax.plot(x, [r["lap_time_s"] for r in rows], "o-", color="C0", label="lap time")
    for r, xi in zip(rows, x, strict=True):
        ax.annotate(
            f"r{r['round']}", (xi, r["lap_time_s"]), textcoords="offset points", xytext=(4, 4)
        )
    ax.set_xlabel("cumulative world-model data D_wm [transitions]")
    ax.set_ylabel("lap time [s]", color="C0")
    ax2 = ax.twinx()
    ax2.plot(x, [r["lap_v_avg_mps"] for r in rows], "s--", color="C1", label="v_avg")
    ax2.set_ylabel("lap v_avg [m/s]", color="C1")
    ax.set_title("Fig. 5a: lap time and speed through refinement (Yas North)")
    fig.tight_layout()
    out.append(root / "fig5a.png")
    fig.savefig(out[-1], dpi=120)
    plt.close(fig)

    true = car_envelope()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    th = np.linspace(-math.pi, math.pi, 181)
    for v, ls in ((30.0, ":"), (50.0, "-")):
        vv = np.full(th.size, v)
        c = true.limits(vv).c
        rad = true.eta(np.cos(th), np.sin(th), vv) ** (-1.0 / c)
        axes[0].plot(
            rad * np.sin(th), rad * np.cos(th), "k" + ls, lw=1, label=f"true limit, {v:.0f} m/s"
        )
    for rec in records:
        ep = load_episodes([root / f"round_{rec['round']:02d}" / "deploy" / "laps.npz"])[0]
        cols = ep.ego
        axes[0].scatter(cols[::10, 8], cols[::10, 7], s=2, alpha=0.5, label=f"round {rec['round']}")
    axes[0].set_xlabel("a_y [m/s²]")
    axes[0].set_ylabel("a_x [m/s²]")
    axes[0].set_aspect("equal")
    axes[0].legend(fontsize=7, markerscale=4)
    axes[0].set_title("reached a_x–a_y per round")
    axes[1].plot([r["round"] for r in rows], [r["coverage"] for r in rows], "o-")
    axes[1].set_xlabel("round")
    axes[1].set_ylabel("coverage of the true a_x–a_y–v_x limit [-]")
    axes[1].set_ylim(0, 1)
    axes[1].set_title("Fig. 5b: reachable coverage")
    fig.tight_layout()
    out.append(root / "fig5b.png")
    fig.savefig(out[-1], dpi=120)
    plt.close(fig)

    x = [r["wm_rollouts_cum"] for r in rows]
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    ax.plot(x, [r["success"] for r in rows], "o-", label="success")
    ax.plot(
        x, [r["collision_per_interaction"] for r in rows], "s-", label="collision / interaction"
    )
    ax.set_xlabel("cumulative world-model rollouts")
    ax.set_ylabel("rate [-]")
    ax2 = ax.twinx()
    ax2.plot(x, [r["overtakes_per_lap"] for r in rows], "^--", color="C2", label="overtakes / lap")
    ax2.set_ylabel("overtakes per lap", color="C2")
    ax.legend(loc="center right", fontsize=8)
    ax.set_title("Fig. 5c: interaction through refinement (100 seeded trials)")
    fig.tight_layout()
    out.append(root / "fig5c.png")
    fig.savefig(out[-1], dpi=120)
    plt.close(fig)
    return out


def ship(root: Path, last: int, summary: dict[str, float], models: Path | None = None) -> None:
    """The last round into the shipped ``models`` folder (the repository's by default): the
    world model with its envelope, π as ``policy/world_model.npz``, and the run's summary
    and metrics as ``refine/summary.json`` and ``refine/metrics.csv``."""
    from racing.world_model import DEFAULT_BUNDLE

    dest = Path(models) if models is not None else Path(DEFAULT_BUNDLE).parent
    src = root / f"round_{last:02d}" / "models"
    for name in ("ego_dynamics.pt", "interaction.pt", "envelope.npz", "metadata.json"):
        shutil.copy(src / "world_model" / name, dest / "world_model" / name)
    shutil.copy(src / "policy" / "world_model.npz", dest / "policy" / "world_model.npz")
    index_path = dest / "policy" / "metadata.json"
    index = json.loads(index_path.read_text()) if index_path.is_file() else {}
    index["world_model"] = json.loads((src / "policy" / "metadata.json").read_text())["world_model"]
    index_path.write_text(json.dumps(index, indent=2, sort_keys=True) + "\n")
    (dest / "refine").mkdir(parents=True, exist_ok=True)
    (dest / "refine" / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    shutil.copy(root / "metrics.csv", dest / "refine" / "metrics.csv")


def refine_bars(rows: list[dict[str, Any]], summary: dict[str, float]) -> list[tuple[str, bool]]:
    """The issue's bars for a run (what, met)."""
    s = summary
    gap = (s["lap_time_last_s"] - s["lap_time_true_envelope_s"]) / s["lap_time_true_envelope_s"]
    rise = s["success_last"] - s["success_first"]
    cov = [float(r["coverage"]) for r in rows]
    grows = all(b > a for a, b in itertools.pairwise(cov))
    over = [
        int(r["round"])
        for r in rows
        if float(r["eta_env_agent_max"]) > 1.0 or float(r["eta_lim_max"]) > 1.0
    ]
    return [
        (f"{s['rounds']:.0f} rounds ≥ 4", s["rounds"] >= 4),
        (
            f"final lap {s['lap_time_last_s']:.2f} s within 2 % of the true envelope's "
            f"{s['lap_time_true_envelope_s']:.2f} s ({100 * gap:+.1f} %)",
            abs(gap) <= 0.02,
        ),
        (
            f"success {s['success_first']:.2f} → {s['success_last']:.2f}: rises ≥ 20 points "
            "or reaches ≥ 0.92",
            rise >= 0.20 - 1e-9 or s["success_last"] >= 0.92,
        ),
        (f"coverage grows every round ({', '.join(f'{c:.3f}' for c in cov)})", grows),
        (
            "no deployed round over η_env = 1 (agent's E_t) or η_lim = 1"
            + (f" (rounds {over})" if over else ""),
            not over,
        ),
    ]


def run_bars(root: str | Path) -> list[tuple[str, bool]]:
    """The bars of the run in ``root`` from its ``metrics.csv`` and ``summary.json``."""
    folder = Path(root)
    with (folder / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    return refine_bars(rows, json.loads((folder / "summary.json").read_text()))


def _doc(st: RefineSettings, rows: list[dict[str, Any]], bars: list[tuple[str, bool]]) -> str:
    table = format_table(
        ["round", "lap [s]", "lap v_avg [m/s]", "success", "collision / interaction",
         "overtakes / lap", "coverage", "ρ_e (dec, acc, y)", "μ̂ (E0's)", "η_lim max",
         "η_env max",
         "D_wm (cum.)"],
        [[r["round"], f"{r['lap_time_s']:.2f}", f"{r['lap_v_avg_mps']:.1f}",
          f"{r['success']:.2f}", f"{r['collision_per_interaction']:.3f}",
          f"{r['overtakes_per_lap']:.2f}", f"{r['coverage']:.3f}",
          f"{r['rho_dec']:.3f}, {r['rho_acc']:.3f}, {r['rho_y']:.3f}",
          f"{r['mu_hat']:.3f} ({r['mu_hat_e0']:.3f})",
          f"{r['eta_lim_max']:.2f}", f"{r['eta_env_agent_max']:.2f}", r["wm_data_cum"]]
         for r in rows],
    )  # fmt: skip
    lines = [
        f"`limitrace refine --rounds {st.rounds} --trials {st.trials} --laps {st.laps}` "
        f"(round 0 is the start; {st.trials} seeded trials and {st.laps} flying laps of Yas "
        "North per round; η from the deployed laps over 0.1 s, with the thresholds calibrated "
        "on the true envelope's laps; coverage of the true a_x–a_y–v_x limit by the round's "
        "laps):",
        "",
        table,
        "",
        *[f"- {'met' if ok else '**missed**'}: {what}" for what, ok in bars],
    ]
    return "\n".join(lines)


def refine(st: RefineSettings) -> dict[str, float]:
    loop = Refinement(st)
    records = loop.run()
    rows = metric_rows(records)
    for path, these in [(loop.root, rows)] + [
        (loop.folder(r), [rows[r]]) for r in range(len(rows))
    ]:
        with (path / "metrics.csv").open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(these)
    summary = summary_of(rows, loop.true_envelope_lap())
    (loop.root / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    for p in plot_evolution(loop.root, rows, records):
        print(f"wrote {p}")
        if st.plots:
            Path(st.plots).mkdir(parents=True, exist_ok=True)
            shutil.copy(p, Path(st.plots) / p.name)
    bars = refine_bars(rows, summary)
    for what, ok in bars:
        print(f"{'met' if ok else 'MISSED'}: {what}")
    if st.doc:
        update_doc_section(st.doc, "refine", _doc(st, rows, bars))
    if st.ship:
        ship(loop.root, st.rounds, summary)
        print("shipped the last round into models/ and models/refine/summary.json")
    return summary


def main(args: argparse.Namespace) -> int:
    try:
        st = settings_from_args(RefineSettings, args)
        summary = refine(st)
    except (FileNotFoundError, ValueError, RuntimeError) as exc:
        print(f"limitrace refine: {exc}", file=sys.stderr)
        return 2
    for k in SUMMARY_KEYS:
        print(f"{k}: {summary[k]:.4g}")
    if st.json:
        write_json(st.json, summary)
    return 0
