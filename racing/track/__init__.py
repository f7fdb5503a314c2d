"""Race tracks: centerline, widths, Frenet coordinates, track files (DESIGN §9, S10.4).

    from racing.track import load_track

    track = load_track("yas_north")           # or the path of a TUM / limitrace .csv
    p = track.to_frenet_point(x, y, s_hint)   # p.s, p.l  (l positive to the left)
    pose = track.to_cartesian(s, l)           # pose.x, pose.y, pose.psi

Conventions: ``docs/conventions.md``; file formats and the shipped circuits:
``docs/tracks.md``.
"""

from __future__ import annotations

from racing.track.analysis import (
    Corner,
    CornerSettings,
    StraightSection,
    TrackStats,
    centerline_crossings,
    find_corners,
    find_straights,
    surface_conflicts,
    track_stats,
    turning_number,
)
from racing.track.io import (
    DEFAULT_TRACK,
    TrackFormatError,
    UnknownTrackError,
    known_tracks,
    load_track,
    load_tum_csv,
    read_track_csv,
    track_path,
    write_track_csv,
)
from racing.track.track import (
    CartesianPose,
    EdgeDistances,
    FrenetCoords,
    FrenetPoint,
    Track,
    TrackError,
    TrackPoint,
    TrackSample,
    TrackSettings,
)

__all__ = [
    "DEFAULT_TRACK",
    "CartesianPose",
    "Corner",
    "CornerSettings",
    "EdgeDistances",
    "FrenetCoords",
    "FrenetPoint",
    "StraightSection",
    "Track",
    "TrackError",
    "TrackFormatError",
    "TrackPoint",
    "TrackSample",
    "TrackSettings",
    "TrackStats",
    "UnknownTrackError",
    "centerline_crossings",
    "find_corners",
    "find_straights",
    "known_tracks",
    "load_track",
    "load_tum_csv",
    "read_track_csv",
    "surface_conflicts",
    "track_path",
    "track_stats",
    "turning_number",
    "write_track_csv",
]
