"""The fleet's nodes on one LocalBus in this process, with a recorder: the stack that tests,
benchmarks, ``limitrace record`` and training drive (DESIGN §3, deterministic and seeded).

:class:`Stack` holds the bus, the ``sim_bridge`` node and whatever other nodes the caller
adds; :meth:`Stack.control` drives the simulator through ``sim/control``;
:meth:`Stack.run` advances simulated time until a condition holds. :class:`Tape` records
topics; :class:`TruthRelay` stands in for localizer and perception with the simulator's
truth.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from racing.geometry import wrap_angle
from schemas import (
    EgoState,
    GroundTruth,
    Message,
    SimCommand,
    SimControlReply,
    SimControlRequest,
    TrackedObject,
    TrackedObjects,
)
from services.runtime import LocalBus, Node

if TYPE_CHECKING:  # the simulator loads when a stack is built, not when a command line is
    from services.nodes.sim_bridge import SimBridge, SimBridgeSettings

__all__ = ["Stack", "Tape", "TruthRelay"]

N = TypeVar("N", bound=Node)


class Tape(Node):
    """Records messages as they arrive.

    Args:
        keep: topics whose every message is kept, in arrival order (:meth:`of`).
        latest: topics of which only the newest message is kept (:meth:`last`).
        on: topic → a handler that runs on each message (after it was recorded).
    """

    name = "tape"

    def __init__(
        self,
        keep: Iterable[str] = (),
        *,
        latest: Iterable[str] = (),
        on: Mapping[str, Callable[[Any], None]] | None = None,
    ) -> None:
        super().__init__()
        keep, latest, handlers = tuple(keep), tuple(latest), dict(on or {})
        self._kept: dict[str, list[Any]] = {}
        self._last: dict[str, Any] = dict.fromkeys(latest)
        # in the order given (not a set's): LocalBus delivers to subscriptions in order, so
        # the record of a seeded run is the same from one process to the next
        for name in dict.fromkeys((*keep, *latest, *handlers)):
            self.subscribe(name, self._recorder(name, name in keep, handlers.get(name)))

    def _recorder(
        self, name: str, keep: bool, handler: Callable[[Any], None] | None
    ) -> Callable[[Message], None]:
        kept = self._kept.setdefault(name, []) if keep else None

        def on_message(msg: Message) -> None:
            if kept is not None:
                kept.append(msg)
            if name in self._last:
                self._last[name] = msg
            if handler is not None:
                handler(msg)

        return on_message

    def of(self, name: str) -> list[Any]:
        """Every message of ``name`` so far (a ``keep`` topic)."""
        if name not in self._kept:
            raise KeyError(f"{name!r} is not kept by this tape; kept: {sorted(self._kept)}")
        return self._kept[name]

    def last(self, name: str) -> Any:
        """The newest message of ``name`` (a ``latest`` topic), None before the first."""
        if name not in self._last:
            raise KeyError(f"{name!r} is not a latest topic of this tape: {sorted(self._last)}")
        return self._last[name]


class Stack:
    """``sim_bridge`` and ``nodes`` on one LocalBus seeded with ``seed``.

    ``tape`` (default: an empty :class:`Tape`) is added last; it is the node the stack
    queries ``sim/control`` through."""

    def __init__(
        self,
        sim: SimBridgeSettings | SimBridge,
        *nodes: Node,
        tape: Tape | None = None,
        seed: int = 0,
    ) -> None:
        from services.nodes.sim_bridge import SimBridge

        self.bus = LocalBus(seed=seed)
        self.sim: SimBridge = self.bus.add(sim if isinstance(sim, SimBridge) else SimBridge(sim))
        self.nodes = [self.bus.add(n) for n in nodes]
        self.tape: Tape = self.bus.add(tape if tape is not None else Tape())

    def node(self, kind: type[N]) -> N:
        """The one added node of class ``kind``."""
        found = [n for n in self.nodes if isinstance(n, kind)]
        if len(found) != 1:
            raise LookupError(f"{len(found)} nodes of type {kind.__name__} in the stack")
        return found[0]

    def control(self, command: SimCommand, **fields: Any) -> SimControlReply:
        """A ``sim/control`` request; RuntimeError unless the simulator accepted it."""
        reply = self.tape.query("sim/control", SimControlRequest(command=command, **fields))
        if reply is None or not reply.ok:
            raise RuntimeError(f"sim/control {command.value} failed: {reply}")
        return reply

    def run(self, *, until: Callable[[], bool], max_s: float, step_s: float = 0.5) -> None:
        """Advance the bus in steps of ``step_s`` simulated seconds until ``until()`` holds
        (checked after each step) or the bus time reaches ``max_s``."""
        while self.bus.now() < max_s:
            self.bus.run_for(step_s)
            if until():
                return


class TruthRelay(Node):
    """Publishes the simulator's truth as ``state/ego`` (every sample) and ``state/objects``
    (every tenth, as LiDAR sweeps come): localizer and perception replaced by the truth."""

    name = "truth_relay"

    def __init__(self) -> None:
        super().__init__()
        self.ego_out = self.publisher("state/ego")
        self.obj_out = self.publisher("state/objects")
        self.subscribe("sim/ground_truth", self.on_truth)
        self._n = 0

    def on_truth(self, g: GroundTruth) -> None:
        from racing.world_model import frenet_velocity

        e, t = g.ego, g.header.stamp
        self.ego_out.put(
            EgoState(
                x=e.x,
                y=e.y,
                psi=e.psi,
                vx=e.vx,
                vy=e.vy,
                r=e.r,
                a_x=e.a_x,
                a_y=e.a_y,
                s=e.s,
                l=e.l,
                cov=np.zeros((6, 6)),
            ),
            stamp=t,
        )
        self._n += 1
        if self._n % 10:
            return
        c, s = math.cos(e.psi), math.sin(e.psi)
        objs = []
        for o in g.opponents:
            dx, dy = o.x - e.x, o.y - e.y
            vxw, vyw = frenet_velocity(o.vx, o.vy, o.psi)  # body → world
            vx_e, vy_e = frenet_velocity(vxw, vyw, -e.psi)  # world → ego frame
            objs.append(
                TrackedObject(
                    id=o.id,
                    x=c * dx + s * dy,
                    y=-s * dx + c * dy,
                    psi=wrap_angle(o.psi - e.psi),
                    vx=float(vx_e),
                    vy=float(vy_e),
                    length=5.0,
                    width=1.9,
                    s=o.s,
                    l=o.l,
                    ds=0.0,
                    dl=o.l - e.l,
                    dv=0.0,
                    cov=np.zeros((5, 5)),
                    sources=["truth"],
                )
            )
        self.obj_out.put(TrackedObjects(objects=objs, ego_s=e.s), stamp=t)
