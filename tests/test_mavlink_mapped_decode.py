"""The mapped-message decode (``mavlink._decode_mapped``) returns what pymavlink's own
``MAVLink.decode`` returns, frame by frame, the decoder's records are unchanged, and the
assembler builds bit-identical streams of the bulk path's columns and of the records.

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

from nav_tune.log import Log, Origin
from nav_tune.parsers import mavlink, mavlink_columns, registry, tlog
from nav_tune.parsers.assemble import StreamAssembler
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


def _feed_all(
    cls: type[mavlink.MavlinkDecoder], reads: list[tuple[bytes, int]], columns: bool
) -> tuple[list[Decoded], mavlink.MavlinkDecoder]:
    """``reads`` (bytes, host time in ns) fed one by one through ``feed`` (records) or
    ``feed_columns`` (records and Columns): the decoder's output and the decoder."""
    dec = cls()
    out: list[Decoded] = []
    for data, t_ns in reads:
        out.extend(dec.feed_columns(data, t_ns) if columns else dec.feed(data, t_ns))
    out.extend(dec.finish_columns() if columns else dec.finish())
    return out, dec


def _link_state(dec: mavlink.MavlinkDecoder) -> tuple[Any, ...]:
    s = dec.state
    return s.owners, s.seen, s.dropped, s.stream_meta


def _record_key(r: Record) -> tuple[Any, ...]:
    return (type(r), [_value_key(v) for v in dataclasses.astuple(r)])


def _streams(items: list[Decoded], meta: dict[str, str]) -> Log:
    """The log the assembler builds of one port's decoder output (origin: its first fix)."""
    assembler = StreamAssembler()
    assembler.add("port", items, meta)
    log_ = Log(origin=assembler.first_fix())
    assembler.build(log_)
    return log_


def _origin_key(origin: Origin | None) -> Any:
    return None if origin is None else [_value_key(v) for v in dataclasses.astuple(origin)]


def _assert_same_streams(want: Log, got: Log) -> None:
    """Same origin (bit for bit), stream names, meta and columns: names, order, dtypes
    and every value's bits (NaN positions and payloads included)."""
    assert _origin_key(got.origin) == _origin_key(want.origin)
    assert [s.name for s in got] == [s.name for s in want]
    for a, b in zip(want, got, strict=True):
        assert b.meta == a.meta, a.name
        assert list(b.columns) == list(a.columns), a.name
        for name, column in a.columns.items():
            assert b.columns[name].dtype == column.dtype, (a.name, name)
            assert b.columns[name].tobytes() == column.tobytes(), (a.name, name)


def _assert_same_reads(reads: list[tuple[bytes, int]]) -> int:
    """The bulk decoder, fed ``reads`` through ``feed`` and through ``feed_columns``, gives
    the per-message path's records, statistics and link state, and the assembler builds
    the same streams of its records and of its columns. Returns the number of records."""
    want, ref = _feed_all(_Reference, reads, False)
    for columns in (False, True):
        got, dec = _feed_all(mavlink.MavlinkDecoder, reads, columns)
        assert [_record_key(r) for r in records_of(got)] == [_record_key(r) for r in want]
        assert dec.stats == ref.stats
        assert _link_state(dec) == _link_state(ref)
        if columns:
            _assert_same_streams(_streams(want, ref.stream_meta), _streams(got, dec.stream_meta))
    return len(want)


def _assert_same(data: bytes, cuts: list[int]) -> int:
    """:func:`_assert_same_reads` of ``data`` cut at ``cuts``."""
    points = sorted({c % (len(data) + 1) for c in cuts})
    pieces = zip([0, *points], [*points, len(data)], strict=True)
    return _assert_same_reads([(data[a:b], i * 1000) for i, (a, b) in enumerate(pieces)])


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
    binary log holds chance frames whose CRC happens to verify): the same frames, records,
    statistics and streams as the per-message path, in 4 KiB reads."""
    data = path.read_bytes()
    _assert_same(data, list(range(4096, len(data), 4096)))


def test_shared_data_is_there() -> None:
    assert len(_shared_files()) >= 20 or not SHARED_DATA.is_dir()


def _is_tlog(path: Path) -> bool:
    with path.open("rb") as f:
        return path.suffix == ".tlog" or tlog.sniff_tlog(f.read(1 << 12), path)


def _shared_tlogs() -> list[Any]:
    """The MAVLink tlogs in ../shared/data; when there is none, one skipped case saying so
    (so that the test's absence shows in the report rather than passing unseen)."""
    found = [p for p in _shared_files() if _is_tlog(p)]
    if found:
        return found
    where = "is absent" if not SHARED_DATA.is_dir() else "holds no MAVLink tlog"
    reason = f"{SHARED_DATA} {where}: no real tlog to compare streams on"
    return [pytest.param(None, marks=pytest.mark.skip(reason=reason), id="no-shared-tlog")]


def _tlog_reads(buf: bytes) -> list[tuple[bytes, int]]:
    """A tlog's frames, one per read at its tlog time (ns), as the tlog reader feeds them."""
    return [(buf[s : s + n], stamp_us * 1000) for stamp_us, s, n in tlog.walk(buf).records]


@pytest.mark.parametrize("path", _shared_tlogs(), ids=lambda p: getattr(p, "name", p))
def test_every_shared_tlog_gives_the_same_streams(path: Path) -> None:
    """A real tlog: records, statistics and every column of every stream as the
    per-message path's."""
    assert _assert_same_reads(_tlog_reads(path.read_bytes())) > 0


def test_a_generated_tlog_gives_the_same_streams() -> None:
    """What the shared-tlog test checks, on a tlog of every record kind the encoder writes
    (several frames per timestamp, so rows of one stream share host times and their order
    decides the stable sort), while ../shared/data holds no tlog."""
    rng = random.Random(3)
    frames = [
        registry.get("mavlink").encode(r)
        for r in registry.get("mavlink").example_records(rng, 3000)
    ]
    stamp_us = [1_700_000_000_000_000 + 2500 * (i // 3) for i in range(len(frames))]
    buf = b"".join(struct.pack(">Q", t) + f for t, f in zip(stamp_us, frames, strict=True))
    assert _assert_same_reads(_tlog_reads(buf)) == len(frames)
