"""Is anything missing from a recording? Checked against the publishers' own counters.

Every publisher numbers its messages per topic (``header.seq`` from 0) and reports, in its
``fleet/health/{service}`` at 1 Hz, how many it has published per topic
(``Health.topics[topic].published``); the recording holds those health messages too. Between
the first and the last health report of an instance that the recording holds, with counts
N₁ and N₂, the instance published exactly the messages numbered N₁ … N₂ − 1 on that topic:
each one missing from the file is a message lost.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import msgpack

from schemas import DecodeError, Health, decode

from .files import MSGPACK, read_recording, relative_topic

__all__ = ["Completeness", "TopicCount", "completeness"]


@dataclass
class TopicCount:
    published: int = 0  # by the publishers' counters, between their first and last report
    recorded: int = 0  # of those, in the file

    @property
    def lost(self) -> int:
        return self.published - self.recorded


@dataclass
class Completeness:
    topics: dict[str, TopicCount] = field(default_factory=dict)
    messages: int = 0  # bus messages in the files
    bytes: int = 0  # their payload [B]
    span_s: float = 0.0  # [s] wall time from the first to the last message
    truncated: list[str] = field(default_factory=list)

    @property
    def lost(self) -> int:
        return sum(c.lost for c in self.topics.values())

    @property
    def published(self) -> int:
        return sum(c.published for c in self.topics.values())


def _header(payload: bytes) -> tuple[int, str] | None:
    """(seq, instance) of a payload, without validating the message."""
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=False, ext_hook=lambda c, d: None)
        h = obj["header"]
        return int(h["seq"]), str(h["instance"])
    except Exception:  # anything that is not a message with a header: not counted
        return None


def completeness(paths: Iterable[str | Path]) -> Completeness:
    """Per wire topic, the messages the publishers report between their first and last
    recorded health and how many of them the files hold (files in time order)."""
    seqs: dict[tuple[str, str], set[int]] = defaultdict(set)  # (topic, instance) → seqs
    first: dict[tuple[str, str], int] = {}  # (topic, instance) → published at first report
    last: dict[tuple[str, str], int] = {}
    out = Completeness()
    t_min, t_max = None, None
    for path in paths:
        for m in read_recording(path, on_truncated=out.truncated.append):
            rel = relative_topic(m.topic)
            if m.encoding != MSGPACK or rel is None:
                continue
            out.messages += 1
            out.bytes += len(m.payload)
            t_min = m.log_time if t_min is None else min(t_min, m.log_time)
            t_max = m.log_time if t_max is None else max(t_max, m.log_time)
            hdr = _header(m.payload)
            if hdr is None:
                continue
            seqs[(rel[1], hdr[1])].add(hdr[0])
            if rel[1].startswith("fleet/health/"):
                try:
                    h = decode(m.payload, Health)
                except DecodeError:
                    continue
                for name, st in h.topics.items():
                    k = (name, h.instance)
                    first.setdefault(k, st.published)
                    last[k] = st.published
    for k, n1 in first.items():
        n2 = last[k]
        if n2 <= n1:
            continue
        c = out.topics.setdefault(k[0], TopicCount())
        c.published += n2 - n1
        c.recorded += sum(1 for s in seqs.get(k, ()) if n1 <= s < n2)
    if t_min is not None and t_max is not None:
        out.span_s = (t_max - t_min) / 1e9
    return out
