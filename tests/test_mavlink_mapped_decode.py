"""The mapped-message decode (``mavlink._decode_mapped``) returns what pymavlink's own
``MAVLink.decode`` returns, frame by frame, and the decoder's records are unchanged.

The reference is pymavlink itself, on random payloads of every mapped message: any
length from empty to longer than the message (MAVLink 2 truncation, v1 frames, extra
bytes), any bit pattern (NaN, infinities, extremes), signed and unsigned MAVLink 2
frames, several systems and sequence numbers.
"""

from __future__ import annotations

import dataclasses
import random
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as dialect

from nav_tune.parsers import mavlink, mavlink_columns, registry
from nav_tune.parsers.base import FramedDecoder
from nav_tune.parsers.records import Decoded, Record, records_of

from .conftest import SHARED_DATA

MAPPED_IDS = sorted(mavlink._LAYOUTS)
PYMAVLINK = dialect.MAVLink(None)


def _crc(body: bytes, crc_extra: int) -> bytes:
    crc = dialect.x25crc(body)
    crc.accumulate(bytes([crc_extra]))
    return struct.pack("<H", crc.crc)


def _frame(msgid: int, payload: bytes, kind: str = "v2", seq: int = 0, system: int = 1) -> bytes:
    """A frame with pymavlink's CRC; ``kind``: ``v1``, ``v2`` or ``signed`` (MAVLink 2)."""
    extra = dialect.mavlink_map[msgid].crc_extra
    if kind == "v1":
        header = struct.pack("<BBBBBB", 0xFE, len(payload), seq, system, 1, msgid)
        return header + payload + _crc(header[1:] + payload, extra)
    signed = kind == "signed"
    flags = dialect.MAVLINK_IFLAG_SIGNED if signed else 0
    header = struct.pack(
        "<BBBBBBBHB", 0xFD, len(payload), flags, 0, seq, system, 1, msgid & 0xFFFF, msgid >> 16
    )
    signature = bytes(range(13)) if signed else b""
    return header + payload + _crc(header[1:] + payload, extra) + signature


def _value_key(v: Any) -> Any:
    """Field values compared bit for bit (NaN equals NaN of the same bits)."""
    if isinstance(v, float):
        return ("f", struct.pack("<d", v))
    if isinstance(v, list):
        return [_value_key(x) for x in v]
    return v


def _message_key(m: Any) -> tuple[Any, ...]:
    return (
        type(m),
        m.get_type(),
        [(name, _value_key(getattr(m, name))) for name in m.get_fieldnames()],
        vars(m._header),
        bytes(m._msgbuf),
        bytes(m._payload),
        m._crc,
        m._signed,
        m.get_srcSystem(),
        m.get_srcComponent(),
        m.get_seq(),
    )


def test_every_mapped_message_has_a_layout() -> None:
    names = {dialect.mavlink_map[i].msgname for i in MAPPED_IDS}
    assert names == set(mavlink.MAPPED_MESSAGES)
    assert set(mavlink_columns.MESSAGES) == set(MAPPED_IDS)
    assert set(mavlink_columns.MAPPERS) == names


@settings(max_examples=300, deadline=None)
@given(index=st.integers(0, len(MAPPED_IDS) - 1), data=st.data())
def test_generated_dtype_reads_what_pymavlinks_unpacker_reads(index: int, data: Any) -> None:
    """The dtype generated from a message class reads every wire field as its ``unpacker``
    does, bit for bit (NaN payloads, extremes), array fields element by element."""
    cls = dialect.mavlink_map[MAPPED_IDS[index]]
    payload = data.draw(st.binary(min_size=cls.unpacker.size, max_size=cls.unpacker.size))
    row = np.frombuffer(payload, dtype=mavlink_columns.MESSAGES[cls.id].dtype)[0]
    flat: list[Any] = []
    for name in cls.ordered_fieldnames:
        v = row[name]
        flat.extend(v.tolist() if isinstance(v, np.ndarray) else [v.item()])
    want = cls.unpacker.unpack(payload)
    assert [_value_key(float(x) if isinstance(x, float) else x) for x in flat] == [
        _value_key(x) for x in want
    ]


@settings(max_examples=600, deadline=None)
@given(
    index=st.integers(0, len(MAPPED_IDS) - 1),
    payload=st.binary(max_size=80),
    kind=st.sampled_from(["v1", "v2", "signed"]),
    seq=st.integers(0, 255),
    system=st.integers(0, 255),
)
def test_random_frames_decode_as_pymavlink_decodes_them(
    index: int, payload: bytes, kind: str, seq: int, system: int
) -> None:
    msgid = MAPPED_IDS[index]
    if kind == "v1" and msgid > 255:  # a v1 frame has an 8-bit message id
        kind = "v2"
    frame = _frame(msgid, payload, kind, seq, system)
    want = PYMAVLINK.decode(bytearray(frame))
    got = mavlink._decode_mapped(frame)
    assert got is not None
    assert _message_key(got) == _message_key(want)
    assert _message_key(mavlink.decode_frame(frame)) == _message_key(want)


@pytest.mark.parametrize("msgid", MAPPED_IDS)
def test_full_and_truncated_payloads_of_each_message(msgid: int) -> None:
    rng = random.Random(msgid)
    size = dialect.mavlink_map[msgid].unpacker.size
    for n in (0, 1, size // 2, size - 1, size, size + 5):
        payload = bytes(rng.getrandbits(8) for _ in range(n))
        frame = _frame(msgid, payload, "v2", 7, 3)
        assert _message_key(mavlink._decode_mapped(frame)) == _message_key(
            PYMAVLINK.decode(bytearray(frame))
        )


def test_unmapped_frames_go_to_pymavlink() -> None:
    frame = _frame(0, bytes(9))  # HEARTBEAT
    assert mavlink._decode_mapped(frame) is None
    assert mavlink.decode_frame(frame).get_type() == "HEARTBEAT"


class _Reference(mavlink.MavlinkDecoder):
    """Today's path before the bulk decode: every frame through pymavlink's message and
    ``records_from_message``, one by one."""

    _decode_frames = FramedDecoder._decode_frames  # type: ignore[assignment]


def _decode_all(
    cls: type[mavlink.MavlinkDecoder], data: bytes, cuts: list[int], columns: bool = False
) -> tuple[list[Record], Any, Any]:
    dec = cls()
    out: list[Decoded] = []
    points = sorted({c % (len(data) + 1) for c in cuts})
    for i, (a, b) in enumerate(zip([0, *points], [*points, len(data)], strict=True)):
        if columns:
            out.extend(dec.feed_columns(data[a:b], i * 1000))
        else:
            out.extend(dec.feed(data[a:b], i * 1000))
    out.extend(dec.finish_columns() if columns else dec.finish())
    state = dec.state
    return records_of(out), dec.stats, (state.owners, state.seen, state.dropped, state.stream_meta)


def _record_key(r: Record) -> tuple[Any, ...]:
    return (type(r), [_value_key(v) for v in dataclasses.astuple(r)])


def _assert_same(data: bytes, cuts: list[int]) -> int:
    want = _decode_all(_Reference, data, cuts)
    for columns in (False, True):
        got = _decode_all(mavlink.MavlinkDecoder, data, cuts, columns)
        assert [_record_key(r) for r in got[0]] == [_record_key(r) for r in want[0]]
        assert got[1] == want[1]
        assert got[2] == want[2]
    return len(want[0])


def _random_frame(rng: random.Random, systems: list[int]) -> bytes:
    msgid = rng.choice([*MAPPED_IDS, 0, 1, 74])  # mapped, HEARTBEAT, SYS_STATUS, VFR_HUD
    n = rng.randint(0, dialect.mavlink_map[msgid].unpacker.size + 3)
    payload = bytes(rng.getrandbits(8) for _ in range(n))
    kind = rng.choice(["v1", "v2", "v2", "signed"])
    return _frame(msgid, payload, kind, rng.randrange(256), rng.choice(systems))


@settings(max_examples=150, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(0, 120),
    systems=st.lists(st.integers(0, 255), min_size=1, max_size=3),
    garbage=st.lists(st.binary(max_size=30), max_size=6),
    flips=st.lists(st.integers(0, 1 << 20), max_size=4),
    cuts=st.lists(st.integers(0, 1 << 20), max_size=40),
)
def test_bulk_decode_equals_the_per_message_path(
    *,
    seed: int,
    n: int,
    systems: list[int],
    garbage: list[bytes],
    flips: list[int],
    cuts: list[int],
) -> None:
    """Random frames of every mapped message (and a few others), several sources, garbage
    and flipped bits (CRC errors), any read boundaries: records, statistics and the link
    state equal the per-message path's."""
    rng = random.Random(seed)
    spec = registry.get("mavlink")
    pieces = [_random_frame(rng, systems) for _ in range(n)]
    pieces += [spec.encode(r) for r in spec.example_records(rng, n // 4)]
    rng.shuffle(pieces)
    for g in garbage:
        pieces.insert(rng.randrange(len(pieces) + 1), g)
    data = bytearray(b"".join(pieces))
    for f in flips:
        if data:
            data[f % len(data)] ^= 1 << (f % 8)
    _assert_same(bytes(data), cuts)


def test_bulk_decode_of_a_long_mixed_stream() -> None:
    """Thousands of frames from two systems whose streams contend, in 97-byte reads and in
    one read (the ownership rule row by row within a batch)."""
    rng = random.Random(9)
    spec = registry.get("mavlink")
    frames = [spec.encode(r) for r in spec.example_records(rng, 300)]
    frames += [_random_frame(rng, [1, 2]) for _ in range(3000)]
    rng.shuffle(frames)
    data = b"".join(frames)
    assert _assert_same(data, list(range(97, len(data), 97))) > 900
    assert _assert_same(data, []) > 900


def _shared_files() -> list[Path]:
    if not SHARED_DATA.is_dir():
        return []
    return sorted(p for p in SHARED_DATA.rglob("*") if p.is_file() and p.suffix != ".txt")


@pytest.mark.parametrize("path", _shared_files(), ids=lambda p: p.name)
def test_every_shared_capture_decodes_as_before(path: Path) -> None:
    """Every file in ../shared/data fed as a MAVLink port (none is a MAVLink capture; a
    binary log holds chance frames whose CRC happens to verify): the same frames, records
    and statistics as the per-message path, in 4 KiB reads."""
    data = path.read_bytes()
    _assert_same(data, list(range(4096, len(data), 4096)))


def test_shared_data_is_there() -> None:
    assert len(_shared_files()) >= 20 or not SHARED_DATA.is_dir()
