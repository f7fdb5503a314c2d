"""The hot swap as its consumers see it (services/harness/swap_watch.py): the replay."""

from __future__ import annotations

from typing import Any

from schemas import ActiveInstance
from services.harness.swap_watch import Sample, analyse


def _active(instance: str, epoch: float, wall: float) -> ActiveInstance:
    a = ActiveInstance(service="controller", version="v", instance=instance, epoch=epoch)
    a.header.stamp = wall
    return a


def test_the_consumer_replay_counts_gaps_and_interleaving() -> None:
    """The benchmark's replay: the switch at wall 1.0; a's message after it is skipped; one
    40 ms gap is a missed cycle in the swap window; b's messages before the switch are skipped."""
    ev: list[tuple[str, Any]] = [("fleet/active", _active("a", 1.0, 0.0))]
    ev += [("control/command", Sample(0.02 * k, 0.02 * k, "controller", "a")) for k in range(50)]
    ev += [("control/command", Sample(0.99, 0.98, "controller", "b"))]  # standby: skipped
    ev += [("fleet/active", _active("b", 2.0, 1.0))]
    ev += [("control/command", Sample(1.01, 1.0, "controller", "a"))]  # retiring: skipped
    ev += [("control/command", Sample(1.02 + 0.02 * k, 1.02 + 0.02 * k, "controller", "b"))
           for k in range(10)]  # fmt: skip
    # b works off a late backlog: two commands older than one taken, ignored, not missed
    ev += [("control/command", Sample(1.3, 1.0 + 0.1 * k, "controller", "b")) for k in (0, 1)]
    st = analyse(ev)["control/command"]
    assert st.stale == 2
    assert st.accepted == 60 and st.interleaved == 0 and st.skipped_old == 1
    assert st.missed == 1 and st.missed_swap == 1  # 0.98 → 1.02 is 40 ms
    assert st.missed_after == {"controller→v": 1}  # after the switch to b (version "v")
    assert [(round(g, 3), after) for _w, g, after in st.misses] == [(0.04, "controller→v")]
    assert abs(st.max_gap_swap_s - 0.04) < 1e-9 and st.baseline_missed == 0
