"""``limitrace train world-model``: rebuild the shipped world model (S7.2, DESIGN §7).

1. data: the recorded episodes in ``--data`` (training) and ``--test`` (held out); a folder
   without a manifest is recorded first (``limitrace record`` with the default seeds);
2. ego dynamics (S4.1, eq. supp_s7_update_dyn): the model with the residual, and the
   backbone alone (the ablation), both evaluated on the held-out episodes;
3. E0 by Algorithm alg_nominal_ggv, checked against the recorded accelerations (the tire's
   peak is not identifiable from driving below the limit, see ``docs/world_model.md``);
4. interaction (S4.2, eq. supp_s7_update_int), evaluated against constant velocity;
5. the bundle (``racing.world_model.bundle``) with metadata: the command, the seed, both
   data hashes, every metric and the training times.

Seeded and deterministic on CPU; one progress line per stage.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, dataclass, replace
from datetime import UTC, datetime
from typing import Any

from benchmarks.report import progress_bar
from services.runtime.settings import add_settings_args, settings_from_args
from services.train.record import TEST_SEEDS, TRAIN_SEEDS, ensure_recorded

__all__ = [
    "TrainWorldModelSettings",
    "add_arguments",
    "epoch_bar",
    "main",
    "train",
    "training_episodes",
]

DEFAULT_TRAIN = "data/world_model/train"
DEFAULT_TEST = "data/world_model/test"


@dataclass(frozen=True)
class TrainWorldModelSettings:
    """``limitrace train world-model``: the data, the bundle and the seeded training run."""

    data: str = DEFAULT_TRAIN  # training episodes (recorded if absent)
    test: str = DEFAULT_TEST  # held-out episodes (recorded if absent)
    out: str = "models/world_model"  # bundle folder to write
    seed: int = 0  # seed of initialisation and shuffling
    epochs_scale: float = 1.0  # × the default epochs
    threads: int = 1  # torch threads (1: bitwise reproducible)
    recordings: tuple[str, ...] = ()  # MCAP recordings of the fleet to train on, not --data

    def __post_init__(self) -> None:
        if not self.epochs_scale > 0:
            raise ValueError(f"--epochs-scale must be > 0, not {self.epochs_scale}")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_settings_args(p, TrainWorldModelSettings)
    p.add_argument(
        "--from",
        dest="recordings",
        nargs="+",
        default=argparse.SUPPRESS,
        metavar="FILE",
        help="train on MCAP recordings of the fleet (files or folders; same as --recordings)",
    )


def training_episodes(run: TrainWorldModelSettings) -> tuple[list[Any], dict[str, Any]]:
    """The training episodes and their data record (folder or files, hash, count): from the
    MCAP recordings if given, else from the npz folder (recorded first if absent)."""
    from racing.world_model import load_episodes
    from services.recording.dataset import episodes_from_recordings, recordings_hash

    if run.recordings:
        eps = episodes_from_recordings(run.recordings)
        return eps, {
            "recordings": list(run.recordings),
            "data_hash": recordings_hash(run.recordings),
            "episodes": len(eps),
        }
    man = ensure_recorded(run.data, TRAIN_SEEDS)
    eps = load_episodes(run.data)
    return eps, {"folder": run.data, "data_hash": man["data_hash"], "episodes": len(eps)}


def epoch_bar(label: str, total: int) -> Any:
    t0 = time.perf_counter()

    def progress(epoch: int, loss: float) -> None:
        progress_bar(
            epoch + 1,
            total,
            f"{label}: epoch {epoch + 1}/{total}, loss {loss:.4g} "
            f"({time.perf_counter() - t0:.0f} s)",
        )

    return progress


def train(run: TrainWorldModelSettings) -> dict[str, Any]:
    """Run the stages; returns the bundle's metadata."""
    import numpy as np
    import torch

    from racing.vehicle import (
        CAR_C_RULE,
        Envelope,
        NominalSettings,
        VehicleParams,
        dynamics_params,
        nominal_envelope,
    )
    from racing.world_model import (
        EGO_COLUMNS,
        WorldModelBundle,
        ego_sequence,
        load_episodes,
        save_bundle,
    )
    from racing.world_model import dynamics as dyn
    from racing.world_model import interaction as inter

    torch.set_num_threads(max(1, run.threads))
    train_eps, train_data = training_episodes(run)
    man_test = ensure_recorded(run.test, TEST_SEEDS)
    test_eps = load_episodes(run.test)
    t_all = time.perf_counter()

    # ---- ego dynamics, with and without the residual
    base = dyn.DynamicsSettings(seed=run.seed)
    base = replace(base, epochs=max(1, round(base.epochs * run.epochs_scale)))
    ablation = replace(base, use_residual=False, epochs=max(1, round(15 * run.epochs_scale)))
    seq_train = [ego_sequence(ep, base.dt) for ep in train_eps]
    seq_test = [ego_sequence(ep, base.dt) for ep in test_eps]
    models: dict[str, Any] = {}
    reports: dict[str, Any] = {}
    for name, st in (("residual", base), ("backbone", ablation)):
        t0 = time.perf_counter()
        model = dyn.EgoDynamicsModel(st)
        rep = dyn.train_dynamics(
            model, seq_train, st, progress=epoch_bar(f"ego dynamics ({name})", st.epochs)
        )
        print()
        held = {
            f"{horizon_s:g}s": asdict(
                dyn.evaluate_rmse(model, seq_test, horizon=round(horizon_s / st.dt))
            )
            for horizon_s in (0.5, 1.0)
        }
        models[name] = model
        reports[name] = {
            "train_s": time.perf_counter() - t0,
            "held_out_rmse": held,
            "params": asdict(rep.params),
            "epoch_losses": list(rep.epoch_losses),
        }

    # ---- E0 by Alg. alg_nominal_ggv. The tire's peak is not identifiable from driving below
    # the limit (the fitted tanh tire's μ̂ comes out ~0.8): E0(μ̂) would put a tenth of the
    # recorded, controlled samples outside it. So E0 keeps the plant's θ, and the recorded
    # data checks it (η_env of every training sample against E0).
    t0 = time.perf_counter()
    mu_hat = reports["residual"]["params"]["mu"]
    E0 = nominal_envelope(
        dynamics_params(VehicleParams()), settings=NominalSettings(c_rule=CAR_C_RULE)
    ).E0
    env0 = Envelope(E0)
    ego = np.concatenate([ep.ego for ep in train_eps])
    vx, ax_, ay_ = (
        ego[:, EGO_COLUMNS.index("vx")],
        ego[:, EGO_COLUMNS.index("a_x")],
        ego[:, EGO_COLUMNS.index("a_y")],
    )
    eta = env0.eta(ax_, ay_, np.maximum(vx, 1.0))
    lim = env0.limits(np.maximum(vx, 1.0))
    envelope_meta = {
        "source": "Algorithm alg_nominal_ggv on the plant's theta_dyn",
        "mu_hat_backbone": mu_hat,
        "data_eta_env_p50": float(np.percentile(eta, 50)),
        "data_eta_env_p99": float(np.percentile(eta, 99)),
        "data_frac_ay_above_mu_hat_limit": float(np.mean(np.abs(ay_) > mu_hat * lim.a_y)),
        "compute_s": time.perf_counter() - t0,
    }

    # ---- interaction
    t0 = time.perf_counter()
    ist = inter.InteractionSettings(seed=run.seed)
    if hasattr(ist, "epochs"):
        ist = replace(ist, epochs=max(1, round(ist.epochs * run.epochs_scale)))
    imodel = inter.InteractionModel(ist)
    irep = inter.train_interaction(
        imodel, train_eps, ist, progress=epoch_bar("interaction", getattr(ist, "epochs", 1))
    )
    print()
    imetrics = inter.evaluate(imodel, test_eps)
    inter_s = time.perf_counter() - t0

    source = f"--from {' '.join(run.recordings)}" if run.recordings else f"--data {run.data}"
    command = (
        f"limitrace train world-model {source} --test {run.test} --out {run.out} --seed {run.seed}"
    )
    metadata = {
        "version": datetime.now(UTC).strftime("%Y%m%d")
        + f"-s{run.seed}-"
        + train_data["data_hash"][:8],
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "command": command,
        "seed": run.seed,
        "data": {
            "train": train_data,
            "test": {
                "folder": run.test,
                "data_hash": man_test["data_hash"],
                "episodes": len(test_eps),
            },
        },
        "dynamics": {
            "settings": json.loads(json.dumps(asdict(base), default=list)),
            **reports["residual"],
        },
        "dynamics_backbone_only": reports["backbone"],
        "envelope": envelope_meta,
        "interaction": {
            "settings": json.loads(json.dumps(asdict(ist), default=list)),
            "held_out": asdict(imetrics),
            "train_s": inter_s,
            "report": getattr(irep, "metadata", {}),
        },
        "total_train_s": time.perf_counter() - t_all,
    }
    bundle = WorldModelBundle(models["residual"], imodel, E0, metadata)
    out = save_bundle(bundle, run.out)
    dyn.save(models["backbone"], out / "ego_dynamics_backbone.pt", reports["backbone"])
    return metadata


def main(args: argparse.Namespace) -> int:
    st = settings_from_args(TrainWorldModelSettings, args)
    try:
        meta = train(st)
    except (FileNotFoundError, ValueError, RuntimeError) as exc:
        print(f"limitrace train world-model: {exc}")
        return 2
    r = meta["dynamics"]["held_out_rmse"]
    i = meta["interaction"]["held_out"]
    print(f"wrote {st.out} ({meta['version']}) in {meta['total_train_s']:.0f} s")
    print(f"held-out ego RMSE: {json.dumps(r)}")
    print(f"held-out interaction: {json.dumps(i)}")
    return 0
