"""Message base, header and the numpy array field type (DESIGN §4).

Every message on the bus is a pydantic v2 model derived from :class:`Message`.
It carries a :class:`Header` and declares its schema name and version as class
variables; the codec writes ``"{name}/{major}.{minor}"`` into ``header.schema``
and refuses payloads of a newer *major* version than the receiver knows.

Arrays are numpy arrays (:data:`NDArray`). In Python they stay numpy arrays; on
the wire (msgpack) they travel as binary ``(dtype, shape, bytes)``; in JSON
(HTTP API, JSON Schema) they appear as nested lists.
"""

from __future__ import annotations

from typing import Annotated, Any, ClassVar

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PlainSerializer,
    PlainValidator,
    SerializationInfo,
    WithJsonSchema,
)

__all__ = ["Header", "Message", "NDArray", "Struct", "parse_schema_id", "schema_id"]


def _validate_array(value: Any) -> np.ndarray:
    if isinstance(value, np.ndarray):
        arr = value
    elif isinstance(value, list | tuple):
        arr = np.asarray(value)
        if arr.dtype == object:
            raise ValueError("array is ragged or holds non-numeric items")
        if arr.dtype.kind == "i":
            arr = arr.astype(np.int64)
        elif arr.dtype.kind in "fU" or arr.size == 0:
            arr = arr.astype(np.float64)
    else:
        raise ValueError(f"expected an array, got {type(value).__name__}")
    if arr.dtype.kind not in "biuf":
        raise ValueError(f"array dtype {arr.dtype} cannot travel on the wire")
    return arr


def _serialize_array(value: np.ndarray, info: SerializationInfo) -> Any:
    if info.mode_is_json():
        return value.tolist()
    return value


NDArray = Annotated[
    np.ndarray,
    PlainValidator(_validate_array),
    PlainSerializer(_serialize_array),
    WithJsonSchema(
        {
            "type": "array",
            "description": "n-dimensional numeric array: nested lists in JSON; on the msgpack "
            "wire an ext type 1 holding [dtype, shape, little-endian C-order bytes]",
        }
    ),
]
"""A numpy array field. Shapes are stated in each field's description."""


def schema_id(name: str, version: tuple[int, int]) -> str:
    """``"EgoState/1.0"`` from a name and a (major, minor) version."""
    return f"{name}/{version[0]}.{version[1]}"


def parse_schema_id(value: str) -> tuple[str, int, int]:
    """Inverse of :func:`schema_id`; raises ``ValueError`` on a malformed id."""
    name, _, ver = value.partition("/")
    major, _, minor = ver.partition(".")
    if not name or not major.isdigit() or not minor.isdigit():
        raise ValueError(f"malformed schema id {value!r}")
    return name, int(major), int(minor)


class Header(BaseModel):
    """Carried by every message (DESIGN §4)."""

    model_config = ConfigDict(populate_by_name=True, frozen=False, extra="forbid")

    stamp: float = 0.0  # [s] simulated time at which the content is valid
    seq: int = 0  # per-publisher sequence number, from 0
    source: str = ""  # "service@version", e.g. "localizer@0.1.0"
    instance: str = ""  # instance id of the publishing process (hot swap, DESIGN §5)
    schema_: str = Field(default="", alias="schema")  # "EgoState/1.0", set by the codec


class Struct(BaseModel):
    """A typed part of a message (no header of its own)."""

    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True)


class Message(BaseModel):
    """Base of every bus message: a header plus typed fields.

    Subclasses set ``SCHEMA_VERSION`` (major, minor); the name defaults to the
    class name. A change that old receivers cannot read bumps the major.
    """

    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True)

    SCHEMA_NAME: ClassVar[str] = ""
    SCHEMA_VERSION: ClassVar[tuple[int, int]] = (1, 0)

    header: Header = Field(default_factory=Header)

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "SCHEMA_NAME" not in cls.__dict__:
            cls.SCHEMA_NAME = cls.__name__

    @classmethod
    def schema_id(cls) -> str:
        return schema_id(cls.SCHEMA_NAME, cls.SCHEMA_VERSION)
