"""TensorBoard scalars without TensorBoard: an event file written by hand, so that
``tensorboard --logdir runs`` shows every run's metrics, live, with no extra dependency.

The format is TensorFlow's: a sequence of records, each ``uint64 length``, ``uint32 masked
crc32c(length)``, the data, ``uint32 masked crc32c(data)``; each record an ``Event`` protocol
buffer (wall time, step, and a ``Summary`` of ``(tag, simple_value)`` pairs), the first one
carrying the file version. Only the few protobuf fields this needs are encoded.
"""

from __future__ import annotations

import math
import socket
import struct
import time
from pathlib import Path
from typing import Any, BinaryIO


def _crc32c_table() -> list[int]:
    table = []
    for i in range(256):
        crc = i
        for _ in range(8):
            crc = (crc >> 1) ^ 0x82F63B78 if crc & 1 else crc >> 1
        table.append(crc)
    return table


_TABLE = _crc32c_table()


def crc32c(data: bytes) -> int:
    """CRC-32C (Castagnoli), as TFRecord files use it."""
    crc = 0xFFFFFFFF
    for byte in data:
        crc = _TABLE[(crc ^ byte) & 0xFF] ^ (crc >> 8)
    return crc ^ 0xFFFFFFFF


def masked_crc(data: bytes) -> int:
    crc = crc32c(data)
    return (((crc >> 15) | (crc << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def _varint(value: int) -> bytes:
    out = bytearray()
    while True:
        low, value = value & 0x7F, value >> 7
        out.append(low | (0x80 if value else 0))
        if not value:
            return bytes(out)


def _field(number: int, payload: bytes) -> bytes:
    """A length-delimited field (wire type 2)."""
    return _varint(number << 3 | 2) + _varint(len(payload)) + payload


def event(wall_time: float, step: int, *, scalars: dict[str, float] | None = None, file_version: str | None = None) -> bytes:
    """One serialized ``Event``: its wall time, step, and either the file version or scalars."""
    out = b"\x09" + struct.pack("<d", wall_time) + b"\x10" + _varint(step)
    if file_version is not None:
        out += _field(3, file_version.encode())
    if scalars:
        values = b"".join(_field(1, _field(1, tag.encode()) + b"\x15" + struct.pack("<f", value)) for tag, value in scalars.items())
        out += _field(5, values)
    return out


def record(data: bytes) -> bytes:
    length = struct.pack("<Q", len(data))
    return length + struct.pack("<I", masked_crc(length)) + data + struct.pack("<I", masked_crc(data))


class EventWriter:
    """An event file in ``log_dir``; ``add_scalars(step, row)`` logs every finite number of a row."""

    def __init__(self, log_dir: Path):
        log_dir.mkdir(parents=True, exist_ok=True)
        now = time.time()
        self.path = log_dir / f"events.out.tfevents.{int(now)}.{socket.gethostname()}.calnet"
        self._file: BinaryIO | None = self.path.open("ab")
        self._write(event(now, 0, file_version="brain.Event:2"))

    def _write(self, data: bytes) -> None:
        assert self._file is not None
        self._file.write(record(data))
        self._file.flush()  # TensorBoard shows the run as it goes

    def add_scalars(self, step: int, row: dict[str, Any]) -> None:
        scalars = {
            k: float(v)
            for k, v in row.items()
            if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and k not in ("steps", "iteration")
        }
        if scalars and self._file is not None:
            self._write(event(time.time(), step, scalars=scalars))

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def read_scalars(path: Path) -> list[tuple[int, dict[str, float]]]:
    """The (step, scalars) of an event file, each record's checksums verified: for tests and
    for readers without TensorBoard."""
    data, at, out = path.read_bytes(), 0, []
    while at < len(data):
        (length,) = struct.unpack_from("<Q", data, at)
        if struct.unpack_from("<I", data, at + 8)[0] != masked_crc(data[at : at + 8]):
            raise ValueError(f"{path}: a record's length fails its checksum at byte {at}")
        body = data[at + 12 : at + 12 + length]
        if struct.unpack_from("<I", data, at + 12 + length)[0] != masked_crc(body):
            raise ValueError(f"{path}: a record fails its checksum at byte {at}")
        at += 16 + length
        step, scalars = _parse_event(body)
        if scalars:
            out.append((step, scalars))
    return out


def _read_varint(data: bytes, at: int) -> tuple[int, int]:
    value, shift = 0, 0
    while True:
        byte = data[at]
        value |= (byte & 0x7F) << shift
        at += 1
        if not byte & 0x80:
            return value, at
        shift += 7


def _fields(data: bytes) -> list[tuple[int, int, Any]]:
    """(number, wire type, value) of a message's fields: varints, 64- and 32-bit, and bytes."""
    at, out = 0, []
    while at < len(data):
        key, at = _read_varint(data, at)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, at = _read_varint(data, at)
        elif wire == 1:
            value, at = data[at : at + 8], at + 8
        elif wire == 5:
            value, at = data[at : at + 4], at + 4
        elif wire == 2:
            size, at = _read_varint(data, at)
            value, at = data[at : at + size], at + size
        else:
            raise ValueError(f"unexpected protobuf wire type {wire}")
        out.append((number, wire, value))
    return out


def _parse_event(data: bytes) -> tuple[int, dict[str, float]]:
    step, scalars = 0, {}
    for number, _, value in _fields(data):
        if number == 2:
            step = value
        elif number == 5:
            for _, _, raw in _fields(value):
                parts = {n: v for n, _, v in _fields(raw)}
                scalars[parts[1].decode()] = struct.unpack("<f", parts[2])[0]
    return step, scalars
