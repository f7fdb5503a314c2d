"""The localization benchmark's runs (benchmarks/localization.py): the paper's bounds."""

from __future__ import annotations

import numpy as np

from benchmarks.localization import errors, run, summarize
from schemas import SensorFault


def test_closed_loop_on_local_bus_stays_within_the_papers_bounds() -> None:
    """The controller drives on the estimate; errors far inside the paper's bounds."""
    r = run("test", duration_s=6.0)
    m = summarize(r, flying=False)
    assert m["crashed"] == 0.0 and m["samples"] > 450  # state/ego at 100 Hz
    assert m["e_lat_max_m"] < 0.3 and m["e_lon_max_m"] < 2.0
    assert m["e_v_max_mps"] < 1.8 and m["e_yaw_max_rad"] < 0.06
    assert m["e_v_median_mps"] < 0.1
    names = {x[0] for x in r.residuals}
    assert {"gnss_pos", "gnss_psi", "lidar_pos", "lidar_psi", "optical_v", "wheels_vx"} <= names


def test_a_gnss_outage_and_multipath_stay_bounded() -> None:
    faults = (
        SensorFault(sensor="gnss", kind="dropout", start=2.0, duration=2.0),
        SensorFault(sensor="gnss_heading", kind="dropout", start=2.0, duration=2.0),
        SensorFault(
            sensor="gnss", kind="outlier", start=4.5, duration=2.0, magnitude=15.0, probability=0.5
        ),
    )
    r = run("faults", duration_s=7.0, faults=faults, state_source="ground_truth")
    e = errors(r)
    k = e["t"] > 1.0
    assert np.abs(e["e_lat"][k]).max() < 0.3 and np.abs(e["e_lon"][k]).max() < 0.5
    rejected = [x for x in r.residuals if x[0] == "gnss_pos" and not x[4]]
    assert rejected, "the 15 m jumps were not gated"
