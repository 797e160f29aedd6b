"""A minimal decoder of the protocol-buffers wire format, keyed by field numbers.

It reads any serialized message into ``{field_number: [raw values]}`` without the ``.proto``
schema or the protobuf runtime; the caller knows which field is which (see
:mod:`int2planner.sources.waymo`). Raw values are ``int`` for varints, ``bytes`` for
length-delimited fields (strings, sub-messages, packed repeated scalars) and for fixed 32/64-bit
fields (decode them with :func:`as_double`, :func:`as_float`). Malformed input raises
:class:`WireError`.
"""

from __future__ import annotations

import struct

import numpy as np

VARINT, FIXED64, LENGTH, START_GROUP, END_GROUP, FIXED32 = 0, 1, 2, 3, 4, 5


class WireError(ValueError):
    """The bytes are not a valid protobuf message."""


def _varint(buf: bytes, pos: int, end: int) -> tuple[int, int]:
    result = 0
    shift = 0
    while True:
        if pos >= end:
            raise WireError("truncated varint")
        b = buf[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, pos
        shift += 7
        if shift > 63:
            raise WireError("varint longer than 10 bytes")


def parse(buf: bytes) -> dict[int, list[int | bytes]]:
    """Split one message into its fields: ``{field_number: [raw value, ...]}`` in wire order."""
    out: dict[int, list[int | bytes]] = {}
    pos, end = 0, len(buf)
    while pos < end:
        key, pos = _varint(buf, pos, end)
        field, wire = key >> 3, key & 7
        if field == 0:
            raise WireError("field number 0")
        if wire == VARINT:
            value, pos = _varint(buf, pos, end)
        elif wire == LENGTH:
            n, pos = _varint(buf, pos, end)
            if pos + n > end:
                raise WireError(f"field {field}: length {n} runs past the end of the message")
            value = buf[pos : pos + n]
            pos += n
        elif wire == FIXED64:
            if pos + 8 > end:
                raise WireError(f"field {field}: truncated fixed64")
            value = buf[pos : pos + 8]
            pos += 8
        elif wire == FIXED32:
            if pos + 4 > end:
                raise WireError(f"field {field}: truncated fixed32")
            value = buf[pos : pos + 4]
            pos += 4
        else:
            raise WireError(f"field {field}: unsupported wire type {wire}")
        out.setdefault(field, []).append(value)
    return out


def as_double(raw: int | bytes) -> float:
    if not isinstance(raw, bytes | bytearray) or len(raw) != 8:
        raise WireError("expected a fixed64 (double) value")
    return struct.unpack("<d", raw)[0]


def as_float(raw: int | bytes) -> float:
    if not isinstance(raw, bytes | bytearray) or len(raw) != 4:
        raise WireError("expected a fixed32 (float) value")
    return struct.unpack("<f", raw)[0]


def as_int64(raw: int | bytes) -> int:
    """A varint read as a signed two's-complement int64 (proto ``int32``/``int64``/enums)."""
    if not isinstance(raw, int):
        raise WireError("expected a varint value")
    return raw - (1 << 64) if raw >= 1 << 63 else raw


def as_bytes(raw: int | bytes) -> bytes:
    if not isinstance(raw, bytes | bytearray):
        raise WireError("expected a length-delimited value")
    return bytes(raw)


def as_str(raw: int | bytes) -> str:
    try:
        return as_bytes(raw).decode("utf-8")
    except UnicodeDecodeError as e:
        raise WireError(f"invalid utf-8 string ({e})") from None


def first(fields: dict[int, list[int | bytes]], number: int, default: int | bytes | None = None):
    """The last value of a singular field (protobuf: the last one wins), or ``default``."""
    values = fields.get(number)
    return values[-1] if values else default


def repeated_int64(fields: dict[int, list[int | bytes]], number: int) -> list[int]:
    """A repeated integer field, packed or not."""
    out: list[int] = []
    for raw in fields.get(number, []):
        if isinstance(raw, int):
            out.append(as_int64(raw))
        else:
            pos, end = 0, len(raw)
            while pos < end:
                v, pos = _varint(raw, pos, end)
                out.append(as_int64(v))
    return out


def repeated_double(fields: dict[int, list[int | bytes]], number: int) -> np.ndarray:
    """A repeated double field, packed (one length-delimited blob) or not."""
    parts = []
    for raw in fields.get(number, []):
        if isinstance(raw, int) or len(raw) % 8:
            raise WireError(f"field {number}: expected doubles")
        parts.append(np.frombuffer(raw, dtype="<f8"))
    return np.concatenate(parts).astype(np.float64) if parts else np.zeros(0)
