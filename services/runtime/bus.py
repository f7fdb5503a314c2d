"""What a node needs from a bus (DESIGN §3)."""

from __future__ import annotations

from typing import Protocol

__all__ = ["Bus"]


class Bus(Protocol):
    def now(self) -> float:
        """Bus time [s]."""
        ...

    def publish(self, key: str, payload: bytes) -> None: ...

    def observed(self, key: str) -> bool:
        """Whether any subscriber matches ``key`` now (work for nobody can be skipped)."""
        ...

    def query(self, key: str, payload: bytes, timeout: float) -> bytes | None:
        """The first reply's payload, or None if no queryable answered in time."""
        ...

    def set_rate(self, rate: float) -> bool:
        """Run the bus clock at ``rate`` × wall time (the simulator's clock only);
        False where the bus has no such clock."""
        ...
