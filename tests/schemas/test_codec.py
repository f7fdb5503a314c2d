"""Every message survives encode → decode (hypothesis), and bad payloads are refused."""

from __future__ import annotations

import contextlib
import types
import typing
from enum import Enum
from typing import Any, Literal, get_args, get_origin

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from pydantic import BaseModel

import schemas
from schemas import DecodeError, DropReason, Imu, Message, decode, encode, peek_schema
from schemas.base import NDArray

DTYPES = [np.float32, np.float64, np.int32, np.int64, np.uint8, np.bool_]


def arrays() -> st.SearchStrategy[np.ndarray]:
    return st.sampled_from(DTYPES).flatmap(
        lambda dt: hnp.arrays(
            dt,
            hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=5),
            elements=hnp.from_dtype(np.dtype(dt), allow_nan=False, allow_infinity=False),
        )
    )


def strategy_for(ann: Any) -> st.SearchStrategy[Any]:
    if ann is NDArray or (get_origin(ann) is typing.Annotated and get_args(ann)[0] is np.ndarray):
        return arrays()
    origin, args = get_origin(ann), get_args(ann)
    if origin in (typing.Union, types.UnionType):
        return st.one_of([strategy_for(a) for a in args])
    if origin is Literal:
        return st.sampled_from(args)
    if origin is list:
        return st.lists(strategy_for(args[0]), max_size=3)
    if origin is dict:
        return st.dictionaries(st.text(max_size=8), strategy_for(args[1]), max_size=3)
    if ann is type(None):
        return st.none()
    if isinstance(ann, type) and issubclass(ann, Enum):
        return st.sampled_from(list(ann))
    if ann is bool:
        return st.booleans()
    if ann is int:
        return st.integers(-(2**53), 2**53)
    if ann is float:
        return st.floats(allow_nan=False, width=64)
    if ann is str:
        return st.text(max_size=12)
    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return models(ann)
    raise TypeError(f"no strategy for {ann!r}")


def models(cls: type[BaseModel]) -> st.SearchStrategy[Any]:
    hints = typing.get_type_hints(cls, include_extras=True)
    fields = {
        name: strategy_for(hints[name])
        for name, f in cls.model_fields.items()
        if name != "header" or not issubclass(cls, Message)
    }
    fields = {k: v for k, v in fields.items() if k != "schema_"}
    return st.fixed_dictionaries(fields).map(lambda kw: cls(**kw))


def same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray):
        return (
            isinstance(b, np.ndarray)
            and a.dtype == b.dtype
            and a.shape == b.shape
            and np.array_equal(a, b)
        )
    if isinstance(a, BaseModel):
        return type(a) is type(b) and all(
            same(getattr(a, k), getattr(b, k)) for k in type(a).model_fields
        )
    if isinstance(a, list):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    return a == b and type(a) is type(b)


MESSAGES = schemas.all_messages()


def test_every_topic_message_is_exported() -> None:
    names = {m.__name__ for m in MESSAGES}
    for t in schemas.TOPICS.values():
        assert t.message.__name__ in names
        assert t.reply is None or t.reply.__name__ in names


@pytest.mark.parametrize("cls", MESSAGES, ids=lambda c: c.__name__)
def test_round_trip(cls: type[Message]) -> None:
    @settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(models(cls), st.floats(0, 1e6), st.integers(0, 2**31))
    def check(msg: Message, stamp: float, seq: int) -> None:
        msg.header.stamp, msg.header.seq, msg.header.source = stamp, seq, "test@0"
        out = decode(encode(msg), cls)
        assert same(msg, out)
        assert out.header.schema_ == cls.schema_id()

    check()


def test_arrays_travel_as_binary() -> None:
    pts = np.arange(30_000 * 4, dtype=np.float32).reshape(30_000, 4)
    msg = schemas.LidarScan(t_meas=1.0, points=pts, mount=np.zeros(4))
    payload = encode(msg)
    assert len(payload) < pts.nbytes + 1024  # binary, not a list of floats
    out = decode(payload, schemas.LidarScan)
    assert out.points.dtype == np.float32 and np.array_equal(out.points, pts)


@settings(max_examples=60, deadline=None)
@given(
    hnp.arrays(
        st.sampled_from(["<f4", "<f8", "<i8", "<u1", "|b1", ">f8"]),
        hnp.array_shapes(min_dims=0, max_dims=3, max_side=300),
    )
)
def test_array_ext_body_is_msgpack_dtype_shape_bytes(a: np.ndarray) -> None:
    """The wire form of DESIGN §4, written by hand for speed, is exactly
    ``msgpack [dtype, shape, little-endian C-order bytes]`` (bin 8, 16 and 32 sizes)."""
    big = np.concatenate([a.ravel()] * (70_000 // max(a.nbytes, 1) + 1)) if a.size else a
    for arr in (a, a.T, big):
        le = np.array(arr, order="C").astype(arr.dtype.newbyteorder("<"))  # keeps 0-d
        ext = msgpack.unpackb(encode(Imu(t_meas=0.0, acc=arr, gyro=np.zeros(3))), raw=False)["acc"]
        assert ext.code == 1
        assert ext.data == msgpack.packb(
            [le.dtype.str, list(le.shape), le.tobytes()], use_bin_type=True
        )


def test_big_endian_arrays_arrive_little_endian() -> None:
    a = np.arange(6, dtype=">f8").reshape(2, 3)
    out = decode(encode(Imu(t_meas=0.0, acc=a, gyro=np.zeros(3))), Imu)
    assert out.acc.dtype == np.dtype("<f8") and np.array_equal(out.acc, a)


def _valid_imu() -> bytes:
    return encode(Imu(t_meas=1.0, acc=np.zeros(3), gyro=np.zeros(3)))


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"\x00\xffnot msgpack at all", DropReason.undecodable),
        (msgpack.packb([1, 2, 3]), DropReason.undecodable),
        (msgpack.packb({"header": {"schema": "Imu"}}), DropReason.undecodable),
        (encode(schemas.OpticalSpeed(t_meas=0.0, vx=1.0, vy=0.0)), DropReason.wrong_type),
        (msgpack.packb({"header": {"schema": "Imu/1.0"}, "t_meas": 1.0}), DropReason.invalid),
        (msgpack.packb({"header": {"schema": "Imu/2.0"}, "t_meas": 1.0}), DropReason.newer_major),
    ],
    ids=["random", "list", "bad-schema-id", "wrong-type", "missing-fields", "newer-major"],
)
def test_bad_payloads_are_refused_with_a_reason(payload: bytes, reason: DropReason) -> None:
    with pytest.raises(DecodeError) as exc:
        decode(payload, Imu)
    assert exc.value.reason is reason


def test_newer_minor_version_is_accepted() -> None:
    obj = msgpack.unpackb(_valid_imu(), raw=False, ext_hook=schemas.codec._ext_hook)
    obj["header"]["schema"] = "Imu/1.7"
    out = decode(msgpack.packb(obj, default=schemas.codec._default, use_bin_type=True), Imu)
    assert out.t_meas == 1.0
    assert peek_schema(_valid_imu()) == ("Imu", 1, 0)


@given(st.binary(max_size=256))
@settings(max_examples=200, deadline=None)
def test_random_bytes_never_raise_anything_but_decode_error(data: bytes) -> None:
    with contextlib.suppress(DecodeError):
        decode(data, Imu)
