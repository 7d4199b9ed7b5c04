"""Typed rosbag2 (MCAP, version 9) writing and reading over `rosbags`, without rosbag2 itself.

Facts this module is built on (checked against rosbags 0.11.9, rclpy 7.1 / Fast DDS):

* rosbags' Writer defaults to sqlite3; we always ask for MCAP, version 9, and create every
  connection from the Jazzy typestore, so the MCAP carries ros2msg schemas (Foxglove, PlotJuggler
  and mcap_ros2 decode from them) and the type hash (RIHS01).
* Raw CDR from an rclpy subscription created with ``raw=True`` is accepted. rclpy's
  ``serialize_message`` output is not safe to store: a message ending in an empty float64 sequence
  (e.g. a JointState without effort) comes out with trailing padding that rosbags' deserializer
  refuses ("CDR message size mismatch"), and other messages carry uninitialised padding bytes.
  Serialise with :func:`serialize` (the typestore's ``serialize_cdr``) instead.
* Raw CDR delivered by Fast DDS keeps whatever stale bytes the publisher's payload pool held in the
  alignment padding, so identical messages can arrive as different bytes. :func:`canonical` gives
  what a re-encoding through the typestore gives (zero padding), by walking the bytes where that is
  exact (`cdr_canon`); the recorder uses it so bag payloads are deterministic.
* rosbags' MCAP writer closes a chunk only past 1 MiB and writes the summary (and metadata.yaml) only
  on close; it has no chunk-size option. :class:`BagWriter` plugs in a subclass that closes chunks at
  ``chunk_bytes`` and on :meth:`BagWriter.flush`, and flushes the file each time, so a SIGKILLed
  recording loses at most the pending chunk (measured with the recorder at the experiment's four
  200 Hz streams, 64 KiB chunks: 28-290 messages, at most 0.36 s). Neither rosbags' reader ("File
  end magic is invalid") nor mcap's seeking reader (it reads garbage as the footer) opens such a
  truncated file; :func:`recover` scans it linearly and stops at the first incomplete record, and
  :func:`reindex` rewrites it as a complete bag (`par4 bag repair` does it in place, see bag_tool).
* Each MCAP message record has a log time, a publish time and a sequence number. rosbags' writer
  sets both times to its one timestamp and the sequence to 0; :class:`BagWriter` writes all three
  (the recorder: log time = receive time, publish time = send time, as rosbag2 in Jazzy). rosbags'
  reader returns only the log time; :func:`iter_raw` reads with mcap's seeking reader, which
  returns all three.
"""

from __future__ import annotations

import json
import struct
import subprocess
from binascii import crc32
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path
from types import TracebackType
from typing import Any

import yaml
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel as McapChannel
from mcap.records import Chunk, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from rosbags.interfaces import (
    Connection,
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import Reader, StoragePlugin, Writer, WriterError
from rosbags.rosbag2.enums import CompressionMode
from rosbags.rosbag2.metadata import parse_qos
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from par4_msgs_py import wiring

from . import cdr_canon

VERSION = 9
STORAGE = StoragePlugin.MCAP
# 64 KiB is ~0.25 s of the experiment's streams (~250 kB/s): the SIGKILL loss bound stays small
# while chunk and index overhead stays well under 1 %.
DEFAULT_CHUNK_BYTES = 64 * 1024
SIDECAR = "par4_recorder.json"  # counts and custom data, rewritten on every flush and on close


class BagError(RuntimeError):
    """A bag that cannot be written or read as asked; the message says why."""


@lru_cache(maxsize=1)
def typestore() -> Typestore:
    return get_typestore(Stores.ROS2_JAZZY)


def check_type(msgtype: str, store: Typestore | None = None) -> None:
    """Refuse types the Jazzy typestore does not know (e.g. par4_msgs), naming the fix."""
    store = store or typestore()
    if msgtype not in store.fielddefs:
        raise BagError(
            f"message type {msgtype!r} is not in the rosbags ROS2_JAZZY typestore; recorded topics "
            "must use standard interfaces, or register the definition first "
            "(rosbags.typesys.get_types_from_msg + Typestore.register) and pass that typestore"
        )


def serialize(msg: object, msgtype: str) -> bytes:
    """A rosbags message object -> canonical CDR (what a raw subscription delivers, zero padding)."""
    return bytes(typestore().serialize_cdr(msg, msgtype))


def deserialize(data: bytes | memoryview, msgtype: str) -> Any:
    return typestore().deserialize_cdr(bytes(data), msgtype)


def canonical(data: bytes | memoryview, msgtype: str) -> bytes:
    """Re-encode CDR so that equal messages are equal bytes (padding zeroed); validates as it goes.
    A payload in the loop nodes' own layout is canonical as it is; other types without a bool
    take `cdr_canon`'s walk over the bytes (the same result, 4-7x cheaper); the others the round
    trip through the typestore."""
    if any(layout.matches(data) for layout in _own_layouts().get(msgtype, ())):
        return bytes(data)
    store = typestore()
    fast = cdr_canon.canonical(data, msgtype, store)
    if fast is not None:
        return fast
    return round_trip(data, msgtype)


@lru_cache(maxsize=1)
def _own_layouts() -> dict[str, tuple]:
    """The loop nodes' own payloads (par4_msgs_py.cdr: 5 of a lockstep bag's 5.1 messages per
    tick), which are canonical as they come wherever they match their template: no walk needed."""
    from par4_msgs_py import cdr

    return {"sensor_msgs/msg/JointState": (cdr.RawJointState(),),
            "geometry_msgs/msg/PoseStamped": (cdr.RawPose(wiring.BASE_FRAME),),
            "std_msgs/msg/Float64MultiArray": (cdr.RawPacker(wiring.COMMAND_LAYOUT),
                                               cdr.RawPacker(wiring.CONTROLLER_STATE_LAYOUT)),
            "rosgraph_msgs/msg/Clock": (cdr.RawClock(),)}


def round_trip(data: bytes | memoryview, msgtype: str) -> bytes:
    """Deserialise and serialise again through the typestore: the reference for `canonical`."""
    store = typestore()
    return bytes(store.serialize_cdr(store.deserialize_cdr(bytes(data), msgtype), msgtype))


def qos_to_rosbags(qos: wiring.QoS) -> Qos:
    """Wiring QoS -> rosbags' offered-QoS record (deadline etc. unspecified, as rmw's defaults)."""
    zero = QosTime(0, 0)
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=qos.depth,
        reliability=QosReliability.RELIABLE if qos.reliable else QosReliability.BEST_EFFORT,
        durability=QosDurability.TRANSIENT_LOCAL if qos.transient_local else QosDurability.VOLATILE,
        deadline=zero,
        lifespan=zero,
        liveliness=QosLiveliness.SYSTEM_DEFAULT,
        liveliness_lease_duration=zero,
        avoid_ros_namespace_conventions=False,
    )


def qos_from_rosbags(profiles: Sequence[Qos]) -> wiring.QoS:
    """The recorded offered QoS -> wiring QoS (the first profile; volatile reliable when none)."""
    if not profiles:
        return wiring.STREAM
    q = profiles[0]
    return wiring.QoS(
        reliable=q.reliability != QosReliability.BEST_EFFORT,
        transient_local=q.durability == QosDurability.TRANSIENT_LOCAL,
        depth=max(1, q.depth),
    )


def git_revision(repo: str | Path | None = None) -> str:
    """`git describe`-style revision of the checkout ("unknown" outside git), for custom_data."""
    cwd = Path(repo) if repo else Path(__file__).resolve().parent.parent
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--abbrev=12"],
            cwd=cwd, capture_output=True, text=True, timeout=10, check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() or "unknown"


_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log, publish


class _ChunkedMcapWriter(McapWriter):
    """rosbags' MCAP storage with a configurable chunk size, an explicit flush, and message records
    that keep a publish time and a sequence number of their own."""

    chunk_bytes = DEFAULT_CHUNK_BYTES

    def write(self, connection: Connection, timestamp: int, data: bytes | memoryview,
              publish_time: int | None = None, sequence: int = 0) -> None:
        # McapWriter.write with the record's publish_time and sequence filled in (rosbags writes
        # the log time twice and sequence 0); the chunk bookkeeping is the same.
        publish = timestamp if publish_time is None else publish_time
        self.message_start_time = min(timestamp, self.message_start_time)
        self.message_end_time = max(timestamp, self.message_end_time)
        self.channel_stats[connection.id] += 1
        chunk = self.chunk
        chunk.message_start_time = min(timestamp, chunk.message_start_time)
        chunk.message_end_time = max(timestamp, chunk.message_end_time)
        chunk.msgs[connection.id].append((timestamp, chunk.bio.tell()))
        # The Message record (opcode 0x05, its length, channel, sequence, log and publish time, the
        # data) as write_record writes it, packed in one call: a BytesIO and five writes a message
        # were a quarter of the recorder's CPU.
        chunk.bio.write(_MESSAGE_HEAD.pack(0x05, 22 + len(data), connection.id, sequence & 0xFFFFFFFF,
                                           timestamp, publish))
        chunk.bio.write(data)
        if chunk.bio.tell() >= self.chunk_bytes:
            self.flush()

    def flush(self) -> None:
        # Only a chunk holding messages is closed: schema/channel records of topics that have not
        # spoken yet stay pending and land in front of their first message.
        if self.chunk.msgs:
            self.close_chunk()
        self.bio.flush()


class _Writer(Writer):
    STORAGE_PLUGINS = {**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: _ChunkedMcapWriter}

    def write(self, connection: Connection, timestamp: int, data: bytes | memoryview,
              publish_time: int | None = None, sequence: int = 0) -> None:
        """Writer.write (same checks and metadata bookkeeping) passing publish time and sequence."""
        storage = self.storage
        if not isinstance(storage, _ChunkedMcapWriter) or self.compression_mode != CompressionMode.NONE:
            raise WriterError("par4 bags are uncompressed MCAP")
        if connection not in self.connections:
            raise WriterError(f"Tried to write to unknown connection {connection!r}.")
        storage.write(connection, timestamp, data, publish_time, sequence)
        self.counts[connection.id] += 1
        self.min_timestamp = min(timestamp, self.min_timestamp)
        self.max_timestamp = max(timestamp, self.max_timestamp)


def _stringify(custom_data: Mapping[str, Any]) -> dict[str, str]:
    """custom_data must be str -> str; other values are stored as JSON so they round-trip."""
    return {str(k): v if isinstance(v, str) else json.dumps(v) for k, v in custom_data.items()}


class BagWriter:
    """Writes one rosbag2 bag directory: ``<path>/<name>.mcap`` + ``metadata.yaml`` (+ sidecar)."""

    def __init__(
        self,
        path: str | Path,
        custom_data: Mapping[str, Any] | None = None,
        *,
        chunk_bytes: int = DEFAULT_CHUNK_BYTES,
        store: Typestore | None = None,
    ) -> None:
        self.path = Path(path)
        self._store = store or typestore()
        try:
            self._writer = _Writer(self.path, version=VERSION, storage_plugin=STORAGE)
            self._writer.open()
        except WriterError as exc:
            raise BagError(str(exc)) from exc
        storage = self._writer.storage
        assert isinstance(storage, _ChunkedMcapWriter)
        storage.chunk_bytes = max(1, int(chunk_bytes))
        self._storage = storage
        self._connections: dict[str, Connection] = {}
        self.counts: dict[str, int] = {}
        self.custom_data: dict[str, str] = {}
        for key, value in _stringify(custom_data or {}).items():
            self.set_custom_data(key, value)
        self._closed = False
        self._write_sidecar()

    @property
    def mcap_path(self) -> Path:
        return self._storage.path

    def set_custom_data(self, key: str, value: Any) -> None:
        (key, value), = _stringify({key: value}).items()
        self.custom_data[key] = value
        self._writer.set_custom_data(key, value)

    def add_topic(self, topic: str, msgtype: str, qos: wiring.QoS | Sequence[Qos] = ()) -> Connection:
        """Register a topic with its schema and the QoS its publishers offer (recorded per topic)."""
        if topic in self._connections:
            raise BagError(f"topic {topic} already added")
        check_type(msgtype, self._store)
        offered = [qos_to_rosbags(qos)] if isinstance(qos, wiring.QoS) else list(qos)
        conn = self._writer.add_connection(
            topic, msgtype, typestore=self._store, offered_qos_profiles=offered
        )
        self._connections[topic] = conn
        self.counts[topic] = 0
        return conn

    def write(self, topic: str, log_time_ns: int, data: bytes | memoryview, *, canon: bool = False,
              publish_time_ns: int | None = None, sequence: int = 0) -> None:
        """Append serialized CDR; `canon` re-encodes it first (deterministic bytes, validated).

        publish_time_ns: the MCAP record's publish time (default: the log time); sequence: its
        sequence number (the publisher's, mod 2**32; 0 = unknown)."""
        conn = self._connections.get(topic)
        if conn is None:
            raise BagError(f"topic {topic} was not added to {self.path}")
        if canon:
            data = canonical(data, conn.msgtype)
        publish = None if publish_time_ns is None else int(publish_time_ns)
        self._writer.write(conn, int(log_time_ns), data, publish, int(sequence))
        self.counts[topic] += 1

    def write_message(self, topic: str, log_time_ns: int, msg: object) -> None:
        """Append a rosbags message object (typestore classes), serialised canonically."""
        conn = self._connections.get(topic)
        if conn is None:
            raise BagError(f"topic {topic} was not added to {self.path}")
        self.write(topic, log_time_ns, serialize(msg, conn.msgtype))

    def flush(self) -> None:
        """Close the pending chunk and push it to the OS: it survives a SIGKILL from now on."""
        if not self._closed:
            self._storage.flush()
            self._write_sidecar()

    def close(self) -> None:
        if self._closed:
            return
        self.set_custom_data("par4.message_counts", json.dumps(self.counts, sort_keys=True))
        self._writer.close()
        self._closed = True
        self._write_sidecar(closed=True)

    def abort(self) -> None:
        if not self._closed:
            self._writer.abort()
            self._closed = True

    def _write_sidecar(self, closed: bool = False) -> None:
        # Atomic replace: a reader (or a SIGKILL) never sees half a file.
        body = {"closed": closed, "counts": self.counts, "custom_data": self.custom_data}
        tmp = self.path / (SIDECAR + ".tmp")
        tmp.write_text(json.dumps(body, indent=1, sort_keys=True))
        tmp.replace(self.path / SIDECAR)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


# --- reading ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class TopicInfo:
    name: str
    msgtype: str
    count: int
    qos: wiring.QoS


@dataclass(frozen=True)
class BagInfo:
    path: Path
    storage: str
    version: int
    custom_data: dict[str, str]
    topics: dict[str, TopicInfo] = field(default_factory=dict)
    start_ns: int = 0
    duration_ns: int = 0


@dataclass(frozen=True)
class RawMessage:
    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes
    publish_time_ns: int = 0  # MCAP publish time (the recorder: the send time in real time)
    sequence: int = 0  # MCAP sequence (the recorder: the publisher's sequence number, mod 2**32)


def read_metadata(path: str | Path) -> dict[str, Any]:
    """The bag directory's metadata.yaml (rosbag2_bagfile_information), or BagError."""
    meta = Path(path) / "metadata.yaml"
    try:
        doc = yaml.safe_load(meta.read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise BagError(f"{meta}: {exc} (a killed recording has none: run `par4 bag repair {path}`)") from exc
    return doc.get("rosbag2_bagfile_information", {})


def read_info(path: str | Path) -> BagInfo:
    path = Path(path)
    meta = read_metadata(path)
    topics = {}
    for entry in meta.get("topics_with_message_count", []):
        tm = entry["topic_metadata"]
        topics[tm["name"]] = TopicInfo(
            tm["name"], tm["type"], int(entry.get("message_count", 0)),
            qos_from_rosbags(parse_qos(tm.get("offered_qos_profiles") or [])),
        )
    return BagInfo(
        path=path,
        storage=str(meta.get("storage_identifier", "")),
        version=int(meta.get("version", 0)),
        custom_data={str(k): str(v) for k, v in (meta.get("custom_data") or {}).items()},
        topics=topics,
        start_ns=int(meta.get("starting_time", {}).get("nanoseconds_since_epoch", 0)),
        duration_ns=int(meta.get("duration", {}).get("nanoseconds", 0)),
    )


def read_all(path: str | Path) -> dict[str, list[Any]]:
    """Every message of a closed bag, decoded (the Jazzy typestore), per topic in log-time order:
    for tests, benchmarks and short analyses, not for streaming long bags."""
    out: dict[str, list[Any]] = {}
    for m in iter_raw(path):
        out.setdefault(m.topic, []).append(deserialize(m.data, m.msgtype))
    return out


def iter_raw(path: str | Path, topics: Sequence[str] | None = None) -> Iterator[RawMessage]:
    """Messages of a closed bag in log-time order (file order among equal log times), optionally
    only `topics`, with publish time and sequence (mcap's seeking reader: rosbags' drops both)."""
    yield from _raw(path, topics, log_time_order=True)


def read_raw(path: str | Path, topics: Sequence[str] | None = None) -> list[RawMessage]:
    """iter_raw's messages in its order, as a list: read in file order and sorted by log time
    (a stable sort keeps file order among equal times, as mcap's heap does), which takes half
    the time of mcap's ordered reading (0.26 against 0.47 s for a 40 s run's bag)."""
    return sorted(_raw(path, topics, log_time_order=False), key=lambda m: m.log_time_ns)


def _raw(path: str | Path, topics: Sequence[str] | None, log_time_order: bool) -> Iterator[RawMessage]:
    mcap = mcap_file(path)
    damage = mcap_damage(mcap)
    if damage:
        raise BagError(f"{path}: {damage}; run `par4 bag repair {path}` first")
    wanted = None if topics is None else set(topics)
    with mcap.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None:
            raise BagError(f"{mcap}: no summary section; run `par4 bag repair {path}` first")
        chosen = None if wanted is None else [c.topic for c in summary.channels.values() if c.topic in wanted]
        if chosen is not None and not chosen:
            return
        for schema, channel, msg in reader.iter_messages(topics=chosen, log_time_order=log_time_order):
            yield RawMessage(channel.topic, schema.name if schema else "", msg.log_time, msg.data,
                             msg.publish_time, msg.sequence)


def cell_of(custom: Mapping[str, str]) -> str:
    """The node namespace of the cell a bag was recorded in (custom_data par4.namespace, written by
    the recorder; bags from before it: the default cell)."""
    return wiring.cell_namespace(custom.get("par4.namespace"))


def cell_topics(custom: Mapping[str, str]) -> dict[str, str]:
    """The bag's real topic name -> the default cell's name of the same wiring topic. A bag stores
    its topics under the names its cell used (/cell2/par4/joint_states, /cell2/clock: what `ros2 bag`
    and `par4 play` see); readers that know the wiring's names (the report) read through this."""
    ns = cell_of(custom)
    return {wiring.topic_name(k, ns): wiring.topic_name(k) for k in wiring.TOPICS}


def as_default_cell(msgs: Iterable[RawMessage], custom: Mapping[str, str]) -> Iterator[RawMessage]:
    """`msgs` with their topics renamed to the default cell's names (see cell_topics)."""
    names = cell_topics(custom)
    for m in msgs:
        yield m if names.get(m.topic, m.topic) == m.topic else replace(m, topic=names[m.topic])


def connection_qos(path: str | Path) -> dict[str, tuple[str, wiring.QoS]]:
    """topic -> (msgtype, offered QoS) as recorded in the bag."""
    with Reader(Path(path)) as reader:
        out: dict[str, tuple[str, wiring.QoS]] = {}
        for c in reader.connections:
            out[c.topic] = (c.msgtype, qos_from_rosbags(getattr(c.ext, "offered_qos_profiles", [])))
        return out


def mcap_file(path: str | Path) -> Path:
    path = Path(path)
    if path.is_file():
        return path
    files = sorted(path.glob("*.mcap"))
    if not files:
        raise BagError(f"no .mcap file in {path}")
    return files[0]


MCAP_MAGIC = b"\x89MCAP0\r\n"
_FOOTER = 1 + 8 + 20  # opcode, record length, summary_start + summary_offset_start + summary_crc


def mcap_damage(path: str | Path) -> str | None:
    """Why an MCAP file is not complete (no end magic or footer: a killed recording), or None.

    A seeking reader starts from the footer at the very end; without it, it reads garbage."""
    f = mcap_file(path)
    size = f.stat().st_size
    with f.open("rb") as fh:
        head = fh.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC:
            return "not an MCAP file (bad start magic)"
        if size < 2 * len(MCAP_MAGIC) + _FOOTER:
            return "truncated MCAP (no footer)"
        fh.seek(size - len(MCAP_MAGIC) - _FOOTER)
        tail = fh.read()
    if tail[-len(MCAP_MAGIC):] != MCAP_MAGIC:
        return "truncated MCAP (no end magic: the recording did not close)"
    if tail[0] != 0x02 or struct.unpack_from("<Q", tail, 1)[0] != 20:
        return "truncated MCAP (no footer record)"
    return None


def needs_repair(path: str | Path) -> str | None:
    """Why a bag directory cannot be opened as a complete rosbag2 bag, or None when it can."""
    path = Path(path)
    if path.is_dir() and not (path / "metadata.yaml").exists():
        return "no metadata.yaml (the recording did not close)"
    try:
        return mcap_damage(path)
    except (BagError, OSError) as exc:
        return str(exc)


def _complete_records(path: str | Path) -> Iterator[Any]:
    """The records of a possibly truncated MCAP in file order, chunks opened, stopping quietly at
    the first incomplete one: every chunk completely written comes whole, a partial one not at all."""
    with mcap_file(path).open("rb") as f:
        records = StreamReader(f, emit_chunks=True, record_size_limit=1 << 30).records
        while True:
            try:
                record = next(records)
                inner = _chunk_records(record) if isinstance(record, Chunk) else [record]
            except (StopIteration, McapError, struct.error, EOFError, ValueError):
                return  # the end, or a truncated tail: the end of what was flushed
            yield from inner


def recover(path: str | Path) -> Iterator[RawMessage]:
    """Messages of a possibly truncated MCAP (a SIGKILLed recording), in file order."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, McapChannel] = {}
    for rec in _complete_records(path):
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, McapChannel):
            channels[rec.id] = rec
        elif isinstance(rec, Message) and rec.channel_id in channels:
            ch = channels[rec.channel_id]
            schema = schemas.get(ch.schema_id)
            yield RawMessage(ch.topic, schema.name if schema else "", rec.log_time, rec.data,
                             rec.publish_time, rec.sequence)


def recovered_channels(path: str | Path) -> dict[str, tuple[str, list[Qos]]]:
    """topic -> (msgtype, offered QoS) of every channel a possibly truncated MCAP announced."""
    out: dict[str, tuple[str, list[Qos]]] = {}
    schemas: dict[int, str] = {}
    for rec in _complete_records(path):
        if isinstance(rec, Schema):
            schemas[rec.id] = rec.name
        elif isinstance(rec, McapChannel) and rec.topic not in out:
            qos = parse_qos(rec.metadata.get("offered_qos_profiles", "")) if rec.metadata else []
            out[rec.topic] = (schemas.get(rec.schema_id, ""), qos)
    return out


def _chunk_records(chunk: Chunk) -> list[Any]:
    """The records of one complete chunk; ValueError for a chunk cut short or corrupted."""
    if chunk.compression == "" and len(chunk.data) != chunk.uncompressed_size:
        raise ValueError("truncated chunk")
    if chunk.uncompressed_crc and chunk.compression == "" and crc32(chunk.data) != chunk.uncompressed_crc:
        raise ValueError("chunk CRC mismatch")
    return breakup_chunk(chunk)


def reindex(src: str | Path, dst: str | Path, extra_custom: Mapping[str, Any] | None = None) -> int:
    """Rewrite a killed recording `src` as a complete bag `dst`; returns the messages recovered.

    Log and publish times and sequence numbers are kept; QoS from the channels' recorded offered
    profiles; custom data from the recorder's sidecar when there is one, plus `extra_custom`.
    """
    src = Path(src)
    custom = dict(sidecar(src).get("custom_data", {}))
    custom.update(_stringify(extra_custom or {}))
    custom.setdefault("par4.recovered_from", str(src))
    wired = {t.name: t.qos for t in wiring.TOPICS.values()}
    announced = recovered_channels(src)
    n = 0
    with BagWriter(dst, custom) as out:
        # Every channel the file announced, in its order (a topic that never spoke keeps its entry),
        # with the offered QoS the recording stored (the wiring's when it stored none).
        for topic, (msgtype, qos) in announced.items():
            if msgtype:
                out.add_topic(topic, msgtype, qos or wired.get(topic, wiring.STREAM))
        for m in recover(src):
            if m.topic not in out.counts:
                out.add_topic(m.topic, m.msgtype, wired.get(m.topic, wiring.STREAM))
            out.write(m.topic, m.log_time_ns, m.data, publish_time_ns=m.publish_time_ns, sequence=m.sequence)
            n += 1
    return n


def sidecar(path: str | Path) -> dict[str, Any]:
    """The recorder's sidecar (counts at its last flush, custom data) next to `path`, or {}."""
    path = Path(path)
    side = path / SIDECAR if path.is_dir() else path.parent / SIDECAR
    try:
        doc = json.loads(side.read_text())
    except (OSError, ValueError):
        return {}
    return doc if isinstance(doc, dict) else {}
