"""Rollouts recorded to MCAP files in the ROS 2 profile, and read back.

A file written here is what `ros2 bag record -s mcap` would write for the same messages:
header profile "ros2"; one schema per message type, encoding "ros2msg", holding the type's
complete definition (its .msg text and, after rosbag2's delimiter lines, every type it uses);
one channel per topic, message encoding "cdr"; message bytes from rclpy's serializer.
log_time and publish_time are the simulated time in ns (sim_time_s * 1e9, no offset), so a
rollout starts near the epoch in `ros2 bag info`; the wall-clock start is in the metadata.

Messages go into zstd-compressed chunks of about CHUNK_SIZE bytes (uncompressed), each written
out whole once it fills, so a process that dies mid-rollout leaves a file readable up to its
last complete chunk (`read_recording(path, allow_truncated=True)`).
"""
from __future__ import annotations

import datetime
import importlib
import importlib.metadata
import json
import math
import os
import platform
import re
import sys
from functools import lru_cache
from pathlib import Path
from typing import Any, NamedTuple

from mcap.exceptions import EndOfFile, InvalidMagic
from mcap.records import Channel, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
from rclpy.serialization import deserialize_message, serialize_message

from .. import __version__

# ~15 steps of a typical rollout (25 voxel markers + node features + a status string, ~17 KB)
# per chunk: a few hundred steps give tens of chunks, and a crash loses under a second of sim.
CHUNK_SIZE = 256 * 1024
METADATA_NAME = "codesign_ros"
VERSION_KEYS = ("codesign_ros_version", "evogym_version", "torch_version", "mcap_version",
                "python_version")
# A record longer than this is a corrupt length field, not data (a rollout's chunks are KBs).
_RECORD_SIZE_LIMIT = 1 << 30

# rosbag2's own conventions (rosbag2_cpp local_message_definition_source.cpp), kept exactly so
# the schema text is byte-for-byte what `ros2 bag record` stores for the same type.
_DELIMITER = "=" * 80 + "\n"
_TYPENAME = re.compile(r"^([a-zA-Z0-9_]+)/(?:msg/)?([a-zA-Z0-9_]+)$")
_MSG_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = frozenset({"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16",
                         "uint16", "int32", "uint32", "int64", "uint64", "string"})
_MAX_DEPTH = 50


class RecordingError(Exception):
    """A recording that cannot be written or read: truncated, corrupt, or not ROS 2 MCAP."""


class RecordedMessage(NamedTuple):
    topic: str
    message: Any
    log_time_ns: int


# --- message definitions -------------------------------------------------------------------

def message_type_name(msg_or_type) -> str:
    """Return the type name ("pkg/msg/Type") of an rclpy message instance or class."""
    cls = msg_or_type if isinstance(msg_or_type, type) else type(msg_or_type)
    parts = cls.__module__.split(".")
    if len(parts) < 2 or not hasattr(cls, "get_fields_and_field_types"):
        raise TypeError(f"{cls.__module__}.{cls.__qualname__} is not a ROS 2 message type")
    return f"{parts[0]}/{parts[1]}/{cls.__name__}"


def _share_dirs() -> list[Path]:
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)  # the ros-jazzy-* wheels install share/ into the venv
    return [Path(p) / "share" for p in dict.fromkeys(prefixes)]


def _interface_file(type_name: str, suffix: str) -> Path | None:
    match = _TYPENAME.match(type_name)
    if match is None:
        raise RecordingError(f"message type name {type_name!r} is not pkg/Type or pkg/msg/Type")
    package, name = match.groups()
    for share in _share_dirs():
        candidate = share / package / "msg" / f"{name}{suffix}"
        if candidate.is_file():
            return candidate
    return None


@lru_cache(maxsize=None)
def _msg_spec(type_name: str) -> tuple[str, tuple[str, ...]]:
    """(.msg text, sorted dependency names as written in it) of one type."""
    path = _interface_file(type_name, ".msg")
    if path is None:
        raise RecordingError(
            f"no .msg definition of {type_name} under "
            f"{', '.join(str(s) for s in _share_dirs())} (is its ros-jazzy-* package installed?)")
    text = path.read_bytes().decode("utf-8")
    package = _TYPENAME.match(type_name).group(1)
    deps = set()
    for match in _MSG_FIELD_TYPE.finditer(text):
        field_type = match.group(1)
        if field_type in _PRIMITIVES:
            continue
        deps.add(field_type if "/" in field_type else f"{package}/{field_type}")
    return text, tuple(sorted(deps))


@lru_cache(maxsize=None)
def message_definition(type_name: str) -> str:
    r"""Complete ros2msg definition of `type_name` ("pkg/msg/Type"), as rosbag2 writes it.

    The type's .msg text first, then each type it uses, depth first in sorted order, once
    each, after "\n" + 80 "=" + "\nMSG: pkg/Type\n".
    """
    seen: set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise RecordingError(f"definition of {type_name} nests deeper than {_MAX_DEPTH}")
        text, deps = _msg_spec(name)
        parts = [text]
        for dep in deps:
            if dep not in seen:
                seen.add(dep)
                parts.append(f"\n{_DELIMITER}MSG: {dep}\n")
                parts.append(append(dep, depth - 1))
        return "".join(parts)

    return append(type_name, _MAX_DEPTH)


@lru_cache(maxsize=None)
def _type_hash(type_name: str) -> str | None:
    """RIHS01 type hash from the .json the rosidl generator installs, when it is there."""
    path = _interface_file(type_name, ".json")
    if path is None:
        return None
    try:
        for entry in json.loads(path.read_text()).get("type_hashes", []):
            if entry.get("type_name") == type_name:
                return entry.get("hash_string")
    except (OSError, ValueError, AttributeError):
        pass
    return None


def _package_version(name: str) -> str:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def software_versions() -> dict[str, str]:
    """Versions recorded with every rollout (read from package metadata; imports nothing)."""
    return {
        "codesign_ros_version": __version__,
        "evogym_version": _package_version("evogym"),
        "torch_version": _package_version("torch"),
        "mcap_version": _package_version("mcap"),
        "python_version": platform.python_version(),
    }


# --- writing -------------------------------------------------------------------------------

class RolloutRecorder:
    """Writes rclpy messages on named topics to one MCAP file (ROS 2 profile).

        with RolloutRecorder("best.mcap", {"task": "Walker-v0", "method": "gat"}) as rec:
            rec.write("/rollout/markers", marker_array, sim_time_s=t)

    `metadata` (str -> str) goes into one MCAP metadata record named "codesign_ros", together
    with the software versions and the wall-clock start time; it is written before any
    message, so even a truncated file keeps it.
    """

    def __init__(self, path, metadata: dict[str, str], chunk_size: int = CHUNK_SIZE,
                 compression: CompressionType = CompressionType.ZSTD):
        for key, value in metadata.items():
            if not isinstance(key, str) or not isinstance(value, str):
                raise TypeError(f"metadata must map str to str; got {key!r}: {value!r}")
        clash = sorted(set(metadata) & {*VERSION_KEYS, "wall_clock_start_utc"})
        if clash:
            raise ValueError(f"metadata keys {clash} are set by the recorder")
        self.path = Path(path)
        self._file = open(self.path, "wb")
        try:
            self._writer = Writer(self._file, chunk_size=chunk_size, compression=compression)
            self._writer.start(profile="ros2", library=f"codesign_ros {__version__}")
            start = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
            self._writer.add_metadata(METADATA_NAME, {
                **metadata, **software_versions(), "wall_clock_start_utc": start})
            self._file.flush()
        except BaseException:
            self._file.close()
            raise
        self._schemas: dict[type, int] = {}
        self._channels: dict[str, tuple[int, type]] = {}
        self._sequence: dict[int, int] = {}
        self._closed = False

    def __enter__(self) -> RolloutRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _channel(self, topic: str, cls: type) -> int:
        known = self._channels.get(topic)
        if known is not None:
            channel_id, known_cls = known
            if known_cls is not cls:
                raise TypeError(f"topic {topic} carries {message_type_name(known_cls)}, "
                                f"not {message_type_name(cls)}")
            return channel_id
        type_name = message_type_name(cls)
        schema_id = self._schemas.get(cls)
        if schema_id is None:
            schema_id = self._writer.register_schema(
                name=type_name, encoding="ros2msg",
                data=message_definition(type_name).encode("utf-8"))
            self._schemas[cls] = schema_id
        # rosbag2 stores these two per topic; an empty QoS list lets a player use its defaults.
        channel_meta = {"offered_qos_profiles": ""}
        type_hash = _type_hash(type_name)
        if type_hash:
            channel_meta["topic_type_hash"] = type_hash
        channel_id = self._writer.register_channel(
            topic=topic, message_encoding="cdr", schema_id=schema_id, metadata=channel_meta)
        self._channels[topic] = (channel_id, cls)
        self._sequence[channel_id] = 0
        return channel_id

    def write(self, topic: str, msg, sim_time_s: float) -> None:
        """Record `msg` (an rclpy message) on `topic` at simulated time `sim_time_s` (s, >= 0)."""
        self.write_serialized(topic, type(msg), serialize_message(msg), sim_time_s)

    def write_serialized(self, topic: str, cls: type, data: bytes, sim_time_s: float) -> None:
        """Record a message of type `cls` already serialized to CDR.

        `data` is what `serialize_message` gives and a publisher sends, so a message published
        and recorded is serialized once.
        """
        if self._closed:
            raise RecordingError(f"{self.path}: write after close")
        if not (sim_time_s >= 0.0 and math.isfinite(sim_time_s)):
            raise ValueError(f"sim_time_s must be finite and >= 0, got {sim_time_s}")
        channel_id = self._channel(topic, cls)
        stamp = round(sim_time_s * 1e9)
        sequence = self._sequence[channel_id] = self._sequence[channel_id] + 1
        self._writer.add_message(channel_id=channel_id, log_time=stamp, publish_time=stamp,
                                 data=data, sequence=sequence)
        # A chunk that just filled went to the file in one write; push out the small index
        # records after it too, so the chunk is complete on disk if we die now.
        self._file.flush()

    def close(self) -> None:
        """Write the last chunk, indexes and footer; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        finally:
            self._file.close()


# --- reading -------------------------------------------------------------------------------

def _message_class(type_name: str):
    try:
        from rosidl_runtime_py.utilities import get_message
    except ImportError:
        get_message = None
    if get_message is not None:
        return get_message(type_name)
    parts = type_name.split("/")
    if len(parts) != 3:
        raise ValueError(f"schema name {type_name!r} is not pkg/msg/Type")
    return getattr(importlib.import_module(f"{parts[0]}.{parts[1]}"), parts[2])


def _records(path: Path, allow_truncated: bool):
    """Yield the file's records in order (chunks opened), ending with its Footer.

    Raises RecordingError unless the file is complete; with allow_truncated, a file that just
    stops (a crash mid-recording) ends quietly after its last complete record.
    """
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise RecordingError(f"{path}: cannot open recording ({exc.strerror})") from exc
    if size == 0:
        raise RecordingError(f"{path}: empty file, not an MCAP recording")
    with open(path, "rb") as fh:
        reader = StreamReader(fh, validate_crcs=True, record_size_limit=_RECORD_SIZE_LIMIT)
        first = True
        try:
            for record in reader.records:
                if first:
                    if not isinstance(record, Header):
                        raise RecordingError(
                            f"{path}: corrupt MCAP file: first record is "
                            f"{type(record).__name__}, not Header")
                    if record.profile != "ros2":
                        raise RecordingError(
                            f"{path}: MCAP profile is {record.profile!r}, not 'ros2'")
                    first = False
                yield record
        except RecordingError:
            raise
        except InvalidMagic as exc:
            raise RecordingError(f"{path}: not an MCAP file (bad magic bytes at the start "
                                 f"or end: {exc.args[0] if exc.args else exc})") from exc
        except EndOfFile as exc:
            if allow_truncated and not first:
                return
            where = fh.tell()
            raise RecordingError(
                f"{path}: truncated MCAP recording: the file ({size} bytes) ends inside a "
                f"record (read up to byte {where}), before its footer; the process writing it "
                f"probably died. read_recording(path, allow_truncated=True) returns the "
                f"messages of its complete chunks") from exc
        except Exception as exc:  # McapError, CRC mismatch, bad zstd data, garbage fields...
            raise RecordingError(f"{path}: corrupt MCAP file: {type(exc).__name__}: {exc}") \
                from exc


def read_recording(path, allow_truncated: bool = False) -> list[RecordedMessage]:
    """All messages of a recording, in the order written: [(topic, rclpy message, log_time_ns)].

    A truncated or corrupt file raises RecordingError naming the file and the fault. With
    allow_truncated=True a file cut short (no footer) gives the messages of its complete
    chunks instead; corruption still raises.
    """
    path = Path(path)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    decoders: dict[int, type] = {}
    out: list[RecordedMessage] = []
    for record in _records(path, allow_truncated):
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Message):
            cls = decoders.get(record.channel_id)
            if cls is None:
                cls = decoders[record.channel_id] = _channel_class(path, record.channel_id,
                                                                   channels, schemas)
            try:
                msg = deserialize_message(record.data, cls)
            except Exception as exc:  # rclpy raises bare exceptions from C
                raise RecordingError(
                    f"{path}: message at log_time {record.log_time} on "
                    f"{channels[record.channel_id].topic} does not decode as "
                    f"{message_type_name(cls)}: {exc}") from exc
            out.append(RecordedMessage(channels[record.channel_id].topic, msg, record.log_time))
    return out


def _channel_class(path: Path, channel_id: int, channels: dict, schemas: dict) -> type:
    channel = channels.get(channel_id)
    if channel is None:
        raise RecordingError(f"{path}: corrupt MCAP file: message on unknown channel "
                             f"{channel_id}")
    if channel.message_encoding != "cdr":
        raise RecordingError(f"{path}: topic {channel.topic} is encoded as "
                             f"{channel.message_encoding!r}, not ROS 2 'cdr'")
    schema = schemas.get(channel.schema_id)
    if schema is None or schema.encoding != "ros2msg":
        raise RecordingError(f"{path}: topic {channel.topic} has no ros2msg schema")
    try:
        return _message_class(schema.name)
    except (ImportError, AttributeError, ValueError, LookupError) as exc:
        raise RecordingError(f"{path}: topic {channel.topic} has type {schema.name}, which "
                             f"is not installed here ({exc})") from exc


def recording_metadata(path) -> dict[str, str]:
    """Return the "codesign_ros" metadata record of a recording (task, method, versions, ...).

    Reads only as far as that record (it precedes every message), so it also works on a
    file cut short by a crash.
    """
    path = Path(path)
    for record in _records(path, allow_truncated=True):
        if isinstance(record, Metadata) and record.name == METADATA_NAME:
            return dict(record.metadata)
        if isinstance(record, Footer):
            break
    raise RecordingError(f"{path}: no '{METADATA_NAME}' metadata record; not written by "
                         f"RolloutRecorder")
