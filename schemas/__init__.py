"""The wire contract of limitrace: pydantic v2 messages, key expressions, msgpack codec.

Everything another process or language needs to talk to the fleet is here
(DESIGN §4). ``limitrace schemas export DIR`` writes JSON Schema for each message.
"""

from typing import Any

from .base import Header, Message, NDArray, Struct
from .codec import DecodeError, DropReason, decode, encode, peek_schema
from .control import ControlCommand, ControlDiagnostics, ControlStatus
from .fleet import ActiveInstance, Health, SwapReply, SwapRequest, TopicStats
from .plan import TRAJECTORY_COLUMNS, Candidates, Trajectory
from .safety import Mode, SafetyMode, SafetyRequest
from .sensors import (
    Gnss,
    GnssFix,
    GnssHeading,
    Imu,
    LidarPose,
    LidarScan,
    OpticalSpeed,
    RadarScan,
    TireTemperatures,
    WheelSpeeds,
)
from .sim import (
    Clock,
    Episode,
    EpisodeStatus,
    GroundTruth,
    SensorFault,
    SimCommand,
    SimControlReply,
    SimControlRequest,
    TrackGeometry,
    TrackRequest,
    VehicleTruth,
)
from .state import (
    EgoState,
    ResidualChannel,
    Residuals,
    SensorAvailability,
    TrackedObject,
    TrackedObjects,
)
from .topics import DEFAULT_CAR, EVERY_SERVICE, PREFIX, TOPICS, Topic, alive_key, key, topic
from .world_model import Envelope, Prediction, RolloutReply, RolloutRequest


def all_messages() -> list[type[Message]]:
    """Every concrete message type of the contract, sorted by name."""
    seen: dict[str, type[Message]] = {}
    stack = list(Message.__subclasses__())
    while stack:
        cls = stack.pop()
        seen[cls.SCHEMA_NAME] = cls
        stack.extend(cls.__subclasses__())
    return [seen[n] for n in sorted(seen)]


def json_schema(cls: type[Message]) -> dict[str, Any]:
    """The JSON Schema of a message type, as ``limitrace schemas export`` writes it (field
    aliases as keys, ``$id`` the schema id such as ``"EgoState/1.0"``)."""
    doc = cls.model_json_schema(by_alias=True)
    doc["$id"] = cls.schema_id()
    return doc


__all__ = [
    "DEFAULT_CAR",
    "EVERY_SERVICE",
    "PREFIX",
    "TOPICS",
    "TRAJECTORY_COLUMNS",
    "ActiveInstance",
    "Candidates",
    "Clock",
    "ControlCommand",
    "ControlDiagnostics",
    "ControlStatus",
    "DecodeError",
    "DropReason",
    "EgoState",
    "Envelope",
    "Episode",
    "EpisodeStatus",
    "Gnss",
    "GnssFix",
    "GnssHeading",
    "GroundTruth",
    "Header",
    "Health",
    "Imu",
    "LidarPose",
    "LidarScan",
    "Message",
    "Mode",
    "NDArray",
    "OpticalSpeed",
    "Prediction",
    "RadarScan",
    "ResidualChannel",
    "Residuals",
    "RolloutReply",
    "RolloutRequest",
    "SafetyMode",
    "SafetyRequest",
    "SensorAvailability",
    "SensorFault",
    "SimCommand",
    "SimControlReply",
    "SimControlRequest",
    "Struct",
    "SwapReply",
    "SwapRequest",
    "TireTemperatures",
    "Topic",
    "TopicStats",
    "TrackGeometry",
    "TrackRequest",
    "TrackedObject",
    "TrackedObjects",
    "Trajectory",
    "VehicleTruth",
    "WheelSpeeds",
    "alive_key",
    "all_messages",
    "decode",
    "encode",
    "json_schema",
    "key",
    "peek_schema",
    "topic",
]
