"""TFRecord framing without TensorFlow: read and write records, each checked with its masked CRC-32C.

A record on disk is ``uint64 length`` (little endian), ``uint32 masked_crc32c(length bytes)``, ``length`` data
bytes, ``uint32 masked_crc32c(data)``; the mask is ``((crc >> 15) | (crc << 17)) + 0xa282ead8 mod 2^32``
(TensorFlow's ``tensorflow/core/lib/hash/crc32c.h``). CRC-32C itself is ``google-crc32c`` (C implementation).

Errors name the file, the record index and the byte offset. A record whose length header is corrupt or cut
off loses the framing of everything after it: ``record_offsets`` lists it (so a cache build fails on it,
counts and reports it) and stops there, saying how many bytes could not be framed.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import google_crc32c

from rl_prior.data.scenario import DataFormatError

_HEADER = struct.Struct("<QI")  # length, masked CRC of the length bytes
_FOOTER = struct.Struct("<I")  # masked CRC of the data
_MASK_DELTA = 0xA282EAD8
# no real record is this large (a WOMD scenario is about 1 MB): a bigger length is a file that is not a TFRecord
MAX_RECORD_BYTES = 1 << 31


def crc32c(data: bytes) -> int:
    """The CRC-32C (Castagnoli) checksum of ``data``."""
    return google_crc32c.value(data)


def masked_crc32c(data: bytes) -> int:
    """TFRecord's masked CRC-32C of ``data``: rotated right by 15 bits plus a constant, mod 2^32."""
    crc = crc32c(data)
    return (((crc >> 15) | (crc << 17)) + _MASK_DELTA) & 0xFFFFFFFF


def write_tfrecord(path: str | Path, records: Iterable[bytes]) -> Path:
    """Write ``records`` as a TFRecord file (for tests and for subsets of a download); returns the path."""
    path = Path(path)
    with path.open("wb") as f:
        for data in records:
            length = struct.pack("<Q", len(data))
            f.write(length + struct.pack("<I", masked_crc32c(length)))
            f.write(data + _FOOTER.pack(masked_crc32c(data)))
    return path


@dataclass(frozen=True)
class RecordIndex:
    """The byte offsets of a file's records (found from the length headers alone, no data read) and, when the
    framing breaks at record ``len(offsets) - 1``, the error saying why (``None`` when the whole file frames).

    Attributes:
        offsets: start offset of each record's header; the last is the broken one when ``error`` is set.
        error: the framing error of the last listed record, or None.
    """

    offsets: list[int]
    error: str | None


def _index(path: Path) -> RecordIndex:
    try:
        return _walk_headers(path)
    except OSError as err:  # unreadable: one failing slot, so a listing goes on and a cache build counts it
        return RecordIndex([0], f"{path}: record 0 (byte 0): cannot read the file ({err})")


def _walk_headers(path: Path) -> RecordIndex:
    size = path.stat().st_size
    offsets: list[int] = []
    pos = 0
    with path.open("rb") as f:
        while pos < size:
            k = len(offsets)
            offsets.append(pos)
            where = f"{path}: record {k} (byte {pos})"
            header = f.read(_HEADER.size)
            if len(header) < _HEADER.size:
                return RecordIndex(offsets, f"{where}: truncated length header ({len(header)} of 12 bytes)")
            length, length_crc = _HEADER.unpack(header)
            if masked_crc32c(header[:8]) != length_crc:
                what = "not a TFRecord file" if k == 0 else "corrupt length header"
                return RecordIndex(offsets, f"{where}: {what} (length CRC mismatch); {size - pos} bytes unframed")
            if length > MAX_RECORD_BYTES:
                return RecordIndex(offsets, f"{where}: record length {length} is implausible")
            end = pos + _HEADER.size + length + _FOOTER.size
            if end > size:
                return RecordIndex(offsets, f"{where}: truncated: {length} data bytes announced, file ends first")
            pos = end
            f.seek(pos)
    if not offsets:
        return RecordIndex([0], f"{path}: record 0 (byte 0): empty file, not a TFRecord")
    return RecordIndex(offsets, None)


@lru_cache(maxsize=4096)
def _cached_index(path: str, size: int, mtime_ns: int) -> RecordIndex:
    return _index(Path(path))


def record_index(path: str | Path) -> RecordIndex:
    """The ``RecordIndex`` of ``path``, kept per process while the file's size and mtime stay the same (a cache
    worker reads many records of one shard)."""
    path = Path(path)
    try:
        st = path.stat()
    except OSError as err:
        raise DataFormatError(f"{path}: cannot read TFRecord file ({err})") from err
    return _cached_index(os.fspath(path), st.st_size, st.st_mtime_ns)


def num_records(path: str | Path) -> int:
    """How many record slots ``path`` lists: its records, counting a broken last one (which fails to read)."""
    return len(record_index(path).offsets)


def read_record(path: str | Path, k: int) -> bytes:
    """Record ``k`` of ``path``, its length and data CRCs checked.

    Raises:
        DataFormatError: naming the file, the record and the byte offset (CRC mismatch, truncation, not a
            TFRecord, no such record).
    """
    path = Path(path)
    index = record_index(path)
    if not 0 <= k < len(index.offsets):
        raise DataFormatError(f"{path}: no record {k} (the file frames {len(index.offsets)} record(s))")
    if index.error is not None and k == len(index.offsets) - 1:
        raise DataFormatError(index.error)
    pos = index.offsets[k]
    with path.open("rb") as f:
        f.seek(pos)
        header = f.read(_HEADER.size)
        length, _ = _HEADER.unpack(header)
        body = f.read(length + _FOOTER.size)
    return _checked(path, k, pos, header, body)


def _checked(path: Path, k: int, pos: int, header: bytes, body: bytes) -> bytes:
    where = f"{path}: record {k} (byte {pos})"
    length, length_crc = _HEADER.unpack(header)
    if masked_crc32c(header[:8]) != length_crc:
        raise DataFormatError(f"{where}: length CRC mismatch (the file changed while read?)")
    if len(body) != length + _FOOTER.size:
        raise DataFormatError(f"{where}: truncated: {length} data bytes announced, {len(body) - 4} present")
    data = body[:length]
    (data_crc,) = _FOOTER.unpack(body[length:])
    if masked_crc32c(data) != data_crc:
        raise DataFormatError(f"{where}: data CRC mismatch ({length} bytes): the record is corrupt")
    return data


def iter_records(path: str | Path) -> Iterator[bytes]:
    """Every record of ``path`` in order, CRC-checked, in one sequential read; raises at the first bad one."""
    path = Path(path)
    with path.open("rb") as f:
        k = pos = 0
        while header := f.read(_HEADER.size):
            if len(header) < _HEADER.size:
                raise DataFormatError(f"{path}: record {k} (byte {pos}): truncated length header")
            length, length_crc = _HEADER.unpack(header)
            if masked_crc32c(header[:8]) != length_crc:
                what = "not a TFRecord file" if k == 0 else "corrupt length header"
                raise DataFormatError(f"{path}: record {k} (byte {pos}): {what} (length CRC mismatch)")
            if length > MAX_RECORD_BYTES:
                raise DataFormatError(f"{path}: record {k} (byte {pos}): record length {length} is implausible")
            yield _checked(path, k, pos, header, f.read(length + _FOOTER.size))
            k, pos = k + 1, pos + _HEADER.size + length + _FOOTER.size
