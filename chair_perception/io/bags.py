"""Recordings: rosbag2 folders (MCAP or sqlite3 storage) and bare ``.mcap`` files.

Messages stay serialized (CDR bytes) from file to publisher; :meth:`BagReader.deserialize` turns
one into an rclpy message object when a tool needs it.

Writing (:class:`BagWriter`) produces a rosbag2 folder that ``ros2 bag``, rosbags, the mcap
library and Foxglove open: ``<dir>/metadata.yaml`` (rosbag2 format version 9) and
``<dir>/<dir name>_0.mcap`` with the ``ros2`` profile, ``ros2msg`` schemas (message definitions
from rosbags' Jazzy typestore), zstd chunks, chunk CRCs and the data-section CRC, message
indexes and a summary. A recording cut short (the process killed) leaves an MCAP without a
summary; :class:`BagReader` still reads its complete chunks.

Reading (:class:`BagReader`) yields messages in log-time order. It does not trust the file:
an MCAP whose summary is missing or unreadable is scanned record by record up to the first
damage; a chunk with a bad CRC is skipped; unknown message types are left out. Everything that
went wrong is listed in :attr:`BagReader.problems`; :class:`~chair_perception.errors.BagError`
(one line) is raised only when nothing can be read.
"""

from __future__ import annotations

import contextlib
import functools
import heapq
import importlib
import itertools
import shutil
import threading
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import yaml
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, ChunkIndex, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from rclpy.serialization import deserialize_message, serialize_message

from chair_perception.errors import BagError
from chair_perception.io.tf_names import TF_TOPIC, TF_TYPE

__all__ = [
    "BagMessage",
    "BagReader",
    "BagWriter",
    "QosDict",
    "message_class",
    "message_definition",
    "type_name_of",
]

MCAP_MAGIC = b"\x89MCAP0\r\n"
ROSBAG2_VERSION = 9
QosDict = dict[str, Any]


class BagMessage(NamedTuple):
    """One recorded message: topic, type name (``pkg/msg/Name``), log time (ns), CDR bytes."""

    topic: str
    type_name: str
    stamp_ns: int
    data: bytes


# --------------------------------------------------------------------------- message types


@functools.lru_cache(maxsize=256)
def message_class(type_name: str) -> type:
    """rclpy message class of a type name: ``"sensor_msgs/msg/PointCloud2"`` (or
    ``"sensor_msgs/PointCloud2"``) -> ``sensor_msgs.msg.PointCloud2``.

    Raises ``BagError`` when the type is not installed.
    """
    parts = type_name.strip("/").split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or parts[1] != "msg" or not all(parts):
        raise BagError(f"not a message type name: {type_name!r}")
    package, _, name = parts
    try:
        module = importlib.import_module(f"{package}.msg")
        cls = getattr(module, name)
    except (ImportError, AttributeError):
        raise BagError(f"message type {type_name} is not installed") from None
    if not isinstance(cls, type):
        raise BagError(f"message type {type_name} is not installed")
    return cls


def type_name_of(msg: object) -> str:
    """``pkg/msg/Name`` of an rclpy message object (or class)."""
    cls = msg if isinstance(msg, type) else type(msg)
    package = cls.__module__.split(".")[0]
    return f"{package}/msg/{cls.__name__}"


@functools.lru_cache(maxsize=1)
def _typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


#: rclpy's introspection names (IDL) -> .msg names.
_IDL_TO_MSG = {"boolean": "bool", "octet": "byte", "float": "float32", "double": "float64",
               "long double": "float64"}


def _rclpy_msg_text(cls: type) -> tuple[str, list[str]]:
    """A ``.msg`` text of an rclpy class from its introspection, and the nested types it uses.

    Constants and default values are not recoverable this way; fields and types are.
    """
    lines = []
    nested = []
    for field, kind in cls.get_fields_and_field_types().items():  # type: ignore[attr-defined]
        suffix = ""
        if kind.startswith("sequence<"):
            inner = kind[len("sequence<"):-1]
            base, _, bound = inner.partition(",")
            kind = base.strip()
            suffix = f"[<={bound.strip()}]" if bound else "[]"
        elif kind.endswith("]") and "[" in kind:
            kind, _, size = kind[:-1].partition("[")
            suffix = f"[{size}]"
        if kind.startswith("string<") or kind.startswith("wstring<"):
            base, _, bound = kind[:-1].partition("<")
            kind = f"{base}<={bound}"
        kind = _IDL_TO_MSG.get(kind, kind)
        if "/" in kind:
            pkg, name = kind.split("/")[0], kind.split("/")[-1]
            kind = f"{pkg}/{name}"
            nested.append(f"{pkg}/msg/{name}")
        lines.append(f"{kind}{suffix} {field}")
    return "\n".join(lines) + "\n", nested


def _register_from_rclpy(store: Any, type_name: str) -> None:
    from rosbags.typesys import get_types_from_msg

    todo, seen = [type_name], set()
    types: dict[str, Any] = {}
    while todo:
        name = todo.pop()
        if name in seen or name in store.fielddefs:
            continue
        seen.add(name)
        text, nested = _rclpy_msg_text(message_class(name))
        types.update(get_types_from_msg(text, name))
        todo.extend(nested)
    store.register(types)


@functools.lru_cache(maxsize=256)
def message_definition(type_name: str) -> tuple[str, str]:
    """``(ros2msg definition text, RIHS01 type hash)`` of a message type.

    From rosbags' Jazzy typestore; types it does not know are described from the installed rclpy
    class. Returns ``("", "")`` when neither knows the type.
    """
    store = _typestore()
    with contextlib.suppress(Exception):
        if type_name not in store.fielddefs:
            _register_from_rclpy(store, type_name)
        text, _ = store.generate_msgdef(type_name, ros_version=2)
        return text, store.hash_rihs01(type_name)
    return "", ""


# --------------------------------------------------------------------------- QoS


def _normalise_qos(profiles: Any) -> list[QosDict]:
    """Offered QoS profiles (v8 YAML string or v9 list) as dicts with lowercase policy names."""
    if not profiles:
        return []
    from rosbags.rosbag2.metadata import parse_qos

    out = []
    for q in parse_qos(profiles):
        out.append(
            {
                "history": q.history.name.lower(),
                "depth": int(q.depth),
                "reliability": q.reliability.name.lower(),
                "durability": q.durability.name.lower(),
            }
        )
    return out


def _qos_v9(profiles: Sequence[QosDict]) -> list[dict[str, Any]]:
    """rosbag2 v9 ``offered_qos_profiles`` entries from simple dicts (missing keys defaulted)."""
    zero = {"sec": 0, "nsec": 0}
    never = {"sec": 9223372036, "nsec": 854775807}
    return [
        {
            "history": str(p.get("history", "keep_last")),
            "depth": int(p.get("depth", 10)),
            "reliability": str(p.get("reliability", "reliable")),
            "durability": str(p.get("durability", "volatile")),
            "deadline": never if p.get("deadline") is None else p["deadline"],
            "lifespan": never if p.get("lifespan") is None else p["lifespan"],
            "liveliness": str(p.get("liveliness", "automatic")),
            "liveliness_lease_duration": p.get("liveliness_lease_duration", never),
            "avoid_ros_namespace_conventions": bool(
                p.get("avoid_ros_namespace_conventions", False)
            ),
        }
        if p
        else zero
        for p in profiles
    ]


# --------------------------------------------------------------------------- writing


@functools.cache
def _jazzy_typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def canonical_cdr(msg: object, type_name: str | None = None) -> bytes:
    """CDR bytes of an rclpy message with zeroed alignment padding.

    rclpy's serializer leaves the padding between fields as whatever its buffer held, so equal
    messages can give different bytes; a round trip through rosbags' CDR codec (the same wire
    format) writes zeros there, which makes recordings byte-for-byte reproducible.
    """
    name = type_name or type_name_of(msg)
    store = _jazzy_typestore()
    raw = serialize_message(msg)
    return bytes(store.serialize_cdr(store.deserialize_cdr(raw, name), name))


class BagWriter:
    """Write a rosbag2 folder: ``<path>/metadata.yaml`` + ``<path>/<name>_0.mcap``.

    ``chunk_size`` (bytes) bounds what a crash can lose; chunks are zstd-compressed with CRCs.
    Thread-safe. Use as a context manager, or call :meth:`close` (idempotent) when done: the
    MCAP summary and ``metadata.yaml`` are written then.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        overwrite: bool = False,
        chunk_size: int = 1 << 20,
        compression: str = "zstd",
    ) -> None:
        self.path = Path(path)
        if self.path.exists():
            if not overwrite:
                raise BagError(f"{self.path} exists already (use overwrite)")
            if self.path.is_dir():
                keep = [p for p in self.path.iterdir()
                        if p.name != "metadata.yaml" and p.suffix not in {".mcap", ".db3"}]
                if keep:
                    raise BagError(f"{self.path} is not a recording; not overwriting it")
                shutil.rmtree(self.path)
            else:
                raise BagError(f"{self.path} is a file, not a recording folder")
        kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                 "none": CompressionType.NONE, "": CompressionType.NONE}
        if compression not in kinds:
            raise ValueError(f"compression {compression!r}; allowed: zstd, lz4, none")
        self.path.mkdir(parents=True)
        self.file_name = f"{self.path.name}_0.mcap"
        self._file = (self.path / self.file_name).open("wb")
        self._writer = McapWriter(
            self._file,
            chunk_size=int(chunk_size),
            compression=kinds[compression],
            enable_crcs=True,
            enable_data_crcs=True,
        )
        self._writer.start(profile="ros2", library="chair_perception")
        self._lock = threading.Lock()
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}
        self._qos: dict[str, list[QosDict]] = {}
        self._hashes: dict[str, str] = {}
        self._counts: dict[str, int] = {}
        self._sequence = 0
        self._start_ns: int | None = None
        self._end_ns: int | None = None
        self._closed = False

    # The file handle is opened in __init__ and closed in close(); a context manager is the
    # idiomatic way to be sure.
    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def topics(self) -> dict[str, str]:
        """Topics written so far: topic -> type name."""
        return {t: c[1] for t, c in self._channels.items()}

    @property
    def message_count(self) -> int:
        return sum(self._counts.values())

    def add_topic(
        self, topic: str, type_name: str, *, offered_qos: Sequence[QosDict] | None = None
    ) -> None:
        """Declare a topic (done implicitly by the first write); ``offered_qos`` as dicts with
        ``history``, ``depth``, ``reliability``, ``durability`` (rosbag2 names, lowercase)."""
        with self._lock:
            self._add_topic(topic, type_name, offered_qos)

    def _add_topic(
        self, topic: str, type_name: str, offered_qos: Sequence[QosDict] | None
    ) -> int:
        if self._closed:
            raise BagError(f"{self.path}: recording already closed")
        known = self._channels.get(topic)
        if known is not None:
            if known[1] != type_name:
                raise BagError(f"topic {topic} is {known[1]}, cannot also record {type_name}")
            return known[0]
        schema_id = self._schemas.get(type_name)
        if schema_id is None:
            text, rihs01 = message_definition(type_name)
            schema_id = self._writer.register_schema(
                name=type_name, encoding="ros2msg", data=text.encode()
            )
            self._schemas[type_name] = schema_id
            self._hashes[type_name] = rihs01
        qos = list(offered_qos or [])
        qos_text = yaml.safe_dump(_qos_v9(qos), sort_keys=False) if qos else ""
        metadata = {"offered_qos_profiles": qos_text}
        if self._hashes.get(type_name):
            metadata["topic_type_hash"] = self._hashes[type_name]
        channel_id = self._writer.register_channel(
            topic=topic, message_encoding="cdr", schema_id=schema_id, metadata=metadata
        )
        self._channels[topic] = (channel_id, type_name)
        self._qos[topic] = qos
        self._counts[topic] = 0
        return channel_id

    def write(self, topic: str, msg: object, stamp_ns: int) -> None:
        """Serialize (with zeroed padding, :func:`canonical_cdr`) and write an rclpy message with
        log time ``stamp_ns`` (ns since epoch)."""
        name = type_name_of(msg)
        self.write_raw(topic, name, canonical_cdr(msg, name), stamp_ns)

    def write_raw(
        self,
        topic: str,
        type_name: str,
        data: bytes,
        stamp_ns: int,
        *,
        offered_qos: Sequence[QosDict] | None = None,
    ) -> None:
        """Write CDR bytes of ``type_name`` on ``topic`` with log time ``stamp_ns``."""
        stamp_ns = int(stamp_ns)
        if stamp_ns < 0:
            raise ValueError(f"stamp_ns must be >= 0, got {stamp_ns}")
        with self._lock:
            channel_id = self._add_topic(topic, type_name, offered_qos)
            self._writer.add_message(
                channel_id=channel_id,
                log_time=stamp_ns,
                data=bytes(data),
                publish_time=stamp_ns,
                sequence=self._sequence,
            )
            self._sequence += 1
            self._counts[topic] += 1
            self._start_ns = stamp_ns if self._start_ns is None else min(self._start_ns, stamp_ns)
            self._end_ns = stamp_ns if self._end_ns is None else max(self._end_ns, stamp_ns)

    def _metadata(self) -> dict[str, Any]:
        start = self._start_ns or 0
        duration = (self._end_ns or 0) - start if self._end_ns is not None else 0
        count = self.message_count
        return {
            "version": ROSBAG2_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": topic,
                        "type": type_name,
                        "serialization_format": "cdr",
                        "offered_qos_profiles": _qos_v9(self._qos[topic]),
                        "type_description_hash": self._hashes.get(type_name, ""),
                    },
                    "message_count": self._counts[topic],
                }
                for topic, (_, type_name) in self._channels.items()
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.file_name],
            "files": [
                {
                    "path": self.file_name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": duration},
                    "message_count": count,
                }
            ],
            "custom_data": {},
            "ros_distro": "jazzy",
        }

    def close(self) -> None:
        """Finish the MCAP (summary, CRCs) and write ``metadata.yaml``. Safe to call twice."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            info = self._metadata()
            try:
                self._writer.add_metadata(
                    "rosbag2", {"serialized_metadata": yaml.safe_dump(info, sort_keys=False)}
                )
                self._writer.finish()
            finally:
                self._file.close()
            text = yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False)
            tmp = self.path / "metadata.yaml.tmp"
            tmp.write_text(text, encoding="utf-8")
            tmp.replace(self.path / "metadata.yaml")


# --------------------------------------------------------------------------- reading


class _Entry(NamedTuple):
    """One message before it is handed out: sort key first."""

    stamp_ns: int
    order: int
    channel_id: int
    data: bytes


class _Source:
    """One storage file: its topics, QoS and an iterator of messages in log-time order."""

    channels: dict[int, tuple[str, str]]  # id -> (topic, type name)
    qos: dict[str, list[QosDict]]
    counts: dict[int, int]
    start_ns: int | None
    end_ns: int | None

    def iter_entries(self, channel_ids: set[int], start_ns: int | None) -> Iterator[_Entry]:
        raise NotImplementedError

    def iter_written(self, channel_ids: set[int]) -> Iterator[_Entry]:
        """The messages in the order they were written (log-time order where the storage
        keeps no other)."""
        return self.iter_entries(channel_ids, None)

    def close(self) -> None:
        pass


class _McapSource(_Source):
    """An MCAP file, read through its index when it has a valid one, else record by record."""

    def __init__(self, path: Path, problems: list[str]) -> None:
        self.path = path
        self.problems = problems
        self.channels = {}
        self.qos = {}
        self.counts = {}
        self.start_ns = None
        self.end_ns = None
        self._salvaged: list[_Entry] | None = None
        self._chunk_indexes: list[ChunkIndex] = []
        size = path.stat().st_size
        self._size = size
        self._file = path.open("rb")
        try:
            if self._file.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                raise BagError(f"{path}: not an MCAP file (wrong magic bytes)")
            summary = None
            try:
                self._file.seek(0)
                summary = SeekingReader(
                    self._file, validate_crcs=True, record_size_limit=size
                ).get_summary()
            except Exception as exc:  # any damage sends us to the salvage scan
                problems.append(f"{path.name}: no readable summary ({_describe(exc)}); "
                                "scanned the file record by record")
            if summary is not None and summary.chunk_indexes:
                self._from_summary(summary)
            elif summary is not None and summary.statistics is not None and (
                summary.statistics.message_count == 0
            ):
                self._add_channels(summary.schemas, summary.channels.values())
            else:
                self._scan()
        except BaseException:
            self._file.close()
            raise

    def _add_channels(self, schemas: dict[int, Schema], channels: Iterable[Channel]) -> None:
        for ch in channels:
            schema = schemas.get(ch.schema_id)
            type_name = schema.name if schema is not None else ""
            self.channels[ch.id] = (ch.topic, type_name)
            self.counts.setdefault(ch.id, 0)
            text = ch.metadata.get("offered_qos_profiles", "")
            try:
                self.qos[ch.topic] = _normalise_qos(text)
            except Exception:  # bad QoS text: play with defaults
                self.qos[ch.topic] = []

    def _from_summary(self, summary: Any) -> None:
        self._add_channels(summary.schemas, summary.channels.values())
        stats = summary.statistics
        if stats is not None:
            self.counts.update(stats.channel_message_counts)
            self.start_ns, self.end_ns = stats.message_start_time, stats.message_end_time
        else:
            self.start_ns = min(c.message_start_time for c in summary.chunk_indexes)
            self.end_ns = max(c.message_end_time for c in summary.chunk_indexes)
        self._chunk_indexes = sorted(
            summary.chunk_indexes, key=lambda c: (c.message_start_time, c.chunk_start_offset)
        )

    def _scan(self) -> None:
        """Read what can be read, in file order, up to the first damage; keep it in memory."""
        self._file.seek(0)
        schemas: dict[int, Schema] = {}
        entries: list[_Entry] = []
        order = itertools.count()
        reader = StreamReader(self._file, emit_chunks=True, record_size_limit=self._size)

        def take(record: Any) -> None:
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                self._add_channels(schemas, [record])
            elif isinstance(record, Message):
                entries.append(
                    _Entry(record.log_time, next(order), record.channel_id, bytes(record.data))
                )

        try:
            for record in reader.records:
                if isinstance(record, Chunk):
                    try:
                        inner = breakup_chunk(record, validate_crc=True)
                    except Exception as exc:  # skip one damaged chunk
                        self.problems.append(
                            f"{self.path.name}: skipped a damaged chunk ({_describe(exc)})"
                        )
                        continue
                    for r in inner:
                        take(r)
                else:
                    take(record)
        except Exception as exc:  # truncated or corrupt: keep what we have
            self.problems.append(
                f"{self.path.name}: truncated or corrupt after {len(entries)} messages "
                f"({_describe(exc)})"
            )
        entries = [e for e in entries if e.channel_id in self.channels]
        entries.sort()
        for e in entries:
            self.counts[e.channel_id] = self.counts.get(e.channel_id, 0) + 1
        if entries:
            self.start_ns, self.end_ns = entries[0].stamp_ns, entries[-1].stamp_ns
        self._salvaged = entries

    def _read_chunk(self, index: ChunkIndex) -> list[Any]:
        self._file.seek(index.chunk_start_offset + 1 + 8)
        chunk = Chunk.read(ReadDataStream(self._file))
        return breakup_chunk(chunk, validate_crc=True)

    def _chunk_records(self, index: ChunkIndex) -> list[Any]:
        """The records of one chunk; none for a damaged one (said in :attr:`problems`)."""
        try:
            return self._read_chunk(index)
        except Exception as exc:  # skip one damaged chunk
            self.problems.append(
                f"{self.path.name}: skipped a damaged chunk at byte "
                f"{index.chunk_start_offset} ({_describe(exc)})"
            )
            return []

    def iter_entries(self, channel_ids: set[int], start_ns: int | None) -> Iterator[_Entry]:
        if self._salvaged is not None:
            for e in self._salvaged:
                if e.channel_id in channel_ids and (start_ns is None or e.stamp_ns >= start_ns):
                    yield e
            return
        # Merge chunks lazily: a chunk is opened once the heap's earliest message is not
        # earlier than the chunk's first message, so output is in log-time order.
        chunks = [c for c in self._chunk_indexes
                  if start_ns is None or c.message_end_time >= start_ns]
        heap: list[_Entry] = []
        order = itertools.count()
        i = 0
        while i < len(chunks) or heap:
            while i < len(chunks) and (not heap or chunks[i].message_start_time <= heap[0][0]):
                index = chunks[i]
                i += 1
                for r in self._chunk_records(index):
                    if (
                        isinstance(r, Message)
                        and r.channel_id in channel_ids
                        and (start_ns is None or r.log_time >= start_ns)
                    ):
                        heapq.heappush(
                            heap, _Entry(r.log_time, next(order), r.channel_id, bytes(r.data))
                        )
            if heap:
                yield heapq.heappop(heap)

    def iter_written(self, channel_ids: set[int]) -> Iterator[_Entry]:
        if self._salvaged is not None:
            yield from sorted((e for e in self._salvaged if e.channel_id in channel_ids),
                              key=lambda e: e.order)
            return
        order = itertools.count()
        for index in sorted(self._chunk_indexes, key=lambda c: c.chunk_start_offset):
            for r in self._chunk_records(index):
                if isinstance(r, Message) and r.channel_id in channel_ids:
                    yield _Entry(r.log_time, next(order), r.channel_id, bytes(r.data))

    def close(self) -> None:
        self._file.close()


class _RosbagsSource(_Source):
    """A rosbag2 folder read by rosbags (sqlite3 storage, compressed bags)."""

    def __init__(self, folder: Path, problems: list[str]) -> None:
        from rosbags.rosbag2 import Reader

        self.problems = problems
        try:
            self._reader = Reader(folder)
            self._reader.open()
        except Exception as exc:  # rosbags raises several kinds
            raise BagError(f"{folder}: cannot read the recording ({_describe(exc)})") from None
        self._connections = {c.id: c for c in self._reader.connections}
        self.channels = {c.id: (c.topic, c.msgtype) for c in self._reader.connections}
        self.counts = {c.id: c.msgcount for c in self._reader.connections}
        self.qos = {}
        for c in self._reader.connections:
            profiles = getattr(c.ext, "offered_qos_profiles", [])
            self.qos[c.topic] = [
                {
                    "history": q.history.name.lower(),
                    "depth": int(q.depth),
                    "reliability": q.reliability.name.lower(),
                    "durability": q.durability.name.lower(),
                }
                for q in profiles
            ]
        count = self._reader.message_count
        self.start_ns = self._reader.start_time if count else None
        self.end_ns = self._reader.end_time if count else None

    def iter_entries(self, channel_ids: set[int], start_ns: int | None) -> Iterator[_Entry]:
        conns = [self._connections[i] for i in channel_ids if i in self._connections]
        if not conns:
            return
        order = itertools.count()
        try:
            for conn, stamp, raw in self._reader.messages(connections=conns, start=start_ns):
                yield _Entry(stamp, next(order), conn.id, bytes(raw))
        except Exception as exc:  # damaged database: stop, say so
            self.problems.append(f"reading stopped early ({_describe(exc)})")

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._reader.close()


def _describe(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    first = text[0] if text else ""
    return f"{type(exc).__name__}: {first}" if first else type(exc).__name__


class BagReader:
    """Read a rosbag2 folder (MCAP or sqlite3 storage) or a bare ``.mcap`` file.

    ``topics`` restricts reading to those topics (missing ones are noted in :attr:`problems`).
    ``typestore_types``: topics whose type rosbags' Jazzy typestore knows are readable even
    when rclpy lacks the type (``tf2_msgs``), decoded by :meth:`deserialize_typestore`.
    Raises ``BagError`` with a one-line message when the path is missing, is not a recording, or
    holds no readable message on the selected topics.
    """

    def __init__(self, path: str | Path, *, topics: Sequence[str] | None = None,
                 typestore_types: bool = False) -> None:
        self.path = Path(path)
        self.problems: list[str] = []
        self._sources: list[_Source] = []
        self._typestore_types = bool(typestore_types)
        try:
            self._open()
            self._select(topics)
        except BaseException:
            self.close()
            raise

    # -- opening

    def _open(self) -> None:
        path = self.path
        if not path.exists():
            raise BagError(f"{path}: no such file or folder")
        if path.is_file() and path.name == "metadata.yaml":
            path = self.path = path.parent
        if path.is_file():
            if path.suffix == ".db3":
                raise BagError(f"{path}: a bare .db3 needs its rosbag2 folder (metadata.yaml)")
            self._sources.append(self._mcap(path))
            return
        meta = path / "metadata.yaml"
        info: dict[str, Any] | None = None
        if meta.exists():
            try:
                loaded = yaml.safe_load(meta.read_text(encoding="utf-8"))
                info = loaded["rosbag2_bagfile_information"]
                if not isinstance(info, dict):
                    raise TypeError("rosbag2_bagfile_information is not a mapping")
            except Exception as exc:  # broken metadata: fall back to the files
                self.problems.append(f"metadata.yaml unreadable ({_describe(exc)})")
                info = None
        if info is not None:
            storage = str(info.get("storage_identifier", ""))
            compressed = bool(info.get("compression_mode"))
            if storage == "sqlite3" or compressed:
                self._sources.append(_RosbagsSource(path, self.problems))
                return
            if storage != "mcap":
                raise BagError(f"{path}: unsupported storage {storage!r} (mcap or sqlite3)")
            files = [path / str(f) for f in info.get("relative_file_paths") or []]
            missing = [f.name for f in files if not f.exists()]
            if missing:
                self.problems.append(f"files listed in metadata.yaml missing: {missing}")
            files = [f for f in files if f.exists()] or sorted(path.glob("*.mcap"))
        else:
            files = sorted(path.glob("*.mcap"))
            if not files:
                if list(path.glob("*.db3")):
                    raise BagError(f"{path}: sqlite3 recording without metadata.yaml")
                raise BagError(f"{path}: not a recording (no metadata.yaml, no .mcap file)")
            if not meta.exists():
                self.problems.append("no metadata.yaml; read the MCAP files directly")
        errors = []
        for f in files:
            try:
                self._sources.append(self._mcap(f))
            except BagError as exc:
                errors.append(str(exc))
        self.problems.extend(errors)
        if not self._sources:
            raise BagError(errors[0] if errors else f"{path}: no MCAP file to read")

    def _mcap(self, file: Path) -> _McapSource:
        try:
            return _McapSource(file, self.problems)
        except BagError:
            raise
        except (OSError, McapError, ValueError, EOFError) as exc:
            raise BagError(f"{file}: cannot read ({_describe(exc)})") from None

    def _select(self, topics: Sequence[str] | None) -> None:
        wanted = set(topics) if topics else None
        self._wanted: list[set[int]] = []
        self._topics: dict[str, str] = {}
        self._qos: dict[str, list[QosDict]] = {}
        unknown: dict[str, str] = {}
        count = 0
        for src in self._sources:
            ids = set()
            for cid, (topic, type_name) in src.channels.items():
                if wanted is not None and topic not in wanted:
                    continue
                if not self._readable(type_name):
                    unknown[topic] = type_name or "(no schema)"
                    continue
                known = self._topics.setdefault(topic, type_name)
                if known != type_name:
                    self.problems.append(f"topic {topic} recorded as {known} and {type_name}; "
                                         f"kept {known}")
                    continue
                ids.add(cid)
                count += src.counts.get(cid, 0)
                self._qos.setdefault(topic, src.qos.get(topic, []))
            self._wanted.append(ids)
        for topic, type_name in sorted(unknown.items()):
            self.problems.append(f"skipped {topic}: message type {type_name} not installed")
        if wanted is not None:
            absent = sorted(wanted - set(self._topics) - set(unknown))
            if absent:
                self.problems.append(f"topics not in the recording: {', '.join(absent)}")
        self._count = count
        if count == 0:
            reason = "no readable messages"
            if wanted is not None:
                reason += f" on {', '.join(sorted(wanted))}"
            detail = f" ({self.problems[-1]})" if self.problems else ""
            raise BagError(f"{self.path}: {reason}{detail}")

    def _readable(self, type_name: str) -> bool:
        try:
            message_class(type_name)
            return True
        except BagError:
            return self._typestore_types and bool(type_name) \
                and type_name in _typestore().types

    # -- information

    @property
    def topics(self) -> dict[str, str]:
        """Readable selected topics: topic -> type name (``pkg/msg/Name``)."""
        return dict(self._topics)

    @property
    def message_count(self) -> int:
        """Messages on the selected topics (from the index, or counted while salvaging)."""
        return self._count

    @property
    def start_ns(self) -> int:
        """Earliest log time in the recording (ns)."""
        values = [s.start_ns for s in self._sources if s.start_ns is not None]
        return min(values) if values else 0

    @property
    def end_ns(self) -> int:
        """Latest log time in the recording (ns)."""
        values = [s.end_ns for s in self._sources if s.end_ns is not None]
        return max(values) if values else 0

    @property
    def duration_ns(self) -> int:
        return max(0, self.end_ns - self.start_ns)

    def offered_qos(self, topic: str) -> list[QosDict]:
        """Recorded offered QoS profiles of a topic (dicts: history, depth, reliability,
        durability, lowercase rosbag2 names); empty when not recorded."""
        return list(self._qos.get(topic, []))

    # -- messages

    def messages(self, *, start_ns: int | None = None) -> Iterator[BagMessage]:
        """Messages of the selected topics in log-time order, from ``start_ns`` on (ns).

        Damage found while reading ends or skips a part and is added to :attr:`problems`.
        """
        streams = []
        for src, ids in zip(self._sources, self._wanted, strict=True):
            if ids:
                streams.append(self._decorate(src, ids, start_ns))
        yield from heapq.merge(*streams, key=lambda m: m.stamp_ns)

    def messages_as_written(self) -> Iterator[BagMessage]:
        """Messages of the selected topics in the order they were written, file after file
        (MCAP; a SQLite recording in log-time order). A recording of a looping run logs
        each lap at the same sim times: sorted by log time the laps interleave, as written
        they follow each other."""
        for src, ids in zip(self._sources, self._wanted, strict=True):
            if ids:
                channels = src.channels
                for e in src.iter_written(ids):
                    topic, type_name = channels[e.channel_id]
                    yield BagMessage(topic, type_name, e.stamp_ns, e.data)

    @staticmethod
    def _decorate(src: _Source, ids: set[int], start_ns: int | None) -> Iterator[BagMessage]:
        channels = src.channels
        for e in src.iter_entries(ids, start_ns):
            topic, type_name = channels[e.channel_id]
            yield BagMessage(topic, type_name, e.stamp_ns, e.data)

    def deserialize(self, m: BagMessage) -> object:
        """The rclpy message object of a recorded message; ``BagError`` if it does not decode."""
        try:
            return deserialize_message(m.data, message_class(m.type_name))
        except BagError:
            raise
        except Exception as exc:  # rclpy raises assorted errors for bad CDR
            raise BagError(
                f"{m.topic} at {m.stamp_ns} ns: cannot decode {m.type_name} ({_describe(exc)})"
            ) from None

    def deserialize_typestore(self, m: BagMessage) -> Any:
        """A recorded message decoded by rosbags' typestore (its own message classes, for
        types rclpy lacks); ``BagError`` if it does not decode."""
        try:
            return _typestore().deserialize_cdr(m.data, m.type_name)
        except Exception as exc:  # rosbags raises assorted errors for bad CDR
            raise BagError(
                f"{m.topic} at {m.stamp_ns} ns: cannot decode {m.type_name} ({_describe(exc)})"
            ) from None

    def close(self) -> None:
        for src in self._sources:
            src.close()
        self._sources = []

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()



#: The graph's inputs (DESIGN.md's topic contract) and the types they carry.
CLOUD_TOPIC, CLOUD_TYPE = "/camera/points", "sensor_msgs/msg/PointCloud2"
ODOM_TOPIC, ODOM_TYPE = "/odom", "nav_msgs/msg/Odometry"


def input_topics(path: str | Path, cloud_topic: str | None = None,
                 odom_topic: str | None = None) -> tuple[str, str, list[str]]:
    """The recording's topics of clouds and odometry, and what was chosen without being asked.

    A topic given is taken as it is (``BagReader`` then says when it is missing). Else the
    contract's name (``/camera/points``, ``/odom``) when the recording has it with that
    type, else the recording's only topic of that type (a robot's ``/rgbd_camera/points``),
    said in a note. A recording with no PointCloud2 topic at all gets its depth image topic
    (:mod:`chair_perception.io.depth_image`: an Image of a depth encoding with a CameraInfo
    beside it), when it has one. A recording with no Odometry topic at all but a ``/tf``
    gets ``/tf``:
    its ``odom`` → robot transforms are the odometry (:mod:`chair_perception.io.tf_odometry`).
    A recording that cannot be read keeps the contract's names (reading it says why). Raises
    ``BagError`` naming the candidates when the recording has several topics of a type and
    none of the contract's name.
    """
    chosen = [cloud_topic, odom_topic]
    wanted = ((CLOUD_TOPIC, CLOUD_TYPE, "--cloud-topic"), (ODOM_TOPIC, ODOM_TYPE, "--odom-topic"))
    if all(chosen):
        return str(cloud_topic), str(odom_topic), []
    try:
        with BagReader(path, typestore_types=True) as reader:
            recorded = dict(reader.topics)
    except BagError:
        recorded = {}
    notes = []
    for k, (name, type_name, flag) in enumerate(wanted):
        if chosen[k]:
            continue
        of_type = sorted(t for t, ty in recorded.items() if ty == type_name)
        if not of_type:  # none of the type: what the recording has instead, if anything
            instead = (_depth_fallback(path, recorded, flag) if type_name == CLOUD_TYPE
                       else _tf_fallback(recorded, flag))
            if instead is None:
                chosen[k] = name  # the contract's: the reader says it is missing
            else:
                chosen[k] = instead[0]
                notes.append(instead[1])
            continue
        if recorded.get(name) == type_name:
            chosen[k] = name  # the contract's
            continue
        if len(of_type) > 1:
            raise BagError(f"{path}: no {name} topic of type {type_name} and several "
                           f"others ({', '.join(of_type)}); choose one with {flag}")
        chosen[k] = of_type[0]
        notes.append(f"{type_name.rsplit('/', 1)[-1]} from {of_type[0]} (the recording's only "
                     f"{type_name} topic; {flag} chooses another)")
    return str(chosen[0]), str(chosen[1]), notes


def _depth_fallback(path: str | Path, recorded: dict[str, str], flag: str
                    ) -> tuple[str, str] | None:
    """For a recording with no PointCloud2 topic: its depth image topic and a note, or
    None; ``BagError`` when it has several."""
    from chair_perception.io.depth_image import camera_info_topic, depth_image_topics

    depth = depth_image_topics(path, recorded)
    if len(depth) > 1:
        raise BagError(f"{path}: no {CLOUD_TYPE} topic and several depth image topics "
                       f"({', '.join(depth)}); choose one with {flag}")
    if not depth:
        return None
    return depth[0], (f"clouds from the depth images on {depth[0]} with "
                      f"{camera_info_topic(recorded, depth[0])} (the recording has no "
                      f"{CLOUD_TYPE} topic; {flag} chooses another)")


def _tf_fallback(recorded: dict[str, str], flag: str) -> tuple[str, str] | None:
    """For a recording with no Odometry topic: ``/tf`` and a note when it has one."""
    if recorded.get(TF_TOPIC) != TF_TYPE:
        return None
    return TF_TOPIC, (f"odometry from {TF_TOPIC}, its odom -> robot frame transforms (the "
                      f"recording has no {ODOM_TYPE} topic; {flag} chooses another)")
