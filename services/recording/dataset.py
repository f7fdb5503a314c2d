"""D_real from MCAP recordings of the fleet (S7.1): the episodes ``limitrace record`` writes,
made from what the fleet saw (docs/recording.md). An episode holds the truth from its
start to its end, as ``limitrace record`` writes it: the car waiting before a reset and
standing after the end are not part of it.

A recording's ``sim/ground_truth`` (the true states of every car, at the simulator's
``--truth-hz``), ``control/command`` (the commands the car received) and ``sim/episode`` (which
scenario or practice session ran, its seed, track and μ) become one
:class:`racing.world_model.RecordedEpisode` per episode of the recording, through the same
:func:`services.train.record.episode_arrays` as the LocalBus recorder's episodes. An episode
splits where the episode id changes or the simulated time goes back (a reset).
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from schemas import ControlCommand, DecodeError, Episode, GroundTruth, decode

from .files import read_recording, recording_files, relative_topic

__all__ = ["episodes_from_recordings", "recordings_hash"]

TOPICS = ("sim/ground_truth", "control/command", "sim/episode")
MIN_EPISODE_S = 4.0  # [s] shorter episodes hold no window of history and a 3 s future


@dataclass
class _Segment:
    truth: list[GroundTruth] = field(default_factory=list)
    cmds: list[tuple[float, float, float, float]] = field(default_factory=list)  # t, a_x, δ, t_u
    episode: Episode | None = None
    end: float = math.inf  # [s] stamp of its first sim/episode with a final status

    def _start(self) -> float:
        assert self.episode is not None
        return self.episode.header.stamp - self.episode.t  # [s] when the episode began

    def driven(self) -> list[GroundTruth]:
        """The truth of the episode itself: from its start (stamp − t of its sim/episode)
        to its end, without the samples before the reset (the car waiting, or the episode
        before) or after it ended (a car that stands)."""
        if self.episode is None:
            return []
        start = self._start() + 1e-9  # a state of that time may still be the car of the
        # episode before (published before the reset)
        return [g for g in self.truth if start < g.header.stamp <= self.end + 1e-9]

    def applied(self) -> list[tuple[float, float, float]]:
        """The commands ``(stamp [s], a_x, δ)`` in time order that the sim_bridge applied
        in this episode: not those computed for the car of the episode before (their state
        stamp ``t_u`` is older than the episode), which it drops."""
        if self.episode is None:
            return []
        start = self._start() - 1e-9
        return sorted((t, a, d) for t, a, d, t_u in self.cmds if not 0.0 < t_u < start)


def _segments(path: Path) -> list[_Segment]:
    out = [_Segment()]
    episode_id: int | None = None
    last_t = -math.inf
    for m in read_recording(path, topics=TOPICS):
        rel = relative_topic(m.topic)
        name = rel[1] if rel else ""
        try:
            if name == "sim/episode":
                ep = decode(m.payload, Episode)
                if episode_id is not None and ep.episode_id != episode_id and out[-1].truth:
                    # what arrived of the new episode before its first sim/episode goes with it
                    start, prev = ep.header.stamp - ep.t - 1e-9, out[-1]
                    seg = _Segment(
                        truth=[g for g in prev.truth if g.header.stamp >= start],
                        cmds=[c for c in prev.cmds if c[0] >= start],
                    )
                    prev.truth = [g for g in prev.truth if g.header.stamp < start]
                    prev.cmds = [c for c in prev.cmds if c[0] < start]
                    out.append(seg)
                    last_t = seg.truth[-1].header.stamp if seg.truth else -math.inf
                episode_id = ep.episode_id
                out[-1].episode = ep
                if ep.status.value not in ("idle", "running"):
                    out[-1].end = min(out[-1].end, ep.header.stamp)
            elif name == "sim/ground_truth":
                g = decode(m.payload, GroundTruth)
                t = g.header.stamp
                if t < last_t - 1e-9 and out[-1].truth:  # a reset without an episode message
                    out.append(_Segment(episode=out[-1].episode))
                if t > last_t:
                    out[-1].truth.append(g)
                    last_t = t
                elif t == last_t:  # the newest state of that time: the reset's, not the end's
                    out[-1].truth[-1] = g
            elif name == "control/command":
                c = decode(m.payload, ControlCommand)
                out[-1].cmds.append((c.header.stamp, c.a_x, c.delta, c.state_stamp))
        except DecodeError:
            continue  # a sample of another version: left out, like a subscriber would
    return out


def recordings_hash(paths: Iterable[str | Path]) -> str:
    """sha256 over the recordings' bytes, in name order (the data hash the models cite)."""
    h = hashlib.sha256()
    for p in recording_files(paths):
        with p.open("rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def episodes_from_recordings(
    paths: Iterable[str | Path], *, min_s: float = MIN_EPISODE_S
) -> list[Any]:
    """The episodes of MCAP recordings (files, or folders of ``*.mcap``), as
    :class:`racing.world_model.RecordedEpisode`; episodes shorter than ``min_s`` [s] or
    without a track are left out. Raises FileNotFoundError when none remains."""
    import numpy as np

    from racing.track import load_track
    from racing.world_model import EGO_COLUMNS, WORLD_COLUMNS, RecordedEpisode
    from services.train.record import episode_arrays

    files = recording_files(paths)
    episodes = []
    tracks: dict[str, Any] = {}
    for path in files:
        for k, seg in enumerate(_segments(path)):
            truth = seg.driven()
            if len(truth) < 2 or seg.episode is None:
                continue
            t = np.array([g.header.stamp for g in truth])
            if t[-1] - t[0] < min_s:
                continue
            hz = float(1.0 / np.median(np.diff(t)))
            name = seg.episode.track
            if name not in tracks:
                tracks[name] = load_track(name)
            ego, world, action = episode_arrays(truth, seg.applied(), tracks[name], hz)
            meta = {
                "seed": seg.episode.seed,
                "track": name,
                "kind": seg.episode.kind,
                "mu": seg.episode.mu,
                "status": seg.episode.status.value,
                "reason": seg.episode.reason,
                "source": f"{path.name}#{k}",
                "ego_hz": hz,
                "ego_columns": list(EGO_COLUMNS),
                "world_columns": list(WORLD_COLUMNS),
            }
            episodes.append(RecordedEpisode(path, ego, world, action, meta))
    if not episodes:
        raise FileNotFoundError(
            f"no episode of at least {min_s:g} s with sim/ground_truth and sim/episode in "
            f"{[str(p) for p in files]} (record with LIMITRACE_RECORD=1)"
        )
    return episodes
