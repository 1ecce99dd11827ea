"""TFRecord framing: the CRC-32C check value, round trips, and the errors a corrupt, truncated or foreign file
gives (naming the file and the record)."""

from __future__ import annotations

import struct

import pytest

from rl_prior.data.scenario import DataFormatError
from rl_prior.data.womd.tfrecord import (
    crc32c,
    iter_records,
    masked_crc32c,
    num_records,
    read_record,
    record_index,
    write_tfrecord,
)

RECORDS = [b"first record", b"", bytes(range(256)) * 40]


def test_crc32c_check_value():
    assert crc32c(b"123456789") == 0xE3069283  # the standard CRC-32C check value (RFC 3720)
    crc = crc32c(b"123456789")
    assert masked_crc32c(b"123456789") == (((crc >> 15) | (crc << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def test_round_trip(tmp_path):
    path = write_tfrecord(tmp_path / "x.tfrecord", RECORDS)
    assert path.stat().st_size == sum(16 + len(r) for r in RECORDS)
    assert num_records(path) == 3
    assert [read_record(path, k) for k in range(3)] == RECORDS
    assert list(iter_records(path)) == RECORDS
    with pytest.raises(DataFormatError, match=r"x\.tfrecord: no record 3"):
        read_record(path, 3)


def test_a_flipped_data_byte_is_a_crc_error_naming_file_and_record(tmp_path):
    path = write_tfrecord(tmp_path / "x.tfrecord", RECORDS)
    raw = bytearray(path.read_bytes())
    offset = 16 + len(RECORDS[0]) + 16 + 12 + 100  # inside record 2's data
    raw[offset] ^= 0x01
    path.write_bytes(bytes(raw))
    assert read_record(path, 0) == RECORDS[0]  # the others still read
    with pytest.raises(DataFormatError, match=r"x\.tfrecord: record 2 \(byte \d+\): data CRC mismatch"):
        read_record(path, 2)
    with pytest.raises(DataFormatError, match="record 2 .*data CRC mismatch"):
        list(iter_records(path))


def test_a_flipped_length_byte_breaks_the_framing_from_that_record(tmp_path):
    path = write_tfrecord(tmp_path / "x.tfrecord", RECORDS)
    raw = bytearray(path.read_bytes())
    raw[16 + len(RECORDS[0])] ^= 0x04  # record 1's length
    path.write_bytes(bytes(raw))
    index = record_index(path)
    assert len(index.offsets) == 2 and "record 1" in index.error and "length CRC mismatch" in index.error
    assert read_record(path, 0) == RECORDS[0]
    with pytest.raises(DataFormatError, match=r"record 1 \(byte 28\): corrupt length header"):
        read_record(path, 1)


def test_a_truncated_file_names_the_cut_record(tmp_path):
    path = write_tfrecord(tmp_path / "x.tfrecord", RECORDS)
    path.write_bytes(path.read_bytes()[:-10])
    assert num_records(path) == 3
    with pytest.raises(DataFormatError, match=r"x\.tfrecord: record 2 .*truncated"):
        read_record(path, 2)
    path.write_bytes(path.read_bytes()[: 16 + len(RECORDS[0]) + 5])  # cut inside record 1's header
    with pytest.raises(DataFormatError, match="record 1 .*truncated length header"):
        read_record(path, 1)


def test_a_file_that_is_not_a_tfrecord(tmp_path):
    path = tmp_path / "notes.tfrecord"
    path.write_bytes(b"this is a text file, not a TFRecord\n" * 3)
    with pytest.raises(DataFormatError, match=r"notes\.tfrecord: record 0 \(byte 0\): not a TFRecord file"):
        read_record(path, 0)
    empty = tmp_path / "empty.tfrecord"
    empty.write_bytes(b"")
    with pytest.raises(DataFormatError, match="empty file"):
        read_record(empty, 0)
    # a header whose CRC matches but announces an absurd length
    huge = struct.pack("<Q", 1 << 40)
    bogus = tmp_path / "bogus.tfrecord"
    bogus.write_bytes(huge + struct.pack("<I", masked_crc32c(huge)) + b"x" * 20)
    with pytest.raises(DataFormatError, match="record 0 .*implausible"):
        read_record(bogus, 0)
