"""The scalar fast path equals the vectorised one."""

from __future__ import annotations

import math

import numpy as np
import pytest

from racing.track import load_track


@pytest.mark.parametrize("name", ["yas_north", "suzuka"])
def test_sample_point_matches_interp(name: str) -> None:
    tr = load_track(name)
    s = np.random.default_rng(0).uniform(-2 * tr.L, 3 * tr.L, 300)
    smp = tr.interp(s)
    for i, si in enumerate(s):
        p = tr.sample_point(float(si))
        got = (p.s, p.x, p.y, p.psi, p.kappa, p.w_left, p.w_right)
        want = (
            smp.s[i],
            smp.x[i],
            smp.y[i],
            smp.psi[i],
            smp.kappa[i],
            smp.w_left[i],
            smp.w_right[i],
        )
        assert np.allclose(got, want, atol=1e-9)
        x, y = p.cartesian(1.5)
        pose = tr.to_cartesian(si, 1.5)
        assert math.isclose(x, float(pose.x), abs_tol=1e-9)
        assert math.isclose(y, float(pose.y), abs_tol=1e-9)
