"""MCAP recordings of the bus: the writer (rotating, bounded on disk) and a reader that
reads what is valid in a truncated file (docs/recording.md).

A recording holds one MCAP channel per key expression (``limitrace/ego/state/ego``), with
message encoding ``msgpack`` (in the MCAP well-known registry) and, for keys of the wire
contract, the message's JSON Schema (``limitrace schemas export``) as schema encoding
``jsonschema``. Every payload goes in exactly as it arrived, with its arrival time as the
MCAP ``log_time`` [ns, Unix], so a replay reproduces the bus. A metadata record
``limitrace`` names the car, the package version and the wire's key prefix.

Views for people (Foxglove's well-known schemas, :mod:`.views`) are further channels of the
same file, under ``/foxglove/…``.
"""

from __future__ import annotations

import json
import logging
import struct
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, BinaryIO, Literal

from schemas import PREFIX, json_schema, topic

__all__ = [
    "MSGPACK",
    "RecordedMessage",
    "RecordingError",
    "RecordingWriter",
    "RotationSettings",
    "disk_usage_mb",
    "read_recording",
    "recording_files",
    "relative_topic",
]

log = logging.getLogger("limitrace.recording")

MSGPACK = "msgpack"  # the MCAP registry's name for the wire's message encoding
MAGIC = b"\x89MCAP0\r\n"


class RecordingError(ValueError):
    """A file that is not a limitrace recording, or cannot be read at all."""


def relative_topic(key_expr: str) -> tuple[str, str] | None:
    """``(car, topic)`` of a wire key ``limitrace/{car}/{topic}``; None for another key."""
    head, _, rest = key_expr.partition("/")
    car, _, name = rest.partition("/")
    if head != PREFIX or not car or not name:
        return None
    return car, name


@dataclass(frozen=True)
class RotationSettings:
    """When a recording starts its next file, and how much disk all of them may take."""

    max_file_mb: float = 256.0  # [MB] a file this big is closed and the next one opened
    max_file_s: float = 600.0  # [s] wall: a file this old is closed too
    budget_mb: float = 4096.0  # [MB] all of this recorder's files; the oldest go first
    flush_s: float = 1.0  # [s] wall: the open chunk is written out this often (the tail a
    # killed recorder loses)
    chunk_kb: int = 1024  # [kB] target uncompressed chunk size
    compression: Literal["lz4", "zstd", "none"] = "none"  # chunks: LiDAR scans hardly compress

    def __post_init__(self) -> None:
        if not (self.max_file_mb > 0 and self.max_file_s > 0 and self.flush_s > 0):
            raise ValueError("max_file_mb, max_file_s and flush_s must be > 0")
        if self.budget_mb < self.max_file_mb:
            raise ValueError(
                f"budget_mb ({self.budget_mb}) must hold at least one file "
                f"(max_file_mb {self.max_file_mb})"
            )
        if self.compression not in ("lz4", "zstd", "none"):
            raise ValueError(f"compression must be lz4, zstd or none, not {self.compression!r}")
        if self.chunk_kb < 1:
            raise ValueError("chunk_kb must be ≥ 1")


def _schema_for(key_expr: str) -> Any:
    """The foxglove Schema of a wire key's message; for a key outside the contract the empty
    JSON Schema ``{}`` named ``unknown`` (any value)."""
    import foxglove

    parts = relative_topic(key_expr)
    try:
        cls = topic(parts[1]).message if parts else None
    except KeyError:
        cls = None
    if cls is None:
        return foxglove.Schema(name="unknown", encoding="jsonschema", data=b"{}")
    data = json.dumps(json_schema(cls), sort_keys=True).encode()
    return foxglove.Schema(name=cls.SCHEMA_NAME, encoding="jsonschema", data=data)


class RecordingWriter:
    """Writes the bus into ``folder/{stem}-{UTC start}-{n:03d}.mcap``, rotating by size and
    age and deleting this recorder's oldest files beyond the disk budget.

    ``raw(key, payload, t_ns)`` adds one bus sample; :attr:`context` is the foxglove
    Context whose channels (raw and views alike) go into the file. Call :meth:`tick` about
    once a second (flush, rotation, budget) and :meth:`close` at the end. A write that fails
    (a full disk) is counted in :attr:`write_errors` and the sample dropped; the next
    ``tick`` opens a new file.
    """

    def __init__(
        self,
        folder: str | Path,
        *,
        stem: str = "ego",
        settings: RotationSettings | None = None,
        metadata: dict[str, str] | None = None,
    ) -> None:
        import foxglove

        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.stem = stem
        self.settings = settings or RotationSettings()
        self.metadata = dict(metadata or {})
        self.context = foxglove.Context()
        self.counts: dict[str, int] = {}  # key → samples written, over all files
        self.bytes_in = 0  # payload bytes written
        self.write_errors = 0
        self.files: list[Path] = []  # every file this writer opened, oldest first
        self._channels: dict[str, Any] = {}
        self._writer: Any = None
        self._opened = 0.0
        self._flushed = 0.0
        self._started = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
        self._open()

    @property
    def path(self) -> Path:
        """The file being written."""
        return self.files[-1]

    def _options(self) -> Any:
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions

        comp = {"lz4": MCAPCompression.Lz4, "zstd": MCAPCompression.Zstd, "none": None}
        return MCAPWriteOptions(
            compression=comp[self.settings.compression],
            chunk_size=self.settings.chunk_kb * 1024,
            compression_threads=0,  # the fleet's cores are the fleet's
            profile="limitrace",
        )

    def _open(self) -> None:
        import foxglove

        path = self.folder / f"{self.stem}-{self._started}-{len(self.files):03d}.mcap"
        self._writer = foxglove.open_mcap(
            path, context=self.context, writer_options=self._options()
        )
        self.files.append(path)
        self._opened = self._flushed = time.monotonic()
        self._writer.write_metadata(
            "limitrace", {**self.metadata, "file_index": str(len(self.files) - 1)}
        )
        self._enforce_budget()

    def raw(self, key_expr: str, payload: bytes, t_ns: int) -> None:
        """Record one bus sample exactly as it arrived."""
        import foxglove

        ch = self._channels.get(key_expr)
        if ch is None:
            parts = relative_topic(key_expr)
            meta = {"topic": parts[1], "car": parts[0]} if parts else {}
            ch = self._channels[key_expr] = foxglove.Channel(
                key_expr,
                schema=_schema_for(key_expr),
                message_encoding=MSGPACK,
                context=self.context,
                metadata=meta,
            )
        try:
            ch.base.log(payload, t_ns)  # the SDK's own channel: bytes as they are
        except Exception as exc:  # the SDK raises its own error types on a failed write
            self.write_errors += 1
            log.warning("could not write a sample of %s: %s", key_expr, exc)
            return
        self.counts[key_expr] = self.counts.get(key_expr, 0) + 1
        self.bytes_in += len(payload)

    def tick(self) -> None:
        """Flush the open chunk if due, rotate if the file is too big or too old."""
        now = time.monotonic()
        st = self.settings
        if now - self._flushed >= st.flush_s:
            self._flushed = now
            try:
                self._writer.flush()
            except Exception as exc:
                self.write_errors += 1
                log.warning("flush of %s failed (%s): opening a new file", self.path, exc)
                self._rotate()
                return
        try:
            size = self.path.stat().st_size
        except OSError:
            size = 0
        if size >= st.max_file_mb * 1e6 or now - self._opened >= st.max_file_s:
            self._rotate()

    def _rotate(self) -> None:
        self._close_writer()
        self._open()

    def _close_writer(self) -> None:
        if self._writer is None:
            return
        try:
            self._writer.close()
        except Exception as exc:
            log.warning("closing %s failed (%s): its summary may be missing", self.path, exc)
        self._writer = None

    def _enforce_budget(self) -> None:
        """Delete this recorder's oldest closed files while all of them exceed the budget."""
        budget = self.settings.budget_mb * 1e6
        mine = sorted(self.folder.glob(f"{self.stem}-*.mcap"))
        sizes = {p: p.stat().st_size for p in mine if p.exists()}
        total = sum(sizes.values())
        for p in mine:
            if total <= budget or p == self.path:
                break
            total -= sizes.get(p, 0)
            p.unlink(missing_ok=True)
            log.info("disk budget %.0f MB: deleted %s", self.settings.budget_mb, p.name)

    def close(self) -> None:
        self._close_writer()
        for ch in self._channels.values():
            ch.close()


@dataclass(frozen=True)
class RecordedMessage:
    """One message of a recording: the channel's topic (a key expression for bus channels)
    and encoding, and the payload as written."""

    topic: str
    encoding: str
    schema: str  # schema name ("" for none)
    log_time: int  # [ns]
    payload: bytes


def _check_magic(fh: BinaryIO, path: Path) -> None:
    head = fh.read(len(MAGIC))
    if head != MAGIC:
        what = "an empty file" if not head else f"starts with {head[:8]!r}"
        raise RecordingError(f"{path}: not an MCAP file ({what}, expected the MCAP magic)")
    fh.seek(0)


def read_recording(
    path: str | Path,
    *,
    topics: Iterable[str] | None = None,
    start_ns: int | None = None,
    on_truncated: Any = None,
) -> Iterator[RecordedMessage]:
    """The messages of an MCAP file in file order (a recorder writes them in arrival order).

    ``topics``: keep only channels whose topic is one of these, given as key expressions or
    as wire topics relative to the car (``state/ego``); ``start_ns``: skip messages logged
    before it. A file that is cut short (a killed recorder, a full disk) is read up to its
    last valid record; ``on_truncated(detail)`` is then called once. Raises
    :class:`RecordingError` for a file that is not MCAP at all.
    """
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such file")
    wanted = set(topics) if topics is not None else None
    with path.open("rb") as fh:
        _check_magic(fh, path)
        schemas: dict[int, str] = {}
        channels: dict[int, tuple[str, str, str, bool]] = {}
        reader = StreamReader(fh, skip_magic=False, emit_chunks=False)
        try:
            for rec in reader.records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec.name
                elif isinstance(rec, Channel):
                    rel = relative_topic(rec.topic)
                    keep = wanted is None or rec.topic in wanted or (rel and rel[1] in wanted)
                    channels[rec.id] = (
                        rec.topic,
                        rec.message_encoding,
                        schemas.get(rec.schema_id, ""),
                        bool(keep),
                    )
                elif isinstance(rec, Message):
                    ch = channels.get(rec.channel_id)
                    if ch is None or not ch[3]:
                        continue
                    if start_ns is not None and rec.log_time < start_ns:
                        continue
                    yield RecordedMessage(ch[0], ch[1], ch[2], rec.log_time, bytes(rec.data))
        except (McapError, EOFError, struct.error, ValueError, OSError) as exc:
            detail = f"{path}: cut short after the last valid record ({type(exc).__name__})"
            if on_truncated is not None:
                on_truncated(detail)
            else:
                log.warning(detail)


def recording_files(paths: Iterable[str | Path]) -> list[Path]:
    """Files from files and folders (a folder: its ``*.mcap`` in name order)."""
    out: list[Path] = []
    for p in map(Path, paths):
        out.extend(sorted(p.glob("*.mcap")) if p.is_dir() else [p])
    return out


def disk_usage_mb(folder: str | Path) -> float:
    """[MB] of the ``*.mcap`` files in ``folder``."""
    return sum(p.stat().st_size for p in Path(folder).glob("*.mcap")) / 1e6
