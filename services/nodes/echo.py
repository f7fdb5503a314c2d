"""Operator tools that run as fleet nodes: ``limitrace echo``."""

from __future__ import annotations

import sys
from typing import Any

import numpy as np

from schemas import Message
from services.runtime import Node

__all__ = ["Echo", "summarize"]


def summarize(msg: Message, *, max_items: int = 6) -> str:
    """One line: schema, stamp, and each field, arrays as shape and dtype."""

    def fmt(v: Any) -> str:
        if isinstance(v, np.ndarray):
            return f"<{v.dtype} {'x'.join(map(str, v.shape))}>"
        if isinstance(v, float):
            return f"{v:.4g}"
        if isinstance(v, list):
            return f"[{len(v)} items]"
        if isinstance(v, Message | dict):
            return "{…}"
        return str(v)

    fields = [(k, getattr(msg, k)) for k in type(msg).model_fields if k != "header"]
    body = " ".join(f"{k}={fmt(v)}" for k, v in fields[:max_items])
    more = " …" if len(fields) > max_items else ""
    h = msg.header
    return f"{h.schema_} t={h.stamp:.3f} seq={h.seq} from={h.source} {body}{more}"


class Echo(Node):
    """Subscribe to topics and write one line per valid message to stdout."""

    name = "echo"
    exclusive = False  # any number of them may watch

    def __init__(self, topics: list[str], *, count: int = 0, **kw: Any) -> None:
        super().__init__(**kw)
        self.remaining = count  # 0: forever
        for t in topics:
            self.subscribe(t, self.on_message)

    def on_message(self, msg: Message) -> None:
        sys.stdout.write(summarize(msg) + "\n")
        sys.stdout.flush()
        if self.remaining:
            self.remaining -= 1
            if self.remaining == 0:
                self.request_stop()
