"""The decoder contract every protocol implements.

A decoder is fed the bytes of one serial port in the chunks the recorder read
them, each with the host time (ns) at which that read returned, and emits
measurement records (:mod:`nav_tune.parsers.records`). Contract:

* frames may span chunks; a record's ``t_ns`` is the host time of the chunk
  holding the frame's **last** byte, however the stream was chunked;
* memory is bounded by the protocol's maximum frame length, whatever the input;
* after garbage the decoder resynchronises; a frame failing its checksum is
  counted in ``stats.crc_errors`` and never emitted; ASCII records are checked
  for plausibility (``stats.implausible``);
* the only exception ``feed``/``finish`` may raise is
  :class:`nav_tune.errors.FormatError`, and only for misuse (e.g. feeding after
  ``finish``) — never because of the bytes.

Two ways to read a decoder's output, with the same content: ``feed``/``finish``
return records as soon as a chunk completes them (a live monitor, tests);
``feed_columns``/``finish_columns`` (ingest) may hold up to :data:`BATCH_BYTES` of
input before decoding it, and return :class:`~nav_tune.parsers.records.Decoded`
items — records, or many records of one stream as
:class:`~nav_tune.parsers.records.Columns` (a decoder that decodes frames in bulk:
MAVLink). :func:`~nav_tune.parsers.records.records_of` turns the latter into the
former.
"""

from __future__ import annotations

import abc
import bisect
import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import numpy.typing as npt

from nav_tune.errors import FormatError
from nav_tune.log import REFERENCE_KIND, PortStats, PositionReference
from nav_tune.parsers.records import Decoded, Record, records_of

IntArray = npt.NDArray[np.int64]
_FEW = 16  # frames below which per-frame Python beats NumPy's fixed cost per call

BATCH_BYTES = 1 << 16
"""Input (bytes) ``feed_columns`` may hold before decoding it: enough frames per decode
call that a bulk decoder's fixed cost per call is small, little memory."""

_log = logging.getLogger(__name__)


def warn_damage(name: str, stats: PortStats, what: str = "") -> None:
    """The one warning about a damaged input (``name``: file or port), from ``stats``.

    Every reader calls this once per port it decoded, so the rule for when skipped bytes
    are warned about (:meth:`PortStats.damage`) and the numbers are those of the ports
    table. ``what`` names the input kind, e.g. ``"damaged DataFlash log: "``.
    """
    damage = stats.damage()
    if damage is not None:
        _log.warning("%s: %s%s", name, what, damage)


class Decoder(abc.ABC):
    """Streaming decoder of one port. Subclasses set ``protocol``."""

    protocol: ClassVar[str]

    def __init__(self, options: Mapping[str, str] | None = None) -> None:
        """``options``: the port's channel metadata (``sensor``, ``range_unit``…)."""
        self.options: dict[str, str] = dict(options or {})
        self.stats = PortStats(protocol=self.protocol)
        # Facts about the decoded streams that the records cannot carry (e.g. that an
        # IMU stream is bias-corrected); ingest copies them into every stream's meta.
        self.stream_meta: dict[str, str] = {}
        self._finished = False

    def declare_reference(
        self, kind: str, reference: PositionReference, *, replace: bool = False
    ) -> None:
        """Declare the reference of this port's ``kind`` positions in :attr:`stream_meta`
        (the first declaration stands unless ``replace``: one that says less, e.g. MSL
        heights without their undulation, replaces one that said more)."""
        if replace or f"{kind}.{REFERENCE_KIND}" not in self.stream_meta:
            self.stream_meta.update(reference.to_port_meta(kind))

    def feed(self, data: bytes, t_ns: int) -> list[Record]:
        """Decode one chunk received at host time ``t_ns``; return the records it completed."""
        self._check_fed(data)
        return records_of(self._feed(data, t_ns))

    def finish(self) -> list[Record]:
        """End of stream: decode what can still be decoded and count a truncated frame."""
        return records_of(self.finish_columns())

    def feed_columns(self, data: bytes, t_ns: int) -> list[Decoded]:
        """As :meth:`feed`, but the records may come as columns and later (up to
        :data:`BATCH_BYTES` of input later, or at :meth:`finish_columns`)."""
        self._check_fed(data)
        return list(self._feed_batched(data, t_ns))

    def finish_columns(self) -> list[Decoded]:
        """As :meth:`finish`, the records as :meth:`feed_columns` gives them."""
        if self._finished:
            return []
        self._finished = True
        return list(self._finish())

    def _check_fed(self, data: bytes) -> None:
        if self._finished:
            raise FormatError(f"{self.protocol} decoder fed after finish()")
        self.stats.bytes += len(data)

    @abc.abstractmethod
    def _feed(self, data: bytes, t_ns: int) -> Sequence[Decoded]: ...

    def _feed_batched(self, data: bytes, t_ns: int) -> Sequence[Decoded]:
        """:meth:`_feed`, allowed to hold input back (see :meth:`feed_columns`)."""
        return self._feed(data, t_ns)

    @abc.abstractmethod
    def _finish(self) -> Sequence[Decoded]: ...


@dataclass(frozen=True)
class Scan:
    """A scanner's answer for a buffer: verified frames as (start, length) pairs,
    checksum failures, bytes skipped, how many leading bytes may be dropped, and
    (final scans only) whether the stream ended inside a frame."""

    frames: Sequence[tuple[int, int]] | IntArray  # an array: shape (n, 2)
    crc_errors: int
    skipped: int
    consumed: int
    truncated: bool = False


class FramedDecoder(Decoder):
    """A decoder built from a frame scanner and a per-frame decoder.

    Keeps the unconsumed tail of the stream and the host time of each chunk in
    it, so that every frame gets the time of the chunk that completed it.
    Subclasses implement :meth:`_scan` (find and verify frames) and
    :meth:`_decode_frame` (turn one verified frame into records).
    """

    def __init__(self, options: Mapping[str, str] | None = None) -> None:
        super().__init__(options)
        self._buffer = bytearray()
        # Chunk k of the buffer ends at _chunk_ends[k] (exclusive) and was read at _chunk_times[k].
        self._chunk_ends: list[int] = []
        self._chunk_times: list[int] = []

    @abc.abstractmethod
    def _scan(self, buffer: bytes, final: bool) -> Scan: ...

    @abc.abstractmethod
    def _decode_frame(self, frame: bytes, t_ns: int) -> list[Record]:
        """Records of one verified frame; count it in ``stats.messages``. May reject an
        implausible frame by counting ``stats.implausible`` and returning []."""

    def _decode_frames(self, buffer: bytes, frames: IntArray, times: IntArray) -> Sequence[Decoded]:
        """What the verified ``frames`` of ``buffer`` (rows of start, length) decode to,
        each frame received at ``times`` (host ns). By default :meth:`_decode_frame` per
        frame; a decoder that decodes frames in bulk overrides this."""
        records: list[Record] = []
        for (start, length), t_ns in zip(frames.tolist(), times.tolist(), strict=True):
            records.extend(self._decode_frame(buffer[start : start + length], t_ns))
        return records

    def _feed(self, data: bytes, t_ns: int) -> Sequence[Decoded]:
        if not data:
            return []
        self._buffer += data
        self._chunk_ends.append(len(self._buffer))
        self._chunk_times.append(t_ns)
        return self._process(final=False)

    def _feed_batched(self, data: bytes, t_ns: int) -> Sequence[Decoded]:
        if not data:
            return []
        self._buffer += data
        self._chunk_ends.append(len(self._buffer))
        self._chunk_times.append(t_ns)
        # Chunking never changes what is decoded, so decoding later in bigger pieces
        # only changes when the records come out.
        return self._process(final=False) if len(self._buffer) >= BATCH_BYTES else []

    def _finish(self) -> Sequence[Decoded]:
        return self._process(final=True)

    def _time_of(self, end: int) -> int:
        """Host time of the chunk holding buffer byte ``end - 1``."""
        return self._chunk_times[bisect.bisect_left(self._chunk_ends, end)]

    def _process(self, final: bool) -> Sequence[Decoded]:
        if not self._buffer:
            return []
        buffer = bytes(self._buffer)
        scan = self._scan(buffer, final)
        frames = np.asarray(scan.frames, dtype=np.int64).reshape(-1, 2)
        # Host time of the chunk holding each frame's last byte (see _time_of).
        if len(frames) < _FEW or len(self._chunk_ends) == 1:
            times = np.array(
                [self._time_of(int(e)) for e in (frames[:, 0] + frames[:, 1]).tolist()],
                dtype=np.int64,
            )
        else:
            chunk = np.searchsorted(
                np.asarray(self._chunk_ends, dtype=np.int64), frames[:, 0] + frames[:, 1], "left"
            )
            times = np.asarray(self._chunk_times, dtype=np.int64)[chunk]
        self.stats.frames += len(frames)
        records = self._decode_frames(buffer, frames, times) if len(frames) else []
        self.stats.crc_errors += scan.crc_errors
        self.stats.skipped_bytes += scan.skipped
        if final:
            self.stats.truncated += int(scan.truncated)
            self.stats.skipped_bytes += len(buffer) - scan.consumed
            scan_consumed = len(buffer)
        else:
            scan_consumed = scan.consumed
        self._drop(scan_consumed)
        return records

    def _drop(self, n: int) -> None:
        """Discard the first ``n`` buffered bytes and the chunks wholly inside them."""
        if n <= 0:
            return
        del self._buffer[:n]
        keep = bisect.bisect_right(self._chunk_ends, n)
        self._chunk_ends = [e - n for e in self._chunk_ends[keep:]]
        self._chunk_times = self._chunk_times[keep:]


@dataclass(frozen=True)
class ProtocolSpec:
    """Everything nav_tune knows about one protocol; registering it is all a new protocol needs.

    * ``decoder``: the streaming decoder class;
    * ``encode``: one record → the bytes of its frame(s) (byte-exact; used by the
      tests and the simulator); raises ``ValueError`` for a record the protocol
      cannot carry;
    * ``example_records``: ``(random.Random, n)`` → records this protocol carries,
      for the round-trip and robustness tests;
    * ``sniff``: the first bytes of a file → a confidence in [0, 1] that it is in
      this protocol (used by format detection when no ``--protocol`` is given);
    * ``sensors``: the sensor kinds a port of this protocol usually carries;
    * ``checksummed``: whether a corrupted frame can be detected (without a
      checksum a corrupted frame may decode to a wrong but plausible value).
    """

    name: str
    decoder: type[Decoder]
    encode: Callable[[Record], bytes]
    example_records: Callable[..., list[Record]]
    sniff: Callable[[bytes], float]
    description: str
    sensors: tuple[str, ...] = field(default_factory=tuple)
    checksummed: bool = True  # False: frames carry no checksum (HMR2300 binary, MaxBotix)


def sniff_by_decoding(decoder: type[Decoder], head: bytes, min_frames: int = 2) -> float:
    """Confidence that ``head`` is in the decoder's protocol: the fraction of its
    decided bytes (those not still buffered as an incomplete last frame) that lie
    in verified frames; 0 when fewer than ``min_frames`` frames verify."""
    if not head:
        return 0.0
    dec = decoder()
    dec.feed(head, 0)
    if dec.stats.frames < min_frames:
        return 0.0
    pending = len(dec._buffer) if isinstance(dec, FramedDecoder) else 0
    decided = len(head) - pending
    return (decided - dec.stats.skipped_bytes) / decided if decided > 0 else 0.0
