"""msgpack codec for bus messages (DESIGN §4).

Wire format: a msgpack map of the model's fields (aliases as keys, so the header
has ``schema``). A numpy array is msgpack ext type 1 whose data is itself
msgpack ``[dtype, shape, bytes]``: ``dtype`` a numpy type string such as
``"<f4"``, ``shape`` a list of ints, ``bytes`` little-endian C-order. Decoded
arrays are read-only views of the payload (no copy).
"""

from __future__ import annotations

import struct
from enum import StrEnum
from typing import Any, TypeVar

import msgpack
import numpy as np
from pydantic import ValidationError

from .base import Message, parse_schema_id

__all__ = ["EXT_NDARRAY", "DecodeError", "DropReason", "decode", "encode", "peek_schema"]

EXT_NDARRAY = 1

M = TypeVar("M", bound=Message)


class DropReason(StrEnum):
    """Why a received payload was dropped (counted in the receiver's health)."""

    undecodable = "undecodable"  # not msgpack, or not a map with a header
    wrong_type = "wrong_type"  # a valid message of another schema
    newer_major = "newer_major"  # a newer major schema version than this receiver knows
    invalid = "invalid"  # fields missing or of the wrong type


class DecodeError(ValueError):
    """A payload that cannot become the expected message."""

    def __init__(self, reason: DropReason, detail: str) -> None:
        super().__init__(f"{reason.value}: {detail}")
        self.reason = reason
        self.detail = detail


#: per (dtype, shape): the msgpack bytes of ``[dtype, shape, `` before the data's bin header
_ARRAY_PREFIX: dict[tuple[str, tuple[int, ...]], bytes] = {}
_DTYPES: dict[str, np.dtype[Any]] = {}


def _bin_header(n: int) -> bytes:
    """msgpack bin 8/16/32 header for ``n`` bytes."""
    if n < 0x100:
        return bytes((0xC4, n))
    if n < 0x10000:
        return b"\xc5" + struct.pack(">H", n)
    return b"\xc6" + struct.pack(">I", n)


def _default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        arr = obj if obj.flags.c_contiguous else obj.copy(order="C")  # keeps 0-d shapes
        if arr.dtype.byteorder == ">":
            arr = arr.astype(arr.dtype.newbyteorder("<"))
        k = (arr.dtype.str, arr.shape)
        prefix = _ARRAY_PREFIX.get(k)
        if prefix is None:
            if arr.dtype.kind not in "biuf":
                raise TypeError(f"array dtype {arr.dtype} cannot travel on the wire")
            # the ext body is itself msgpack [dtype, shape, bytes]: a fixarray of 3, then the
            # packed dtype string and shape list, cached; the bytes follow per message
            prefix = b"\x93" + msgpack.packb(k[0]) + msgpack.packb(list(k[1]))
            _ARRAY_PREFIX[k] = prefix
        raw = arr.tobytes()
        return msgpack.ExtType(EXT_NDARRAY, prefix + _bin_header(len(raw)) + raw)
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot encode {type(obj).__name__}")


def _ext_hook(code: int, data: bytes) -> Any:
    if code != EXT_NDARRAY:
        return msgpack.ExtType(code, data)
    dtype, shape, raw = msgpack.unpackb(data, raw=False)
    dt = _DTYPES.get(dtype) if isinstance(dtype, str) else None
    if dt is None:
        dt = np.dtype(dtype)
        if dt.kind not in "biuf":
            raise ValueError(f"array dtype {dt} not allowed")
        if isinstance(dtype, str) and len(_DTYPES) < 64:
            _DTYPES[dtype] = dt
    arr = np.frombuffer(raw, dtype=dt)
    return arr.reshape(shape)


def encode(msg: Message) -> bytes:
    """Serialise a message; sets ``header.schema`` to the message's schema id."""
    msg.header.schema_ = type(msg).schema_id()
    data = msg.model_dump(mode="python", by_alias=True)
    return msgpack.packb(data, default=_default, use_bin_type=True)


def _unpack(payload: bytes) -> dict[str, Any]:
    try:
        obj = msgpack.unpackb(payload, ext_hook=_ext_hook, raw=False, strict_map_key=False)
    except Exception as exc:  # msgpack raises several unrelated types
        raise DecodeError(DropReason.undecodable, f"not msgpack ({type(exc).__name__})") from None
    if not isinstance(obj, dict) or not isinstance(obj.get("header"), dict):
        raise DecodeError(DropReason.undecodable, "not a message map with a header")
    return obj


def peek_schema(payload: bytes) -> tuple[str, int, int]:
    """(name, major, minor) of a payload without validating its fields."""
    obj = _unpack(payload)
    try:
        return parse_schema_id(str(obj["header"].get("schema", "")))
    except ValueError as exc:
        raise DecodeError(DropReason.undecodable, str(exc)) from None


def decode(payload: bytes, cls: type[M]) -> M:
    """Decode and validate a payload as ``cls``; raises :class:`DecodeError`."""
    obj = _unpack(payload)
    try:
        name, major, _minor = parse_schema_id(str(obj["header"].get("schema", "")))
    except ValueError as exc:
        raise DecodeError(DropReason.undecodable, str(exc)) from None
    if name != cls.SCHEMA_NAME:
        raise DecodeError(DropReason.wrong_type, f"expected {cls.SCHEMA_NAME}, got {name}")
    if major > cls.SCHEMA_VERSION[0]:
        raise DecodeError(
            DropReason.newer_major,
            f"{name} major {major} is newer than the known {cls.SCHEMA_VERSION[0]}",
        )
    try:
        return cls.model_validate(obj)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise DecodeError(
            DropReason.invalid, f"{exc.error_count()} error(s), first at {where}: {first['msg']}"
        ) from None
