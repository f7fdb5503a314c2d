"""The circuit as services get it: the ``sim/track`` queryable, turned into a Track."""

from __future__ import annotations

from racing.track import Track
from schemas import TrackGeometry, TrackRequest
from services.runtime import Node

__all__ = ["query_track", "track_from_geometry"]


def track_from_geometry(geo: TrackGeometry) -> Track:
    return Track(geo.x, geo.y, geo.w_left, geo.w_right, name=geo.name)


def query_track(node: Node, *, timeout: float) -> Track | None:
    """Ask ``sim/track`` once; None if nobody answered within ``timeout`` [s]."""
    geo = node.query("sim/track", TrackRequest(), timeout=timeout)
    return None if geo is None else track_from_geometry(geo)
