"""Reading and writing rosbag2 bags (MCAP or sqlite3) through rosbags, with clear errors."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from ici_geometry.errors import InvalidInput
from ici_msgs_shim.backends import jazzy_typestore
from ici_msgs_shim.qos import QosSpec, to_rosbags


class BagError(Exception):
    """A bag is missing, corrupt, half-written or not what was asked for."""


@dataclass(frozen=True)
class TopicSummary:
    name: str
    msgtype: str
    count: int
    offered_qos: list[Any]


@dataclass(frozen=True)
class BagInfo:
    path: Path
    storage: str
    start_ns: int
    end_ns: int
    message_count: int
    topics: tuple[TopicSummary, ...]
    custom_data: dict[str, str]

    @property
    def duration_s(self) -> float:
        return max(self.end_ns - self.start_ns, 0) / 1e9


def _diagnose_unreadable(path: Path, exc: Exception) -> BagError:
    if not path.exists():
        return BagError(f'{path}: no such bag')
    if path.is_dir() and not (path / 'metadata.yaml').exists():
        stored = sorted(p.name for p in path.iterdir() if p.suffix in {'.mcap', '.db3'})
        if stored:
            return BagError(
                f'{path}: has {", ".join(stored)} but no metadata.yaml; the recording was '
                'probably not closed (half-written bag); reindex it or record again',
            )
        return BagError(f'{path}: not a rosbag2 directory (no metadata.yaml)')
    return BagError(f'{path}: cannot read bag: {exc}')


@contextmanager
def open_bag(path: str | Path) -> Iterator[Any]:
    """A rosbags ``Reader``; every failure to open becomes a :class:`BagError`."""
    from rosbags.rosbag2 import Reader

    path = Path(path)
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:  # noqa: BLE001 - rosbags raises many types for broken files
        raise _diagnose_unreadable(path, exc) from None
    try:
        yield reader
    finally:
        try:
            reader.close()
        except Exception:  # noqa: BLE001, S110 - closing a broken file must not mask the real error
            pass


def bag_info(path: str | Path) -> BagInfo:
    with open_bag(path) as reader:
        topics = tuple(
            TopicSummary(
                name=c.topic,
                msgtype=c.msgtype,
                count=c.msgcount,
                offered_qos=list(getattr(c.ext, 'offered_qos_profiles', [])),
            )
            for c in reader.connections
        )
        storage, custom_data = _storage_and_custom_data(Path(path))
        return BagInfo(
            path=Path(path),
            storage=storage,
            start_ns=reader.start_time if reader.message_count else 0,
            end_ns=reader.end_time if reader.message_count else 0,
            message_count=reader.message_count,
            topics=topics,
            custom_data=custom_data,
        )


def _storage_and_custom_data(path: Path) -> tuple[str, dict[str, str]]:
    """Storage plugin and custom data from metadata.yaml (a lone .mcap/.db3 file has none)."""
    if not path.is_dir():
        return {'.mcap': 'mcap', '.db3': 'sqlite3'}.get(path.suffix, '?'), {}
    try:
        info = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
        return str(info.get('storage_identifier', '?')), dict(info.get('custom_data') or {})
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError):
        return '?', {}


def iter_raw(
    path: str | Path,
    topics: Sequence[str] | None = None,
) -> Iterator[tuple[Any, int, bytes]]:
    """(connection, bag timestamp ns, CDR bytes) in time order; a corrupt record raises BagError."""
    with open_bag(path) as reader:
        connections = [c for c in reader.connections if topics is None or c.topic in topics]
        if topics is not None:
            missing = sorted(set(topics) - {c.topic for c in connections})
            if missing:
                raise BagError(f'{path}: no topic {", ".join(missing)} in the bag')
            if not connections:  # rosbags reads every topic when given none
                return
        count = 0
        messages = reader.messages(connections=connections)
        while True:
            try:
                connection, timestamp, rawdata = next(messages)
            except StopIteration:
                return
            except Exception as exc:  # noqa: BLE001 - corrupt chunk, truncated file, ...
                raise BagError(f'{path}: corrupt after {count} messages: {exc}') from None
            count += 1
            yield connection, timestamp, bytes(rawdata)


def read_messages(
    path: str | Path,
    topics: Sequence[str] | None = None,
) -> Iterator[tuple[str, int, Any]]:
    """(topic, bag timestamp ns, rosbags message) in time order."""
    typestore = jazzy_typestore()
    for connection, timestamp, rawdata in iter_raw(path, topics):
        try:
            msg = typestore.deserialize_cdr(rawdata, connection.msgtype)
        except Exception as exc:  # noqa: BLE001 - malformed CDR
            raise BagError(f'{path}: cannot decode a {connection.msgtype} on {connection.topic}: {exc}') from None
        yield connection.topic, timestamp, msg


class BagWriter:
    """Write typestore messages to a new rosbag2 bag (version 9, as ROS 2 Jazzy writes)."""

    def __init__(self, path: str | Path, storage: str = 'mcap') -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugins = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
        if storage not in plugins:
            raise InvalidInput(f'storage must be one of {sorted(plugins)}, got {storage!r}')
        self.typestore = jazzy_typestore()
        self._writer = Writer(Path(path), version=9, storage_plugin=plugins[storage])
        self._connections: dict[str, Any] = {}

    def __enter__(self) -> BagWriter:
        self._writer.open()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._writer.close()

    def set_custom_data(self, key: str, value: str) -> None:
        self._writer.set_custom_data(key, value)

    def add_topic(self, topic: str, msgtype: str, qos: QosSpec) -> None:
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, typestore=self.typestore, offered_qos_profiles=[to_rosbags(qos)],
        )

    def write(self, topic: str, timestamp_ns: int, msg: Any) -> None:
        connection = self._connections[topic]
        self._writer.write(connection, timestamp_ns, self.typestore.serialize_cdr(msg, connection.msgtype))
