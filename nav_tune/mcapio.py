"""Reading MCAP files that may be cut short or damaged: the one place nav_tune opens an MCAP.

An intact file (summary present, its CRC right, every chunk and metadata
record it indexes readable) is read through its chunk index, chunk by chunk in
file order, as mcap's indexed reader reads it (the same messages in the same
order; :func:`chunk_messages` splits a chunk's records). Any other file is read as a stream of records from the start, the way
``mcap recover`` does:

* every intact record is kept: chunks whose compressed payload, size and CRC
  check out, un-chunked messages, schemas, channels and metadata records;
* a damaged chunk (bad CRC, undecodable payload) is skipped whole and counted;
* after a damaged record reading resumes at the next record the summary indexes
  (when the summary is still readable) or else at the next plausible record
  found by a byte scan (:func:`_resync`);
* a record whose length runs past the end of the file is where the file was
  cut: nothing beyond it is read, and nothing is allocated for it.

What was lost is reported once as a ``logging`` warning and kept as a
:class:`Recovery` (on :attr:`McapFile.recovery`) for ``nav-tune info``.
"""

from __future__ import annotations

import io
import logging
import struct
import zlib
from collections import Counter
from collections.abc import Container, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import lz4.frame  # type: ignore[import-untyped]  # mcap's own dependency, for lz4 chunks
import numpy as np
import zstandard  # mcap's own dependency, for zstd chunks
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import (
    Channel,
    Chunk,
    DataEnd,
    Footer,
    McapRecord,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.summary import Summary

from nav_tune.errors import FormatError

log_ = logging.getLogger(__name__)

MAGIC = b"\x89MCAP0\r\n"
RECOVERY_RECORD = "mcap_recovery"  # Log.metadata record: file name → Recovery.as_dict()
_HEAD = 9  # record opcode (1 byte) + length (8 bytes)
_FOOTER = _HEAD + 8 + 8 + 4  # footer record: summary start, summary offset start, CRC
# Largest record or uncompressed chunk read whole, in bytes. nav_tune writes 1 MiB
# chunks and other recorders a few MiB; a larger length field is taken as damage,
# which bounds what a corrupted length can make the reader allocate.
MAX_RECORD = 256 << 20
_SCAN_WINDOW = 1 << 20  # bytes searched at a time when resynchronising
_KNOWN = frozenset(int(op) for op in Opcode)
_USER_OPCODES = range(0x80, 0x100)  # reserved by the MCAP spec for extensions: skipped
_NS = 1e-9


class _DamageError(Exception):
    """A record that frames correctly but whose content does not check out."""


@dataclass(frozen=True)
class Recovery:
    """What reading a cut-off or damaged MCAP file recovered and lost.

    ``file_bytes``: size of the file (bytes). ``messages``: messages recovered.
    ``unreadable_bytes``: bytes in no intact record, the first at byte offset
    ``unreadable_from``. ``damaged_chunks``: chunks skipped whole (bad CRC or
    payload). ``cut``: the file ends inside a record. ``summary_lost``: the
    summary section is missing or damaged. ``missing_from_s``: log time, in
    seconds after the file's first message, of the first lost data in file
    order (None when no message was lost; a raw capture is in time order, a
    normalized log stores its streams one after another, so there later
    streams may be missing whole). ``orphaned``: intact messages dropped
    because their channel record was lost.
    """

    kind: str
    file_bytes: int
    messages: int
    unreadable_bytes: int
    unreadable_from: int | None
    damaged_chunks: int
    cut: bool
    summary_lost: bool
    missing_from_s: float | None
    orphaned: int = 0

    def as_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "file_bytes": self.file_bytes,
            "messages": self.messages,
            "unreadable_bytes": self.unreadable_bytes,
            "unreadable_from": self.unreadable_from,
            "damaged_chunks": self.damaged_chunks,
            "cut": self.cut,
            "summary_lost": self.summary_lost,
            "missing_from_s": self.missing_from_s,
            "orphaned": self.orphaned,
        }

    def describe(self, path: Path) -> str:
        """The one-line warning: what the file is, what was recovered, what was lost."""
        state = "cut short" if self.cut else "damaged"
        if self.cut and self.damaged_chunks:
            state = "cut short and damaged"
        parts = [f"{path}: file is {state} ({self.kind}): recovered {self.messages:,} messages"]
        if self.unreadable_bytes:
            parts.append(
                f"{self.unreadable_bytes:,} bytes unreadable from offset {self.unreadable_from:,}"
            )
        if self.damaged_chunks:
            s = "s" if self.damaged_chunks != 1 else ""
            parts.append(f"{self.damaged_chunks} damaged chunk{s} skipped")
        if self.orphaned:
            parts.append(f"{self.orphaned:,} messages of lost channels dropped")
        if self.missing_from_s is not None:
            parts.append(f"data missing from t = {self.missing_from_s:.1f} s")
        else:
            parts.append(
                "no message lost (summary section " + ("cut off)" if self.cut else "damaged)")
            )
        return "; ".join(parts)


# ------------------------------------------------------------- record level


def _frame(buf: bytes, remaining: int) -> tuple[int, int] | None:
    """(opcode, length) of a plausible record head ``buf``, or None.

    ``remaining``: bytes after the head up to the end of the file. Plausible:
    a known or extension opcode and a length that fits in the file and under
    :data:`MAX_RECORD` (a longer one is a cut or damage, never an allocation).
    """
    if len(buf) < _HEAD:
        return None
    opcode, length = buf[0], int(struct.unpack_from("<Q", buf, 1)[0])
    if (opcode in _KNOWN or opcode in _USER_OPCODES) and length <= min(remaining, MAX_RECORD):
        return opcode, length
    return None


def _parse(head: bytes, body: bytes) -> McapRecord | None:
    """One top-level record from its exact bytes, parsed by mcap's StreamReader.

    The reader is handed only these bytes, so a corrupted inner length can read
    no further than the record. None for extension records (skipped, per spec).
    """
    if head[0] in _USER_OPCODES:
        return None
    reader = StreamReader(
        io.BytesIO(head + body), skip_magic=True, emit_chunks=True, record_size_limit=len(body)
    )
    try:
        record = next(iter(reader.records))
    except Exception as exc:  # mcap raises assorted types (struct, unicode, EOF) on bad bytes
        raise _DamageError(f"unreadable {Opcode(head[0]).name} record: {exc}") from exc
    if isinstance(record, Chunk) and not _chunk_adds_up(body):
        raise _DamageError("chunk fields do not add up to its record length")
    return record


def _chunk_adds_up(body: bytes) -> bool:
    """Whether a chunk's own records-length field matches the bytes its record holds.

    Checked on the raw field: a parser handed only these bytes reads a too-large length
    as "the rest", but mcap's indexed reader reading the file would try to allocate it.
    Layout: start, end, size (u64 each), CRC (u32), compression (u32 length + text),
    records length (u64), records.
    """
    if len(body) < 32:
        return False
    name_len = int.from_bytes(body[28:32], "little")
    at = 32 + name_len
    if at + 8 > len(body):
        return False
    return int.from_bytes(body[at : at + 8], "little") == len(body) - at - 8


def _inflate(chunk: Chunk) -> bytes:
    """The uncompressed records of ``chunk``, checked against its size and CRC.

    Decompresses at most ``uncompressed_size`` + 1 bytes: the size field of a
    damaged chunk (or its zstd frame header) must not decide an allocation.
    """
    size = chunk.uncompressed_size
    if size > MAX_RECORD:
        raise _DamageError(f"implausible uncompressed chunk size {size}")
    try:
        if chunk.compression == "":
            data = chunk.data
        elif chunk.compression == "zstd":
            _declared_size(zstandard.frame_content_size(chunk.data), size)
            # As mcap's own reader decompresses (an intact file is read by it): the frame
            # declares ``size`` or nothing, so this allocates at most ``size`` bytes.
            data = zstandard.decompress(chunk.data, max_output_size=size)
        elif chunk.compression == "lz4":
            _declared_size(lz4.frame.get_frame_info(chunk.data)["content_size"] or -1, size)
            decompressor = lz4.frame.LZ4FrameDecompressor()
            data = bytes(decompressor.decompress(chunk.data, max_length=size + 1))
        else:
            raise _DamageError(f"unknown chunk compression {chunk.compression!r}")
    except (zstandard.ZstdError, RuntimeError) as exc:  # what zstd and lz4 raise on bad input
        raise _DamageError(f"undecodable {chunk.compression} chunk payload: {exc}") from exc
    if len(data) != size:
        raise _DamageError(f"chunk decompresses to {len(data)} bytes, not {size}")
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise _DamageError("chunk CRC mismatch")
    return data


def _declared_size(declared: int, size: int) -> None:
    """A compressed frame that states its content size must state the chunk's (-1: unstated).

    mcap's reader allocates what the frame states: a damaged size field there is damage."""
    if declared not in (-1, size):
        raise _DamageError(f"compressed frame declares {declared} bytes, the chunk {size}")


def chunk_records(chunk: Chunk) -> list[McapRecord]:
    """Schema, Channel and Message records of an intact chunk; :class:`_DamageError` otherwise."""
    data = _inflate(chunk)
    plain = Chunk(
        compression="",
        data=data,
        message_start_time=chunk.message_start_time,
        message_end_time=chunk.message_end_time,
        uncompressed_crc=0,
        uncompressed_size=len(data),
    )
    try:
        return breakup_chunk(plain)
    except Exception as exc:  # records that do not frame inside a chunk whose CRC was not written
        raise _DamageError(f"unreadable records inside a chunk: {exc}") from exc


_RECORD_HEAD = struct.Struct("<BQ")  # opcode, length
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # the record head, channel id, sequence, log, publish
_MESSAGE_FIELDS = _MESSAGE_HEAD.size - _HEAD
_MESSAGE_OPCODE = int(Opcode.MESSAGE)


def chunk_messages(data: bytes, channels: Container[int] | None = None) -> list[Message]:
    """The Message records among the uncompressed records ``data`` of a chunk, in order,
    of the ``channels`` (ids) only when given.

    Written here rather than through mcap's ``breakup_chunk``: that parses every field
    through a Python stream object (two thirds of a raw capture's read time: ~1 s for a
    5-minute four-port capture), while a message needs one ``struct`` unpack. Other
    records in a chunk (schemas, channels) are skipped: readers take both from the
    summary or the stream scan, as mcap's indexed reader does. A record that does not
    frame inside ``data`` is :class:`_DamageError`.
    """
    out: list[Message] = []
    pos, end = 0, len(data)
    while pos < end:
        if pos + _HEAD > end:
            raise _DamageError("a record head runs past the end of its chunk")
        opcode, length = _RECORD_HEAD.unpack_from(data, pos)
        body, record_end = pos + _HEAD, pos + _HEAD + length
        if record_end > end:
            raise _DamageError("a record runs past the end of its chunk")
        if opcode == _MESSAGE_OPCODE:
            if length < _MESSAGE_FIELDS:
                raise _DamageError(f"a {length}-byte message record")
            _op, _n, channel_id, sequence, log_time, publish_time = _MESSAGE_HEAD.unpack_from(
                data, pos
            )
            if channels is None or channel_id in channels:
                out.append(
                    Message(
                        channel_id=channel_id,
                        log_time=log_time,
                        data=data[body + _MESSAGE_FIELDS : record_end],
                        publish_time=publish_time,
                        sequence=sequence,
                    )
                )
        pos = record_end
    return out


def _read_at(f: IO[bytes], offset: int, size: int) -> tuple[bytes, tuple[int, int] | None]:
    """The record head at ``offset`` and its framing (None when implausible or cut)."""
    f.seek(offset)
    head = f.read(_HEAD)
    return head, _frame(head, size - offset - _HEAD)


# -------------------------------------------------------------- the summary


def read_summary(f: IO[bytes]) -> Summary | None:
    """The summary section when the footer is present and its CRC (if written) matches."""
    f.seek(0, io.SEEK_END)
    size = f.tell()
    if size < len(MAGIC) * 2 + _FOOTER:
        return None
    f.seek(size - len(MAGIC) - _FOOTER)
    tail = f.read(_FOOTER + len(MAGIC))
    if tail[_FOOTER:] != MAGIC or _frame(tail, _FOOTER - _HEAD) != (Opcode.FOOTER, _FOOTER - _HEAD):
        return None
    start, _offsets, crc = struct.unpack_from("<QQI", tail, _HEAD)
    if start == 0 or not len(MAGIC) < start <= size - len(MAGIC) - _FOOTER:
        return None
    if crc:
        f.seek(start)
        if zlib.crc32(f.read(size - len(MAGIC) - 4 - start)) != crc:
            return None
    f.seek(0)
    try:
        return make_reader(f).get_summary()
    except Exception as exc:  # mcap raises assorted types on damaged bytes
        log_.debug("MCAP summary unreadable: %s", exc)
        return None


def _indexed_intact(f: IO[bytes], summary: Summary, size: int) -> bool:
    """True when every chunk and metadata record the summary indexes reads back intact."""
    for index in summary.chunk_indexes:
        record = _record_at(f, index.chunk_start_offset, size, index.chunk_length)
        if not isinstance(record, Chunk):
            return False
        try:
            _inflate(record)
        except _DamageError:
            return False
    for meta in summary.metadata_indexes:
        record = _record_at(f, meta.offset, size, meta.length)
        if not isinstance(record, Metadata) or record.name != meta.name:
            return False
    return True


def _record_at(f: IO[bytes], offset: int, size: int, length: int) -> McapRecord | None:
    """The record at ``offset`` when it is ``length`` bytes long and parses; else None."""
    head, frame = _read_at(f, offset, size)
    if frame is None or _HEAD + frame[1] != length:
        return None
    try:
        return _parse(head, f.read(frame[1]))
    except _DamageError:
        return None


# ------------------------------------------------------------ the stream scan


@dataclass
class _Scan:
    """What a linear pass over a damaged file found; ``good`` are the (offset, length)
    of intact chunk and message records, read again by :meth:`McapFile.messages`."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: list[Metadata] = field(default_factory=list)
    good: list[tuple[int, int]] = field(default_factory=list)
    per_channel: Counter[int] = field(default_factory=Counter)
    lost: list[tuple[int, int]] = field(default_factory=list)
    damaged_chunks: int = 0
    cut: bool = False
    data_end: int | None = None  # offset just past the DataEnd record, when reached
    records: int = 0  # intact records of any kind, the header included
    first_ns: int | None = None
    missing_ns: int | None = None
    last_end_ns: int | None = None

    def times(self, start_ns: int, end_ns: int) -> None:
        self.first_ns = start_ns if self.first_ns is None else min(self.first_ns, start_ns)
        self.last_end_ns = end_ns if self.last_end_ns is None else max(self.last_end_ns, end_ns)

    def missing(self, t_ns: int | None) -> None:
        if t_ns is not None and (self.missing_ns is None or t_ns < self.missing_ns):
            self.missing_ns = t_ns

    def missing_from_s(self) -> float | None:
        """Seconds after the first message from which data is missing; None if none is."""
        data_lost = any(self.data_end is None or a < self.data_end for a, _ in self.lost)
        if not data_lost and self.data_end is not None:
            return None
        if self.missing_ns is None or self.first_ns is None:
            return (
                0.0
                if self.last_end_ns is None or self.first_ns is None
                else ((self.last_end_ns - self.first_ns) * _NS)
            )
        return max(self.missing_ns - self.first_ns, 0) * _NS


class _Scanner:
    """One pass over the data section of ``f`` from the magic (see the module docstring)."""

    def __init__(self, f: IO[bytes], size: int, summary: Summary | None) -> None:
        self.f = f
        self.size = size
        self.scan = _Scan()
        # Offsets of records a readable summary vouches for: exact resync points.
        self.resume: list[int] = []
        if summary is not None:
            self.resume = sorted(
                [c.chunk_start_offset for c in summary.chunk_indexes]
                + [m.offset for m in summary.metadata_indexes]
            )

    def run(self) -> _Scan:
        pos: int | None = len(MAGIC)
        while pos is not None and pos < self.size:
            pos = self.step(pos)
        if pos is not None and self.scan.data_end is None and not self.scan.cut:
            self.scan.cut = True  # ended at a record boundary, before the data end
            self.scan.missing(self.scan.last_end_ns)
        return self.scan

    def step(self, pos: int) -> int | None:
        """Read the record at ``pos``; the offset to go on from, None when done."""
        head, frame = _read_at(self.f, pos, self.size)
        if frame is None:
            return self._lose(pos, head)
        end = pos + _HEAD + frame[1]
        try:
            record = _parse(head, self.f.read(frame[1]))
        except _DamageError as exc:
            log_.debug("damaged record at byte %d: %s", pos, exc)
            # Its own length may be the damaged field: the summary's offsets, where there
            # are any, are the better place to go on from.
            if self.resume or not _starts_record(self.f, end, self.size):
                return self._lose(pos, head)
            self._damaged(pos, end, head)
            return end
        if isinstance(record, DataEnd | Footer) and self._ends_data(record, end):
            self.scan.data_end = end
            return None  # the summary section follows: the scan has what it needs
        if isinstance(record, DataEnd | Footer):
            # A flipped opcode can dress a chunk as a Footer: one that is not where the
            # file ends is damage, not the end of the data.
            self._damaged(pos, end, head)
            return end
        self.scan.records += 1
        if isinstance(record, Chunk):
            self._chunk(record, pos, end)
        else:
            if isinstance(record, Message):
                self.scan.good.append((pos, end - pos))
                self.scan.times(record.log_time, record.log_time)
            self._directory(record)
        return end

    def _ends_data(self, record: DataEnd | Footer, end: int) -> bool:
        """A Footer is followed only by the closing magic; a DataEnd by another record."""
        if isinstance(record, Footer):
            return end + len(MAGIC) == self.size
        return _starts_record(self.f, end, self.size)

    def _chunk(self, chunk: Chunk, pos: int, end: int) -> None:
        try:
            inner = chunk_records(chunk)
        except _DamageError as exc:
            log_.debug("damaged chunk at byte %d: %s", pos, exc)
            self.scan.times(chunk.message_start_time, chunk.message_end_time)
            self._damaged(pos, end, None, chunk.message_start_time)
            return
        for r in inner:
            self._directory(r)
        if any(isinstance(r, Message) for r in inner):
            self.scan.good.append((pos, end - pos))
            self.scan.times(chunk.message_start_time, chunk.message_end_time)

    def _directory(self, record: McapRecord | None) -> None:
        scan = self.scan
        if isinstance(record, Message):
            scan.per_channel[record.channel_id] += 1
        elif isinstance(record, Schema):
            scan.schemas[record.id] = record
        elif isinstance(record, Channel):
            scan.channels[record.id] = record
        elif isinstance(record, Metadata):
            scan.metadata.append(record)

    def _damaged(self, pos: int, end: int, head: bytes | None, t_ns: int | None = None) -> None:
        """Bytes ``pos``..``end`` hold a record that frames but is unreadable."""
        self.scan.lost.append((pos, end))
        if head is not None and head[0] == Opcode.CHUNK:
            t_ns = self._time_of(head, pos)
        if t_ns is not None or (head is not None and head[0] == Opcode.CHUNK):
            self.scan.damaged_chunks += 1
            self.scan.missing(t_ns)

    def _time_of(self, head: bytes, pos: int) -> int | None:
        """message_start_time of a chunk cut or damaged at ``pos``, when its bytes hold it."""
        if len(head) < _HEAD or head[0] != Opcode.CHUNK:
            return None
        self.f.seek(pos + _HEAD)
        times = self.f.read(8)
        return int(struct.unpack("<Q", times)[0]) if len(times) == 8 else None

    def _lose(self, pos: int, head: bytes) -> int | None:
        """Bytes from ``pos`` are lost up to the next trustworthy record (None: to the end)."""
        nxt = next((o for o in self.resume if o > pos), None)
        if nxt is None:
            nxt = _resync(self.f, pos + 1, self.size)
        if nxt is not None:
            self._damaged(pos, nxt, head)
            return nxt
        self.scan.lost.append((pos, self.size))
        self.scan.cut = True
        t_ns = self._time_of(head, pos)
        self.scan.missing(t_ns if t_ns is not None else self.scan.last_end_ns)
        return None


def _starts_record(f: IO[bytes], offset: int, size: int) -> bool:
    """True when a record could start at ``offset``: a known opcode there, or the file's end."""
    if offset == size:
        return True
    f.seek(offset)
    first = f.read(1)
    return bool(first) and first[0] in _KNOWN


def _resync(f: IO[bytes], start: int, size: int) -> int | None:
    """Offset of the next plausible record at or after ``start``, or None.

    Hand-written because mcap's readers stop at the first bad record and have
    no notion of finding the next one. Candidates (a known opcode byte followed
    by a length that fits in the file) are found with numpy a window at a
    time; one is accepted when it parses and another record (or the end of the
    file) follows it, so bytes inside a compressed payload do not pass.
    """
    ops = np.array(sorted(op for op in _KNOWN if op not in (Opcode.HEADER, Opcode.FOOTER)))
    pos = start
    while pos + _HEAD <= size:
        f.seek(pos)
        window = f.read(min(_SCAN_WINDOW, size - pos))
        n = len(window) - _HEAD + 1
        if n <= 0:
            return None
        lengths = np.ndarray((n,), dtype="<u8", buffer=window, offset=1, strides=(1,))
        room = size - (pos + np.arange(n, dtype=np.int64)) - _HEAD
        candidates = np.isin(np.frombuffer(window, np.uint8)[:n], ops) & (
            lengths <= np.minimum(room, MAX_RECORD).astype(np.uint64)
        )
        for i in np.flatnonzero(candidates).tolist():
            if _plausible_at(f, pos + i, size):
                return pos + i
        pos += n
    return None


def _plausible_at(f: IO[bytes], offset: int, size: int) -> bool:
    head, frame = _read_at(f, offset, size)
    if frame is None:
        return False
    end = offset + _HEAD + frame[1]
    try:
        record = _parse(head, f.read(frame[1]))
        if isinstance(record, Chunk):
            _inflate(record)
    except _DamageError:
        return False
    return _starts_record(f, end, size)


# ------------------------------------------------------------------ the file


class McapFile:
    """An MCAP file opened for reading, intact or not.

    ``kind`` names the file in messages ("normalized log", "raw capture").
    Opening reads the directory (schemas, channels, metadata records); when the
    file is not intact it scans it once, warns once and sets :attr:`recovery`.
    Raises :class:`FormatError` when nothing at all can be read.
    """

    def __init__(self, path: Path, kind: str) -> None:
        self.path = path
        self.kind = kind
        self.recovery: Recovery | None = None
        self._good: list[tuple[int, int]] | None = None  # None: read through the index
        self._summary: Summary | None = None  # an intact file's summary
        try:
            with path.open("rb") as f:
                self._open(f)
        except OSError as exc:
            raise FormatError(f"{path}: cannot read ({exc.strerror or exc})") from exc

    def _open(self, f: IO[bytes]) -> None:
        size = f.seek(0, io.SEEK_END)
        f.seek(0)
        magic = f.read(len(MAGIC))
        if magic != MAGIC:
            what = "no complete MCAP magic" if MAGIC.startswith(magic) else "no MCAP magic"
            raise FormatError(f"{self.path}: not an MCAP file ({what}, {size:,} bytes)")
        summary = read_summary(f)
        if summary is not None and _indexed_intact(f, summary, size):
            self._summary = summary
            self.schemas = dict(summary.schemas)
            self.channels = dict(summary.channels)
            f.seek(0)
            self.metadata = list(make_reader(f).iter_metadata())
            return
        scan = _Scanner(f, size, summary).run()
        f.seek(max(size - len(MAGIC), 0))
        self._adopt(scan, summary, size, footer=f.read(len(MAGIC)) == MAGIC)

    def _adopt(self, scan: _Scan, summary: Summary | None, size: int, footer: bool) -> None:
        """Take the scan's directory and record what it lost (raises when nothing is left).

        ``footer``: the file ends in the MCAP magic (else it is cut short).
        """
        self.schemas = {**(summary.schemas if summary else {}), **scan.schemas}
        self.channels = {**(summary.channels if summary else {}), **scan.channels}
        self.metadata = scan.metadata
        self._good = scan.good
        kept = sum(n for cid, n in scan.per_channel.items() if cid in self.channels)
        if not self.channels and kept == 0:  # no data, and nothing to tell the file's kind by
            raise FormatError(self._unreadable(scan, size, footer))
        if summary is None and scan.data_end is not None and scan.data_end < size:
            scan.lost.append((scan.data_end, size))  # the summary section, cut or damaged
        self.recovery = Recovery(
            kind=self.kind,
            file_bytes=size,
            messages=kept,
            unreadable_bytes=sum(b - a for a, b in scan.lost),
            unreadable_from=min(a for a, _ in scan.lost) if scan.lost else None,
            damaged_chunks=scan.damaged_chunks,
            cut=scan.cut or not footer,
            summary_lost=summary is None,
            missing_from_s=scan.missing_from_s(),
            orphaned=sum(scan.per_channel.values()) - kept,
        )
        log_.warning("%s", self.recovery.describe(self.path))

    def _unreadable(self, scan: _Scan, size: int, footer: bool) -> str:
        cut = scan.cut or not footer
        what = "no complete record" if scan.records == 0 else "no complete chunk"
        if not cut and scan.records:
            what = "no intact chunk"
        how = f"cut off after {size:,} bytes" if cut else f"damaged, {size:,} bytes"
        return f"{self.path}: not a readable MCAP file ({how}: {what})"

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[tuple[Channel, Message]]:
        """(channel, message) of every readable message, optionally of ``topics`` only, in
        file order: each channel's write order. No reader needs a merge of all channels
        into log-time order (each port or stream is decoded on its own)."""
        wanted = None if topics is None else set(topics)
        with self.path.open("rb") as f:
            if self._good is not None:
                messages = _good_messages(f, self._good)
            elif self._summary is not None and self._summary.chunk_indexes:
                ids = None
                if wanted is not None:
                    ids = {cid for cid, ch in self.channels.items() if ch.topic in wanted}
                messages = _indexed_messages(f, self._summary, ids)
            else:  # an intact file without chunks: mcap's reader reads it through
                reader = make_reader(f, validate_crcs=True)
                messages = (m for _s, _c, m in reader.iter_messages(log_time_order=False))
            for message in messages:
                known = self.channels.get(message.channel_id)
                if known is not None and (wanted is None or known.topic in wanted):
                    yield known, message


def _indexed_messages(f: IO[bytes], summary: Summary, wanted: set[int] | None) -> Iterator[Message]:
    """The messages of an intact file's indexed chunks in file order, of the ``wanted``
    channel ids only when given, skipping the chunks whose message index names none of
    them (as mcap's indexed reader: the same messages in the same order, ~5x faster
    through :func:`chunk_messages`)."""
    size = f.seek(0, io.SEEK_END)
    for index in summary.chunk_indexes:
        channels = index.message_index_offsets
        if wanted is not None and channels and not any(c in wanted for c in channels):
            continue
        chunk = _record_at(f, index.chunk_start_offset, size, index.chunk_length)
        if not isinstance(chunk, Chunk):  # cannot happen: opening checked every chunk
            raise FormatError(
                f"{getattr(f, 'name', 'MCAP file')}: chunk unreadable on a second read"
            )
        yield from chunk_messages(_inflate(chunk), wanted)


def _good_messages(f: IO[bytes], good: list[tuple[int, int]]) -> Iterator[Message]:
    """The messages of the records a scan found intact (read and checked again)."""
    for offset, length in good:
        f.seek(offset)
        raw = f.read(length)
        record = _parse(raw[:_HEAD], raw[_HEAD:])
        inner = chunk_records(record) if isinstance(record, Chunk) else [record]
        for r in inner:
            if isinstance(r, Message):
                yield r


def probe_channels(path: Path) -> dict[int, Channel]:
    """The channels of an MCAP file, cheaply, for telling its kind; never raises on bad bytes.

    From the summary when it is readable; else from the records before (and
    in) the first intact chunk that holds messages — a recorder declares a
    channel before its first message. Empty when nothing is readable.
    """
    try:
        with path.open("rb") as f:
            if f.read(len(MAGIC)) != MAGIC:
                return {}
            summary = read_summary(f)
            if summary is not None:
                return dict(summary.channels)
            size = f.seek(0, io.SEEK_END)
            scanner = _Scanner(f, size, None)
            pos: int | None = len(MAGIC)
            while pos is not None and pos < size and not scanner.scan.good:
                pos = scanner.step(pos)
            return scanner.scan.channels
    except OSError:
        return {}
