"""The circuit as services get it: the ``sim/track`` queryable, turned into a Track."""

from __future__ import annotations

from racing.track import Track, TrackSettings
from schemas import TrackGeometry, TrackRequest
from services.runtime import Node

__all__ = ["query_track", "track_from_geometry"]


def track_from_geometry(geo: TrackGeometry) -> Track:
    """The Track of a ``sim/track`` reply. The geometry is the samples of a validated
    track, so widths the source clipped to the fold limit (Spa's La Source) are clipped
    again rather than rejected: re-fitting the spline to the samples moves them across
    the limit by round-off."""
    settings = TrackSettings(clip_widths=True)
    return Track(geo.x, geo.y, geo.w_left, geo.w_right, name=geo.name, settings=settings)


def query_track(node: Node, *, timeout: float) -> Track | None:
    """Ask ``sim/track`` once; None if nobody answered within ``timeout`` [s]."""
    geo = node.query("sim/track", TrackRequest(), timeout=timeout)
    return None if geo is None else track_from_geometry(geo)
