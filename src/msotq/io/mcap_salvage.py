"""Read what a truncated ROS 2 MCAP file still holds, record by record, up to the damage.

A recording cut short has no summary, footer or `metadata.yaml`, so rosbags refuses it; this walks
the intact records in file order up to the first that does not fit, offering the part of
`AnyReader` that `msotq.io.rosbag` uses (`connections`, `messages`, `deserialize`, `close`).
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path
from typing import BinaryIO

_MAGIC = b"\x89MCAP0\r\n"
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x03, 0x04, 0x05, 0x06


@dataclass
class SalvagedConnection:
    id: int
    topic: str
    msgtype: str
    msgcount: int = 0


class _Truncated(Exception):
    pass


def _read(bio: BinaryIO, n: int) -> bytes:
    b = bio.read(n)
    if len(b) != n:
        raise _Truncated
    return b


def _string(rec: BinaryIO) -> str:
    (n,) = struct.unpack("<I", _read(rec, 4))
    return _read(rec, n).decode("utf-8", errors="replace")


class McapSalvage:
    """The intact prefix of a (truncated) ROS 2 MCAP file."""

    def __init__(self, path: str | Path) -> None:
        from rosbags.typesys import Stores, get_typestore

        self.path = Path(path)
        self.typestore = get_typestore(Stores.ROS2_HUMBLE)
        self.schemas: dict[int, tuple[str, str, str]] = {}
        self.channels: dict[int, SalvagedConnection] = {}
        self.n_messages = 0
        self.last_log_ns = 0
        self.stopped_at: int | None = None  # file offset of the first bad record
        with self.path.open("rb") as f:
            if f.read(8) != _MAGIC:
                raise ValueError(f"{self.path}: not an MCAP file (bad magic)")
            for cid, log_ns, _ in self._walk(f, keep_data=False):
                self.channels[cid].msgcount += 1
                self.n_messages += 1
                self.last_log_ns = max(self.last_log_ns, log_ns)
        self._register_schemas()

    @property
    def connections(self) -> list[SalvagedConnection]:
        return list(self.channels.values())

    def _walk(self, f: BinaryIO, keep_data: bool) -> Iterator[tuple[int, int, bytes]]:
        """(channel id, log time ns, CDR bytes) of every message before the damage."""
        while True:
            start = f.tell()
            head = f.read(9)
            if len(head) < 9:
                if head:
                    self.stopped_at = start
                return
            op, length = head[0], struct.unpack("<Q", head[1:])[0]
            body = f.read(length)
            if len(body) != length:
                self.stopped_at = start
                return
            try:
                if op == _OP_CHUNK:
                    yield from self._chunk(body, keep_data)
                else:
                    got = self._record(op, body, keep_data)
                    if got is not None:
                        yield got
            except (_Truncated, struct.error, ValueError, KeyError):
                self.stopped_at = start
                return

    def _record(self, op: int, body: bytes, keep_data: bool) -> tuple[int, int, bytes] | None:
        rec = BytesIO(body)
        if op == _OP_SCHEMA:
            (sid,) = struct.unpack("<H", _read(rec, 2))
            name, encoding = _string(rec), _string(rec)
            (n,) = struct.unpack("<I", _read(rec, 4))
            self.schemas[sid] = (name, encoding, _read(rec, n).decode("utf-8", errors="replace"))
        elif op == _OP_CHANNEL:
            cid, sid = struct.unpack("<HH", _read(rec, 4))
            topic = _string(rec)
            if cid not in self.channels:
                self.channels[cid] = SalvagedConnection(cid, topic, self.schemas[sid][0])
        elif op == _OP_MESSAGE:
            cid, _seq, log_ns, _pub = struct.unpack("<HIQQ", _read(rec, 22))
            if cid not in self.channels:
                raise KeyError(cid)
            return cid, log_ns, (body[22:] if keep_data else b"")
        return None

    def _chunk(self, body: bytes, keep_data: bool) -> Iterator[tuple[int, int, bytes]]:
        from rosbags.rosbag2.storage_mcap import decompress

        rec = BytesIO(body)
        _t0, _t1, size, crc = struct.unpack("<QQQI", _read(rec, 28))
        compression = _string(rec)
        (n,) = struct.unpack("<Q", _read(rec, 8))
        inner = BytesIO(decompress(_read(rec, n), compression, size, crc))
        while inner.tell() < size:
            head = _read(inner, 9)
            op, length = head[0], struct.unpack("<Q", head[1:])[0]
            got = self._record(op, _read(inner, length), keep_data)
            if got is not None:
                yield got

    def _register_schemas(self) -> None:
        from rosbags.typesys import get_types_from_msg

        for name, encoding, text in self.schemas.values():
            if name in self.typestore.types or encoding != "ros2msg":
                continue
            # A ros2msg schema is the type's definition then its dependencies, '=' lines between.
            parts = text.split("\n" + "=" * 80 + "\n")
            types = get_types_from_msg(parts[0], name)
            for part in parts[1:]:
                first, _, rest = part.partition("\n")
                if first.startswith("MSG: "):
                    dep = first[5:].strip()
                    dep = dep if "/msg/" in dep else dep.replace("/", "/msg/")
                    types.update(get_types_from_msg(rest, dep))
            self.typestore.register(types)

    def messages(self, connections: list[SalvagedConnection] = ()) -> Iterator[tuple[SalvagedConnection, int, bytes]]:
        wanted = {c.id for c in connections} if connections else set(self.channels)
        with self.path.open("rb") as f:
            f.read(8)
            for cid, log_ns, data in self._walk(f, keep_data=True):
                if cid in wanted:
                    yield self.channels[cid], log_ns, data

    def deserialize(self, raw: bytes, msgtype: str) -> object:
        return self.typestore.deserialize_cdr(raw, msgtype)

    def close(self) -> None:
        """Nothing stays open between passes."""
