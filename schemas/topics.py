"""Key expressions of the wire contract (DESIGN §4), in one place.

A topic is written relative to the car: ``state/ego``; its key expression is
``limitrace/{car}/state/ego``. Topics with a ``{service}`` part are families.
The README's topic table is generated from :data:`TOPICS` and a test keeps the
two equal.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from . import control, fleet, plan, safety, sensors, sim, state, world_model
from .base import Message

__all__ = [
    "DEFAULT_CAR",
    "EVERY_SERVICE",
    "PREFIX",
    "TOPICS",
    "Topic",
    "alive_key",
    "key",
    "readme_table",
    "topic",
]

PREFIX = "limitrace"
DEFAULT_CAR = "ego"


#: producer or consumer of a topic that every service of the fleet is
EVERY_SERVICE = "every service"


@dataclass(frozen=True)
class Topic:
    """One entry of the wire contract. Its producer and consumers are the one source of the
    fleet's access control (``services/fleet/security.py``): a service may put only what it
    produces and subscribe to (or query) only what it consumes."""

    name: str  # relative key, may hold "{service}"
    kind: Literal["pub", "query"]
    message: type[Message]  # published type, or the query's request type
    reply: type[Message] | None  # reply type for queryables
    producer: str  # service that publishes or answers it
    doc: str
    consumers: tuple[str, ...] = ()  # services that subscribe to it (pub) or query it (query)
    control: bool = False  # a query that changes the car or the fleet: never for observers


def _t(
    name: str, message: type[Message], producer: str, doc: str, consumers: tuple[str, ...]
) -> Topic:
    return Topic(name, "pub", message, None, producer, doc, consumers)


def _q(
    name: str,
    req: type[Message],
    rep: type[Message],
    producer: str,
    doc: str,
    consumers: tuple[str, ...],
    control: bool = False,
) -> Topic:
    return Topic(name, "query", req, rep, producer, doc, consumers, control)


_TRACK_USERS = ("localizer", "perception", "world_model", "planner", "controller", "dashboard")


TOPICS: dict[str, Topic] = {
    t.name: t
    for t in (
        _t("sim/clock", sim.Clock, "sim_bridge", "simulated time and rate", (EVERY_SERVICE,)),
        _t("sim/ground_truth", sim.GroundTruth, "sim_bridge", "true states of all cars",
           ("perception", "controller", "dashboard")),
        _t("sim/episode", sim.Episode, "sim_bridge", "scenario state and outcome",
           ("localizer", "world_model", "safety_monitor", "dashboard")),
        _q("sim/track", sim.TrackRequest, sim.TrackGeometry, "sim_bridge", "track geometry",
           _TRACK_USERS),
        _q("sim/control", sim.SimControlRequest, sim.SimControlReply, "sim_bridge",
           "reset, scenario seed, rate, fault injection", (), control=True),
        _t("sensors/imu", sensors.Imu, "sim_bridge", "IMU, 100–200 Hz",
           ("localizer", "safety_monitor")),
        _t("sensors/gnss", sensors.Gnss, "sim_bridge", "RTK GNSS position, 20 Hz, delayed",
           ("localizer", "safety_monitor")),
        _t("sensors/gnss_heading", sensors.GnssHeading, "sim_bridge", "dual-antenna heading",
           ("localizer", "safety_monitor")),
        _t("sensors/lidar_pose", sensors.LidarPose, "sim_bridge", "LiDAR map-matching pose",
           ("localizer", "safety_monitor")),
        _t("sensors/lidar", sensors.LidarScan, "sim_bridge", "LiDAR point cloud",
           ("perception", "dashboard")),
        _t("sensors/radar", sensors.RadarScan, "sim_bridge", "4D radar points with Doppler",
           ("perception",)),
        _t("sensors/wheels", sensors.WheelSpeeds, "sim_bridge", "four wheel speeds",
           ("localizer", "safety_monitor")),
        _t("sensors/optical_speed", sensors.OpticalSpeed, "sim_bridge", "optical ground speed",
           ("localizer", "safety_monitor")),
        _t("sensors/tires", sensors.TireTemperatures, "sim_bridge", "tire temperatures",
           ("world_model",)),
        _t("state/ego", state.EgoState, "localizer", "ego state estimate",
           ("perception", "world_model", "planner", "controller", "safety_monitor",
            "dashboard")),
        _t("state/residuals", state.Residuals, "localizer", "innovations, sensor availability",
           ("safety_monitor",)),
        _t("state/objects", state.TrackedObjects, "perception", "tracked opponents",
           ("world_model", "planner", "dashboard")),
        _t("wm/envelope", world_model.Envelope, "world_model", "g-g-v envelope E_t",
           ("planner", "controller", "dashboard")),
        _t("wm/prediction", world_model.Prediction, "world_model", "opponent futures", ()),
        _q("wm/rollout", world_model.RolloutRequest, world_model.RolloutReply, "world_model",
           "parallel futures of K candidates", ("planner",)),
        _t("plan/candidates", plan.Candidates, "planner", "36 candidates with scores",
           ("dashboard",)),
        _t("plan/trajectory", plan.Trajectory, "planner", "selected trajectory",
           ("sim_bridge", "controller", "safety_monitor", "dashboard")),
        _t("control/command", control.ControlCommand, "controller", "u = [a_x, δ]",
           ("sim_bridge", "world_model", "safety_monitor")),
        _t("control/diagnostics", control.ControlDiagnostics, "controller", "solver and limits",
           ("dashboard",)),
        _t("safety/mode", safety.SafetyMode, "safety_monitor", "Normal / Degradation / E-stop",
           ("planner", "controller", "dashboard")),
        _t("safety/request", safety.SafetyRequest, "dashboard", "signed operator request",
           ("safety_monitor",)),
        _t("fleet/health/{service}", fleet.Health, EVERY_SERVICE, "health at 1–2 Hz",
           (EVERY_SERVICE,)),
        _t("fleet/active/{service}", fleet.ActiveInstance, EVERY_SERVICE,
           "the active instance (newest epoch wins), at 2 Hz and at each swap",
           (EVERY_SERVICE,)),
        _q("fleet/swap", fleet.SwapRequest, fleet.SwapReply, "launcher",
           "hot-swap a service, make-before-break (signed)", ("dashboard",), control=True),
    )
}  # fmt: skip


def topic(name: str) -> Topic:
    """The :class:`Topic` for a relative key; families match with any ``{service}``."""
    if name in TOPICS:
        return TOPICS[name]
    head, _, _ = name.rpartition("/")
    family = f"{head}/{{service}}"
    if head and family in TOPICS:
        return TOPICS[family]
    known = ", ".join(sorted(TOPICS))
    raise KeyError(f"unknown topic {name!r}; known topics: {known}")


def key(name: str, car: str = DEFAULT_CAR) -> str:
    """Key expression of a relative topic: ``limitrace/{car}/{name}``."""
    return f"{PREFIX}/{car}/{name}"


def alive_key(service: str, version: str, instance: str, car: str = DEFAULT_CAR) -> str:
    """Liveliness token key: ``limitrace/{car}/fleet/alive/{service}/{version}/{instance}``."""
    return f"{PREFIX}/{car}/fleet/alive/{service}/{version}/{instance}"


def readme_table() -> str:
    """The README's topic table, generated from :data:`TOPICS`."""
    rows = [
        "| key (under `limitrace/{car}/`) | kind | message | producer | what |",
        "|---|---|---|---|---|",
    ]
    for t in TOPICS.values():
        msg = (
            t.message.__name__ if t.reply is None else f"{t.message.__name__} → {t.reply.__name__}"
        )
        kind = "pub/sub" if t.kind == "pub" else "queryable"
        rows.append(f"| `{t.name}` | {kind} | {msg} | {t.producer} | {t.doc} |")
    rows.append(
        "| `fleet/alive/{service}/{version}/{instance}` | liveliness | — | every service | "
        "liveliness token |"
    )
    return "\n".join(rows)
