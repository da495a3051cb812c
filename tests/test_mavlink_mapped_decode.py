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
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as dialect

from nav_tune.parsers import mavlink, registry
from nav_tune.parsers.records import Record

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


def _decode_all(data: bytes, chunk: int) -> tuple[list[Record], Any]:
    dec = registry.get("mavlink").decoder()
    out: list[Record] = []
    for i in range(0, len(data), chunk):
        out.extend(dec.feed(data[i : i + chunk], i))
    out.extend(dec.finish())
    return out, dec.stats


def _record_key(r: Record) -> tuple[Any, ...]:
    return (type(r), [_value_key(v) for v in dataclasses.astuple(r)])


def test_decoder_records_are_those_of_pymavlinks_decode(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = random.Random(9)
    spec = registry.get("mavlink")
    frames = [spec.encode(r) for r in spec.example_records(rng, 300)]
    for _ in range(300):  # random payloads of every mapped message, several sources
        msgid = rng.choice(MAPPED_IDS)
        n = rng.randint(0, dialect.mavlink_map[msgid].unpacker.size)
        payload = bytes(rng.getrandbits(8) for _ in range(n))
        frames.append(_frame(msgid, payload, "v2", rng.randrange(256), rng.choice([1, 2])))
    rng.shuffle(frames)
    data = b"".join(frames)
    ours = _decode_all(data, 97)
    monkeypatch.setattr(mavlink, "decode_frame", lambda f: PYMAVLINK.decode(bytearray(f)))
    theirs = _decode_all(data, 97)
    assert [_record_key(r) for r in ours[0]] == [_record_key(r) for r in theirs[0]]
    assert ours[1] == theirs[1]
    assert len(ours[0]) > 200
