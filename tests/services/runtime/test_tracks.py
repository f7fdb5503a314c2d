"""The circuit as a service gets it over ``sim/track``: every shipped one survives it."""

from __future__ import annotations

import numpy as np
import pytest

from racing.track import known_tracks, load_track
from schemas import TrackGeometry, decode, encode
from services.nodes.sim_bridge import track_geometry
from services.runtime.tracks import track_from_geometry


@pytest.mark.parametrize("name", known_tracks())
def test_every_shipped_circuit_survives_the_sim_track_reply(name: str) -> None:
    """The reply's samples rebuild the same circuit. Widths clipped at the fold limit
    (Spa's La Source, Yas Marina's hairpin) stay clipped instead of failing the rebuild
    by round-off (the controller could not start on Spa)."""
    track = load_track(name)
    geo = decode(encode(track_geometry(track)), TrackGeometry)
    back = track_from_geometry(geo)
    assert back.name == track.name and pytest.approx(track.L, rel=1e-4) == back.L
    s = np.linspace(0.0, track.L, 400, endpoint=False)
    a, b = track.interp(s), back.interp(s)
    assert np.max(np.hypot(a.x - b.x, a.y - b.y)) < 0.05
    assert np.max(np.abs(a.w_left - b.w_left)) < 0.05
