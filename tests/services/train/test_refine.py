"""``limitrace refine`` (services/train/refine.py): the identified envelope, the deployed limit
indicators against known answers, the run's summary, and a small run end to end that
resumes and ships."""

from __future__ import annotations

import csv
import json
import math
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from racing.vehicle import Envelope, car_envelope
from racing.world_model.limits import LimitSettings, r_des
from services.harness.laps import LapRecord
from services.train.refine import (
    SUMMARY_KEYS,
    RefineSettings,
    calibrated_limits,
    deployed_limits,
    e0_friction,
    identified_envelope,
    metric_rows,
    refine,
    refine_bars,
    ship,
    summary_of,
)

REPO = Path(__file__).resolve().parents[3]


def test_the_identified_envelope_of_the_true_friction_is_the_cars_own() -> None:
    mine, true = identified_envelope(1.0), car_envelope().E0
    for k in ("speeds", "a_x_max_acc", "a_x_max_dec", "a_y_max", "c"):
        np.testing.assert_allclose(getattr(mine, k), getattr(true, k), rtol=1e-12)


def test_a_lower_identified_friction_gives_a_smaller_envelope() -> None:
    low, true = identified_envelope(0.8), car_envelope().E0
    assert np.all(low.a_y_max < true.a_y_max)
    # braking is the tire's until the brakes' torque caps it at high speed
    assert np.all(low.a_x_max_dec <= true.a_x_max_dec + 1e-9)
    assert low.a_x_max_dec[0] < true.a_x_max_dec[0]
    assert np.all(low.a_x_max_acc <= true.a_x_max_acc + 1e-9)  # the engine is not the tire


def _record(n: int = 200, *, e_y: float = 0.25, alpha: float = 0.05) -> LapRecord:
    """A steady corner at 30 m/s: half the lateral limit, the yaw rate the steering asks."""
    rec = LapRecord()
    E = car_envelope()
    v, delta = 30.0, 0.02
    a_y = 0.5 * float(E.limits(np.array([v])).a_y[0])
    r = float(r_des(v, delta, LimitSettings()))
    for i in range(n):
        rec.t.append(i * 0.02)
        rec.s.append(i * 0.6)
        rec.vx.append(v)
        rec.a_x.append(0.0)
        rec.a_y.append(a_y)
        rec.e_y.append(e_y)
        rec.e_v.append(0.0)
        rec.r_err.append(0.0)
        rec.r.append(r)
        rec.delta.append(delta)
        rec.eta_env.append(0.0)
        rec.solve_ms.append(0.1)
        rec.slip_ratio.append((0.0,) * 4)
        rec.slip_angle.append((alpha,) * 4)
    return rec


def test_deployed_limits_known_answers() -> None:
    E = car_envelope()
    m = deployed_limits(_record(), E, E, t_from=0.0)
    assert m["eta_control_max"] == pytest.approx(0.5)  # 0.25 m of e_y^th = 0.5 m
    assert m["eta_tire_max"] == pytest.approx(0.5)  # 0.05 rad of s_y^th = 0.1 rad
    assert m["eta_stability_max"] == pytest.approx(0.0, abs=1e-9)
    assert m["eta_lim_max"] == pytest.approx(0.5)
    c = float(E.limits(np.array([30.0])).c[0])
    assert m["eta_env_true_max"] == pytest.approx(0.5**c)  # η_env of eq. supp_eta_env_explicit
    # against a smaller agent envelope the same driving uses more of it
    small = Envelope(E.E0, rho_e=(0.5, 0.5, 0.5))
    assert deployed_limits(_record(), small, E, 0.0)["eta_env_agent_max"] == pytest.approx(1.0)
    assert 0.0 < m["coverage"] < 0.1  # one speed bin, one direction
    with pytest.raises(ValueError, match="out-lap"):
        deployed_limits(_record(), E, E, t_from=1e6)


def test_one_noisy_sample_is_not_an_excursion() -> None:
    rec = _record()
    rec.e_y[100] = 1.0  # one 20 ms sample at η_control = 2
    m = deployed_limits(rec, car_envelope(), car_envelope(), 0.0)
    assert m["eta_control_max"] == pytest.approx((4 * 0.5 + 2.0) / 5)  # over 0.1 s: 0.8
    rec.e_y[100:110] = [1.0] * 10  # 0.2 s of it is one
    assert deployed_limits(rec, car_envelope(), car_envelope(), 0.0)["eta_control_max"] == 2.0


def test_thresholds_calibrated_on_the_true_envelope_are_never_below_the_defaults() -> None:
    """0.2 s of a 0.15 rad/s yaw-rate mismatch on the car at its limit makes r^th 0.15 and
    that lap's η_stability 1; e_y (0.25 m) and e_v (0) stay under their defaults."""
    rec = _record()
    rec.r[100:110] = [v + 0.15 for v in rec.r[100:110]]
    st = calibrated_limits(rec, 0.0)
    d = LimitSettings()
    assert st.r_th == pytest.approx(0.15)
    assert (st.e_y_th, st.e_v_th, st.s_x_th, st.s_y_th) == (d.e_y_th, d.e_v_th, d.s_x_th, d.s_y_th)
    E = car_envelope()
    assert deployed_limits(rec, E, E, 0.0)["eta_stability_max"] == pytest.approx(1.5)
    assert deployed_limits(rec, E, E, 0.0, st)["eta_stability_max"] == pytest.approx(1.0)
    # a lap that stays under the defaults keeps them
    assert calibrated_limits(_record(), 0.0) == d


def test_e0_is_reidentified_only_when_the_friction_clearly_moves() -> None:
    assert e0_friction(0.857, 0.862, 0.02) == 0.862  # a refit's wander
    assert e0_friction(0.80, 0.862, 0.02) == 0.80  # the data moved it
    assert e0_friction(0.90, 0.862, 0.02) == 0.90
    assert e0_friction(0.857, 0.862, 0.0) == 0.857  # tol 0: every refit


def _records() -> list[dict]:
    def rec(r: int, lap: float, success: float, cov: float, wm: int) -> dict:
        metrics = {"lap_time_s": lap, "lap_v_avg_mps": 3000 / lap, "success": success,
                   "collision_per_interaction": 0.1, "overtakes_per_lap": 2.0,
                   "scenario_v_avg_mps": 40.0, "coverage": cov, "eta_lim_max": 0.9,
                   "eta_env_agent_max": 0.8, "eta_env_true_max": 0.7}  # fmt: skip
        out = {"round": r, "rho_e": [0.8 + r / 10] * 3, "metrics": metrics}
        if r:
            out |= {
                "world_model": {"mu_hat": 0.86},
                "policy": {"wm_transitions": wm, "wm_outcomes": {"success": 3, "collision": 1}},
                "envelope": {"wm_rollouts": 100},
            }
        else:
            out["start"] = {"mu_hat": 0.85}
        return out

    return [rec(0, 66.0, 0.6, 0.3, 0), rec(1, 62.0, 0.7, 0.35, 50), rec(2, 59.0, 0.8, 0.4, 70)]


def test_the_summary_has_the_documented_keys_and_counts_world_model_data() -> None:
    rows = metric_rows(_records())
    assert [r["wm_data_cum"] for r in rows] == [0, 50, 120]
    assert [r["wm_rollouts_cum"] for r in rows] == [0, 104, 208]
    assert [r["mu_hat"] for r in rows] == [0.85, 0.86, 0.86]
    s = summary_of(rows, 58.0)
    assert tuple(s) == SUMMARY_KEYS
    assert s == {
        "rounds": 2.0, "lap_time_first_s": 66.0, "lap_time_last_s": 59.0,
        "lap_time_true_envelope_s": 58.0, "success_first": 0.6, "success_last": 0.8,
        "coverage_first": 0.3, "coverage_last": 0.4,
    }  # fmt: skip


def test_from_round_moves_the_rounds_to_recompute_aside(tmp_path: Path) -> None:
    from services.train.refine import Refinement

    for r in range(3):
        (tmp_path / f"round_{r:02d}").mkdir()
        (tmp_path / f"round_{r:02d}" / "round.json").write_text("{}")
    Refinement(RefineSettings(rounds=2, from_round=1, out=str(tmp_path))).set_aside()
    assert (tmp_path / "round_00" / "round.json").is_file()
    assert not (tmp_path / "round_01").exists() and not (tmp_path / "round_02").exists()
    assert (tmp_path / "round_01.replaced" / "round.json").is_file()
    assert (tmp_path / "round_02.replaced" / "round.json").is_file()


def test_bad_settings_are_refused() -> None:
    bad_settings = ({"rounds": 0}, {"trials": 0}, {"rho_start": 3.0}, {"passes": -1},
                    {"rounds": 2, "from_round": 3}, {"max_checks": 0}, {"mu_tol": 0.6},
                    {"redeploy": True, "from_round": 1})  # fmt: skip
    for bad in bad_settings:
        with pytest.raises(ValueError):
            RefineSettings(**bad)  # type: ignore[arg-type]


def test_a_small_refinement_runs_resumes_and_ships(tmp_path: Path) -> None:
    """One round after the start, two trials and one lap each: every round's folder, the
    metrics, the summary and the figures; a second call reuses the rounds on record; the
    last round ships into a copy of models/."""
    st = RefineSettings(
        rounds=1, trials=2, laps=1, wm_episodes=2, policy_steps=20, dyn_epochs=1, int_epochs=1,
        passes=1, dyn_original=2, max_checks=2, out=str(tmp_path / "run"),
    )  # fmt: skip
    summary = refine(st)
    run = tmp_path / "run"
    for r in (0, 1):
        rnd = run / f"round_{r:02d}"
        rec = json.loads((rnd / "round.json").read_text())
        assert rec["round"] == r and len(rec["metrics"]["data_hash"]) == 64
        assert (rnd / "models" / "world_model" / "envelope.npz").is_file()
        assert (rnd / "models" / "policy" / "world_model.npz").is_file()
        with (rnd / "deploy" / "trials.csv").open() as f:
            assert len(list(csv.DictReader(f))) == 2
    r1 = json.loads((run / "round_01" / "round.json").read_text())
    assert (run / "round_01" / "explore.csv").is_file()
    assert r1["envelope"]["explore_steps"] == 12
    # the deployed check kept a factor that passed it, or fell back to the last one
    checks = r1["envelope"]["deployed_checks"]
    assert 1 <= len(checks) <= st.max_checks and (
        any(c["accepted"] for c in checks) or r1["rho_e"] == r1["envelope"]["rho_e_before"]
    )
    start = json.loads((run / "round_00" / "round.json").read_text())
    assert start["rho_e"] == [0.8, 0.8, 0.8] and start["start"]["policy"] == "bc"
    assert tuple(summary) == SUMMARY_KEYS
    assert summary["rounds"] == 1.0 and 50.0 < summary["lap_time_true_envelope_s"] < 70.0
    true = json.loads((run / "true_envelope.json").read_text())
    assert true["limits"]["r_th"] >= LimitSettings().r_th and true["laps"] == 1
    assert true["indicators"]["eta_stability_max"] <= 1.0 + 1e-9  # calibrated on these laps
    # the conservative start drives under 0.8 of an envelope identified below the car's own
    assert summary["lap_time_first_s"] > summary["lap_time_true_envelope_s"] + 3.0
    assert all(math.isfinite(v) for v in summary.values())
    assert json.loads((run / "summary.json").read_text()) == summary
    for fig in ("fig5a.png", "fig5b.png", "fig5c.png"):
        assert (run / fig).stat().st_size > 1000

    again = refine(st)  # every round on record: nothing reruns
    assert again == summary
    assert (run / "round_01" / "metrics.csv").is_file()

    # the last round deployed again (the same code: the same trials), the old one kept
    assert refine(replace(st, redeploy=True)) == summary
    r1_again = json.loads((run / "round_01" / "round.json").read_text())
    assert (run / "round_01" / "deploy.replaced" / "trials.csv").is_file()
    assert (run / "round_01" / "deploy" / "trials.csv").is_file()
    before = r1_again["redeployed"]["metrics_before"]
    assert before["success"] == r1_again["metrics"]["success"] == r1["metrics"]["success"]
    assert before["lap_time_s"] == r1_again["metrics"]["lap_time_s"]

    models = tmp_path / "models"
    shutil.copytree(REPO / "models", models)
    ship(run, 1, summary, models)
    assert json.loads((models / "refine" / "summary.json").read_text()) == summary
    from racing.world_model import load_envelope

    assert load_envelope(models / "world_model").rho_e == tuple(r1["rho_e"])
    index = json.loads((models / "policy" / "metadata.json").read_text())
    assert index["world_model"]["refine_round"] == 1 and "bc" in index


def test_the_bars_of_a_run() -> None:
    rows = metric_rows(_records())
    bars = refine_bars(rows, summary_of(rows, 58.0))
    assert [ok for _, ok in bars] == [
        False,  # 2 rounds, not 4
        True,  # 59.0 s is within 2 % of 58.0 s
        True,  # 0.6 → 0.8 is 20 points
        True,  # 0.3 → 0.35 → 0.4
        True,  # no deployed round over 1
    ]
    rows[1]["coverage"] = 0.3  # a round that did not grow
    rows[2]["eta_env_agent_max"] = 1.05  # and one over its envelope
    rows[2]["lap_time_s"] = 60.0
    bars = refine_bars(rows, summary_of(rows, 58.0))
    assert [ok for _, ok in bars][1:] == [False, True, False, False]
    assert "rounds [2]" in bars[4][0]
