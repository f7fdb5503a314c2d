"""The dashboard: a store of the latest bus messages, its FastAPI app and a viser scene.

The service that hosts it on the bus is :mod:`services.nodes.dashboard`; docs/dashboard.md shows
how to open it. :mod:`dashboard.scene` (viser) is imported only where a scene is drawn.
"""

from .app import SceneInfo, create_app
from .http_errors import answer_validation_errors
from .operator import OperatorDesk, RequestedMode, mode_of
from .store import ModeChange, ServiceSeen, Snapshot, Store, StoreSettings, TracePoint

__all__ = [
    "ModeChange",
    "OperatorDesk",
    "RequestedMode",
    "SceneInfo",
    "ServiceSeen",
    "Snapshot",
    "Store",
    "StoreSettings",
    "TracePoint",
    "answer_validation_errors",
    "create_app",
    "mode_of",
]
