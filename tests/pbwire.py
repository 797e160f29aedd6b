"""Protobuf wire-format writers for building test records (varints and tagged fields)."""

from __future__ import annotations

import struct


def _varint(v: int) -> bytes:
    v &= (1 << 64) - 1
    out = bytearray()
    while True:
        b = v & 0x7F
        v >>= 7
        out.append(b | (0x80 if v else 0))
        if not v:
            return bytes(out)


def f_varint(n: int, v: int) -> bytes:
    return _varint(n << 3) + _varint(v)


def f_bytes(n: int, b: bytes) -> bytes:
    return _varint(n << 3 | 2) + _varint(len(b)) + b


def f_double(n: int, v: float) -> bytes:
    return _varint(n << 3 | 1) + struct.pack("<d", v)


def f_float(n: int, v: float) -> bytes:
    return _varint(n << 3 | 5) + struct.pack("<f", v)
