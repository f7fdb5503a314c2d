"""The closed-loop evaluation harness: seeded, deterministic (but for timings), complete."""

from __future__ import annotations

import math

from benchmarks.perception import EvaluationSettings, evaluate

TIMINGS = {"latency_ms", "frame_p50_ms", "frame_p95_ms", "radar_p95_ms"}
REQUIRED = {
    "recall_0_50",
    "precision_0_50",
    "pos_rmse_m",
    "vel_rmse_mps",
    "id_switches_per_min",
    "frame_p95_ms",
}


def test_a_short_evaluation_is_deterministic_and_complete() -> None:
    st = EvaluationSettings(seeds=(3,), duration_s=2.0, snapshot_t=1.5)
    calls: list[tuple[float, float]] = []
    a = evaluate(st, progress=lambda done, total: calls.append((done, total)))
    b = evaluate(st)
    fa, fb = a.to_flat(), b.to_flat()
    assert fa.keys() >= REQUIRED
    assert {k: v for k, v in fa.items() if k not in TIMINGS} == {
        k: v for k, v in fb.items() if k not in TIMINGS
    }
    assert calls and calls[-1][1] == 2.0 and all(d <= t for d, t in calls)
    assert a.sweeps == 15  # 10 Hz from warm-up 0.5 s to 2 s
    assert fa["recall_0_50"] == 1.0 and fa["precision_0_50"] == 1.0
    assert fa["pos_rmse_m"] < 0.3 and math.isfinite(fa["vel_rmse_mps"])
    assert a.snapshot is not None and a.snapshot.frame.boxes
