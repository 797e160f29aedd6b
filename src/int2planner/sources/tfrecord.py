"""Reading TFRecord files without TensorFlow.

A TFRecord file is a sequence of records, each framed as::

    uint64 length (little endian)
    uint32 masked_crc32c(length bytes)
    byte   payload[length]
    uint32 masked_crc32c(payload)

with ``masked_crc32c(x) = ((crc >> 15) | (crc << 17)) + 0xA282EAD8`` (mod 2**32), crc32c being
the Castagnoli CRC. Both checksums are verified; a truncated file or a wrong checksum raises
:class:`~int2planner.errors.InputError` naming the file and the byte offset of the record.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterator
from pathlib import Path

from int2planner.errors import InputError

_MASK_DELTA = 0xA282EAD8
_HEADER = struct.Struct("<QI")
_FOOTER = struct.Struct("<I")
# A Waymo scenario is a few MB; anything claiming more than this is a corrupted length field.
MAX_RECORD_BYTES = 1 << 31


def _crc32c_function():
    try:
        from crc32c import crc32c

        return crc32c
    except ImportError:
        pass
    try:
        import google_crc32c

        return lambda data: google_crc32c.value(bytes(data))
    except ImportError:
        return _crc32c_table


_TABLE: list[int] = []


def _crc32c_table(data: bytes) -> int:
    """Pure-Python crc32c (reflected polynomial 0x82F63B78): the fallback when no package is there."""
    if not _TABLE:
        for i in range(256):
            c = i
            for _ in range(8):
                c = (c >> 1) ^ 0x82F63B78 if c & 1 else c >> 1
            _TABLE.append(c)
    crc = 0xFFFFFFFF
    for b in bytes(data):
        crc = _TABLE[(crc ^ b) & 0xFF] ^ (crc >> 8)
    return crc ^ 0xFFFFFFFF


crc32c = _crc32c_function()


def masked_crc32c(data: bytes) -> int:
    crc = crc32c(data) & 0xFFFFFFFF
    return (((crc >> 15) | (crc << 17)) + _MASK_DELTA) & 0xFFFFFFFF


def iter_records(path: Path | str) -> Iterator[bytes]:
    """Yield the payloads of the records of the TFRecord file at ``path``, checksums verified."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            yield from _read(f, path, os.fstat(f.fileno()).st_size)
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror or e})") from None


def _read(f, path: Path, size: int) -> Iterator[bytes]:
    """Records of an open file of ``size`` bytes; a length field is checked against what is left
    of the file before anything is read (a corrupted length must not allocate gigabytes)."""
    offset = 0
    index = 0
    while True:
        header = f.read(_HEADER.size)
        if not header:
            return
        if len(header) < _HEADER.size:
            raise InputError(f"{path}: truncated TFRecord header of record {index} at byte {offset}")
        length, length_crc = _HEADER.unpack(header)
        if masked_crc32c(header[:8]) != length_crc:
            raise InputError(f"{path}: corrupted TFRecord (length CRC mismatch) at byte {offset}")
        if length > MAX_RECORD_BYTES:
            raise InputError(f"{path}: implausible TFRecord length {length} at byte {offset}")
        left = size - offset - _HEADER.size
        if length + _FOOTER.size > left:
            raise InputError(
                f"{path}: truncated TFRecord: record {index} at byte {offset} needs {length} bytes, "
                f"{max(left - _FOOTER.size, 0)} remain"
            )
        payload = f.read(length)
        footer = f.read(_FOOTER.size)
        if len(payload) < length or len(footer) < _FOOTER.size:
            raise InputError(
                f"{path}: truncated TFRecord: record {index} at byte {offset} needs {length} bytes"
            )
        (data_crc,) = _FOOTER.unpack(footer)
        if masked_crc32c(payload) != data_crc:
            raise InputError(f"{path}: corrupted TFRecord (data CRC mismatch) in record {index}")
        yield payload
        offset += _HEADER.size + length + _FOOTER.size
        index += 1


def write_records(path: Path | str, payloads: list[bytes]) -> None:
    """Write ``payloads`` as a TFRecord file (used by tests to build small inputs)."""
    with open(path, "wb") as f:
        for p in payloads:
            head = struct.pack("<Q", len(p))
            f.write(head + struct.pack("<I", masked_crc32c(head)) + p + struct.pack("<I", masked_crc32c(p)))
