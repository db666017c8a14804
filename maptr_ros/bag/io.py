"""Reading and writing rosbag2 bags (mcap or sqlite3) of ROS message objects.

Messages are the generated ROS 2 Python classes (``sensor_msgs.msg.Image``, ...); they are
serialised to CDR with ``rclpy.serialization`` and stored with ``rosbags``, whose typestore
(the Jazzy types plus ``maptr_msgs``) supplies the message definitions the bag records.

Reading decodes each topic with the definition the bag itself stores for it: where that
differs from this environment's (a bag recorded before a message gained a field, such as
``MapElement.id``), the bytes are decoded with the bag's definition (a ``rosbags``
typestore of its own) and carried over into this environment's class field by field, a
field the bag lacks keeping its default. Old bags stay readable, and replayable.

Damaged bags: when ``rosbags`` cannot open or finish reading an mcap file (truncated,
corrupt), reading falls back to the ``mcap`` stream reader, which yields every message up to
the damage; the problem is reported through ``ReadReport`` instead of an exception.
"""

from __future__ import annotations

import importlib
import os
import re
import sys
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

from maptr_ros.bag.errors import BagError

STORAGES = ("mcap", "sqlite3")


@cache
def typestore() -> Any:
    """The rosbags typestore: ROS 2 Jazzy's standard types plus ``maptr_msgs``."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict = {}
    for path in sorted(_maptr_msgs_dir().glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"maptr_msgs/msg/{path.stem}"))
    store.register(types)
    return store


def _maptr_msgs_dir() -> Path:
    candidates = [Path(__file__).resolve().parents[2] / "maptr_msgs" / "msg"]
    for prefix in os.environ.get("AMENT_PREFIX_PATH", sys.prefix).split(os.pathsep):
        candidates.append(Path(prefix) / "share" / "maptr_msgs" / "msg")
    for candidate in candidates:
        if (candidate / "MapElementArray.msg").exists():
            return candidate
    msg = "cannot find the maptr_msgs .msg files (is maptr_msgs installed?)"
    raise BagError(msg)


def msgtype_of(msg: object) -> str:
    """The ROS type name of a message object, e.g. ``sensor_msgs/msg/Image``."""
    module = type(msg).__module__.split(".")  # e.g. sensor_msgs.msg._image
    return f"{module[0]}/msg/{type(msg).__name__}"


@cache
def message_class(msgtype: str) -> type:
    """The generated Python class of a ROS type name (``pkg/msg/Name``)."""
    package, _, name = msgtype.split("/")
    try:
        return getattr(importlib.import_module(f"{package}.msg"), name)
    except (ImportError, AttributeError):
        msg = f"message type {msgtype} is not available in this environment"
        raise BagError(msg) from None


class BagWriter:
    """Writes ROS message objects into a new rosbag2 bag.

    Use as a context manager; topics are registered on first write.

    Args:
        path: the bag folder to create (must not exist).
        storage: ``mcap`` (the Jazzy default) or ``sqlite3``.
    """

    def __init__(self, path: str | Path, storage: str = "mcap") -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer

        if storage not in STORAGES:
            msg = f"unknown bag storage {storage!r}; expected one of {', '.join(STORAGES)}"
            raise BagError(msg)
        self.path = Path(path)
        if self.path.exists():
            msg = f"{self.path} already exists; choose a new output path"
            raise BagError(msg)
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        self._writer = Writer(self.path, version=9, storage_plugin=plugin)
        self._connections: dict[str, Any] = {}

    def __enter__(self) -> BagWriter:
        self._writer.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self._writer.close()

    def write(self, topic: str, msg: object, stamp_ns: int, qos: Any = None) -> None:
        """Serialise ``msg`` and append it to ``topic`` with receive time ``stamp_ns``."""
        from rclpy.serialization import serialize_message

        self.write_cdr(topic, msgtype_of(msg), serialize_message(msg), stamp_ns, qos)

    def write_cdr(
        self,
        topic: str,
        msgtype: str,
        data: bytes,
        stamp_ns: int,
        qos: Any = None,
        msgdef: tuple[str, str] | None = None,
    ) -> None:
        """Append already serialised CDR bytes of type ``msgtype`` to ``topic``.

        ``msgdef`` (definition text, RIHS01 hash) is needed for types outside the typestore.
        """
        connection = self._connections.get(topic)
        if connection is None:
            definition = {"msgdef": msgdef[0], "rihs01": msgdef[1]} if msgdef else {}
            connection = self._writer.add_connection(
                topic,
                msgtype,
                typestore=typestore(),
                offered_qos_profiles=list(qos) if qos else [],
                **definition,
            )
            self._connections[topic] = connection
        elif connection.msgtype != msgtype:
            msg = f"topic {topic} already holds {connection.msgtype}, not {msgtype}"
            raise BagError(msg)
        self._writer.write(connection, int(stamp_ns), data)


@dataclass(frozen=True)
class BagMessage:
    """One message of a bag: topic, type name, log time (ns), CDR bytes, and the definition
    the bag stores for its type (``ros2msg`` text; empty: unknown, this environment's)."""

    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes
    msgdef: str = ""

    def decode(self) -> Any:
        """The message as this environment's generated Python class (decoded with the bag's
        own definition where it differs; fields it lacks keep their defaults)."""
        from rclpy.serialization import deserialize_message

        cls = message_class(self.msgtype)
        store = bag_typestore(self.msgtype, self.msgdef)
        if store is None:
            return deserialize_message(self.data, cls)
        return _to_ros(store.deserialize_cdr(self.data, self.msgtype), cls)

    def current_cdr(self) -> bytes:
        """The CDR bytes in this environment's layout of the type (for publishing)."""
        if bag_typestore(self.msgtype, self.msgdef) is None:
            return self.data
        from rclpy.serialization import serialize_message

        return serialize_message(self.decode())


@cache
def bag_typestore(msgtype: str, msgdef: str) -> Any:
    """A typestore of the bag's definition ``msgdef`` of ``msgtype``, or None where that is
    this environment's definition (by RIHS01 hash) or the bag gives none."""
    if not msgdef:
        return None
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    current = typestore()
    if msgtype not in current.fielddefs:
        return None  # a type only rclpy knows: nothing to compare with
    store = get_typestore(Stores.EMPTY)
    try:
        store.register(get_types_from_msg(msgdef, msgtype))
        if store.hash_rihs01(msgtype) == current.hash_rihs01(msgtype):
            return None
    except Exception as exc:  # rosbags raises several types for a definition it cannot parse
        msg = f"cannot read the bag's definition of {msgtype}: {type(exc).__name__}: {exc}"
        raise BagError(msg) from None
    return store


#: A message type inside a field type (``sequence<geometry_msgs/Point>``, ``std_msgs/Header``).
_NESTED = re.compile(r"([A-Za-z0-9_]+)/([A-Za-z0-9_]+)")


def _to_ros(value: Any, cls: type) -> Any:
    """A ``rosbags`` message object as an instance of the rclpy class ``cls``: the fields the
    two share, by name, recursively; the others keep ``cls``'s defaults."""
    msg = cls()
    for name, field_type in cls.get_fields_and_field_types().items():
        if not hasattr(value, name):
            continue
        item = getattr(value, name)
        nested = _NESTED.search(field_type)
        if nested:
            inner = message_class(f"{nested.group(1)}/msg/{nested.group(2)}")
            item = (
                [_to_ros(v, inner) for v in item]
                if "<" in field_type or "[" in field_type
                else _to_ros(item, inner)
            )
        elif hasattr(item, "dtype"):
            item = item.tobytes() if item.dtype == "uint8" else item.tolist()
        setattr(msg, name, item)
    return msg


@dataclass
class ReadReport:
    """What reading a bag found: message counts per topic and any problems, by file."""

    path: Path
    counts: dict[str, int] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    out_of_order: int = 0

    @property
    def ok(self) -> bool:
        """True when the whole bag was read without problems."""
        return not self.problems


def read_bag(
    path: str | Path, topics: Iterable[str] | None = None, report: ReadReport | None = None
) -> Iterator[BagMessage]:
    """Every message of a bag (optionally only ``topics``), in log-time order.

    Problems (a truncated file, an unreadable chunk) end the iteration early and are added
    to ``report.problems``; a bag that cannot be opened at all raises ``BagError``.
    """
    path = Path(path)
    report = report if report is not None else ReadReport(path)
    wanted = set(topics) if topics is not None else None
    if not path.exists():
        msg = f"bag {path} does not exist"
        raise BagError(msg)
    last_ns = -1
    yielded = 0
    try:
        for message in _read_with_rosbags(path, wanted):
            yielded += 1
            last_ns = _account(report, message, last_ns)
            yield message
        return
    except BagError:
        raise
    except Exception as exc:  # rosbags raises many types for damaged files
        problem = f"{path}: {type(exc).__name__}: {exc}"
    mcap_files = sorted(path.glob("*.mcap")) if path.is_dir() else [path]
    mcap_files = [f for f in mcap_files if f.suffix == ".mcap"]
    if not mcap_files:
        report.problems.append(problem)
        if yielded == 0:
            raise BagError(problem)
        return
    # rosbags gave up: read what the mcap stream still holds, skipping what was yielded
    report.problems.append(problem)
    skipped = 0
    recovered = 0
    for message in _read_mcap_stream(mcap_files, wanted, report):
        recovered += 1
        if skipped < yielded:
            skipped += 1
            continue
        last_ns = _account(report, message, last_ns)
        yield message
    if recovered == 0 and yielded == 0:
        msg = "; ".join(report.problems)
        raise BagError(f"nothing readable in bag {path}: {msg}")


def _account(report: ReadReport, message: BagMessage, last_ns: int) -> int:
    report.counts[message.topic] = report.counts.get(message.topic, 0) + 1
    if message.log_time_ns < last_ns:
        report.out_of_order += 1
    return max(last_ns, message.log_time_ns)


def _read_with_rosbags(path: Path, wanted: set[str] | None) -> Iterator[BagMessage]:
    from rosbags.rosbag2 import Reader

    with Reader(path) as reader:
        connections = [c for c in reader.connections if wanted is None or c.topic in wanted]
        if not connections:
            return  # rosbags reads every connection when given none
        msgdefs = {c.id: _definition(c.msgdef) for c in connections}
        for connection, timestamp, data in reader.messages(connections=connections):
            yield BagMessage(
                connection.topic,
                connection.msgtype,
                int(timestamp),
                bytes(data),
                msgdefs[connection.id],
            )


def _definition(msgdef: Any) -> str:
    """The ``ros2msg`` text of a connection's stored definition ("" for none or IDL)."""
    data = getattr(msgdef, "data", "") or ""
    fmt = getattr(getattr(msgdef, "format", None), "name", "MSG")
    return data if fmt == "MSG" else ""


def _read_mcap_stream(
    files: list[Path], wanted: set[str] | None, report: ReadReport
) -> Iterator[BagMessage]:
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    for file in files:
        schemas: dict[int, tuple[str, str]] = {}
        channels: dict[int, tuple[str, str, str]] = {}
        try:
            with file.open("rb") as stream:
                for record in StreamReader(stream, skip_magic=False).records:
                    if isinstance(record, Schema):
                        text = record.data.decode() if record.encoding == "ros2msg" else ""
                        schemas[record.id] = (record.name, text)
                    elif isinstance(record, Channel):
                        name, text = schemas.get(record.schema_id, ("", ""))
                        channels[record.id] = (record.topic, name, text)
                    elif isinstance(record, Message) and record.channel_id in channels:
                        topic, msgtype, text = channels[record.channel_id]
                        if wanted is None or topic in wanted:
                            data = bytes(record.data)
                            yield BagMessage(topic, msgtype, record.log_time, data, text)
        except Exception as exc:  # the damage itself: report it and stop at it
            report.problems.append(f"{file}: stops early: {type(exc).__name__}: {exc}")
