"""Honeywell HMR2300 smart digital magnetometer (protocols ``hmr2300-binary`` and
``hmr2300-ascii``): three-axis magnetic flux density, 15,000 counts per gauss.

No library decodes the HMR2300's serial output, so both layouts are written here
from the HMR2300 datasheet ("Data formats"):

* binary (``*ddB``): 7 bytes per reading, X, Y, Z as big-endian signed 16-bit counts
  (Xhi Xlo Yhi Ylo Zhi Zlo), then a carriage return (0x0D);
* ASCII (``*ddA``, the default): 28 bytes per reading, three 9-character fields
  ``SN X1 X2 CM X3 X4 X5 SP SP`` then CR: a sign (``-``, or a space for positive
  values; ``+`` is accepted), the magnitude right-aligned in five digit places with a
  thousands comma, leading zeros blank (``- 2,345``, `` 12,345``, ``-    89``,
  ``     0``), then two spaces. (Zero-padded magnitudes are not accepted: the
  datasheet's layout has blanks.)

Units and axes: 1 gauss = 1e-4 T, so one count is 1e-4/15,000 T ≈ 6.67 nT. A
``MagSample`` holds the field along the device's own X, Y and Z axes as printed on
its case (the HMR2300 marks them on the enclosure/board); nothing here rotates them
to body FRD: the mounting rotation comes from the vehicle facts and is applied
downstream (the decoders say so in ``stream_meta["mag_axes"]``). No sensor time tag
(``sensor_time_ns`` None), instance 0.

Neither format has a checksum (``checksummed=False``): a corrupted reading may
decode to a wrong but plausible value. Plausibility: the sensor's range is ±2 gauss
= ±30,000 counts; a reading beyond it on any axis is not emitted, its bytes are
skipped, and it is counted in ``stats.implausible`` (ASCII: any line of the exact
layout; binary: a CR-terminated 7-byte window next to an accepted reading).

Resynchronisation, ASCII: a reading is the 27 bytes before a CR that match the exact
layout, whatever precedes them, so every intact reading is recovered after garbage.

Resynchronisation, binary: the only sync mark is the CR, and data bytes may be 0x0D
too — often in every reading: a field of 0.222-0.239 gauss along X (the horizontal
field at mid latitudes with the nose north) puts 0x0D in every X high byte, and the
bytes then chain at 7-byte steps one byte off the true readings. A *candidate* is
any offset whose byte 6 is a CR and whose three values are within full scale; its
*run* is the number of candidates chained at 7-byte steps through it (up to
``RUN_CAP`` each way) and its *roughness* the mean change of the readings between
consecutive members. Two overlapping candidates are compared: the clearly smoother
chain (both runs ≥ 2, ``ROUGHNESS_RATIO`` times smoother) wins, since a misaligned
chain mixes high and low bytes and jumps by multiples of 256 counts; otherwise a
candidate lying strictly between two consecutive members of a chain with a longer
run loses. In an aligned stream every misaligned candidate lies between two
consecutive true readings and has the shorter run (a chain of data bytes equal to
0x0D ends inside the true one) or is far rougher, so none is emitted. An intact
reading isolated by garbage has run 1 and is lost only if it lies between two
chained candidates, which needs a 0x0D among its own data bytes and a CR 7 bytes
further in the bytes that follow (garbage, or the X high byte of a north-facing
reading); otherwise it is recovered, at worst beside a spurious reading made of
garbage (the price of having no checksum, which ``checksummed=False`` declares).
Each decision needs at most ``RUN_CAP`` readings of context on either side, so the
decoder buffers a bounded ~130 bytes and decides identically however the stream is
chunked.
"""

from __future__ import annotations

import random
import re
import struct
from collections.abc import Mapping
from typing import Generic, TypeVar

import numpy as np
import numpy.typing as npt

from nav_tune.parsers import registry
from nav_tune.parsers.base import FramedDecoder, ProtocolSpec, Scan, sniff_by_decoding
from nav_tune.parsers.records import MagSample, Record

COUNTS_PER_GAUSS = 15_000
COUNTS_PER_TESLA = 150_000_000.0  # 15,000 counts per gauss × 10,000 gauss per tesla
MAX_COUNTS = 30_000  # ±2 gauss full scale
CR = 0x0D

BINARY_RECORD = 7
RUN_CAP = 8  # members counted each way along a chain: longer runs count as equally long
ROUGHNESS_RATIO = 4.0  # a tie between two chains goes to one this many times smoother
# Deciding offset i looks at candidates up to i + 6 and their forward runs, and at
# candidates down to i - 6 and their backward runs; calling it implausible, at the
# decision 7 bytes on.
_LOOKAHEAD = 6 + BINARY_RECORD * (RUN_CAP - 1) + 2 * BINARY_RECORD
_HISTORY = 6 + BINARY_RECORD * RUN_CAP
# Undecided bytes to gather before a scan: each scan costs ~100 numpy operations whatever
# its length, and a serial port delivers a record in one to three reads, so scanning at
# every read cost ~2 ms per record (the sample capture's 400 records: 1.1 s). The
# decisions are a pure function of the bytes, so batching changes no output; a record is
# emitted up to this many bytes later (0.5 s at the device's top rate of 154 Hz). A scan
# keeps ~130 bytes of context for the next, so each byte is scanned at most twice, however
# the stream is chunked: the decoder is linear in its input (tests/test_decoder_linearity.py).
_SCAN_BATCH = 512
_SNIFF_MIN_RUN = 3
_SMOOTH_MIN_RUN = 2  # chains compared by smoothness need one change at least

ASCII_RECORD = 28
_MAGNITUDE = rb"(?: {5}[0-9]| {4}[0-9]{2}| {3}[0-9]{3}| [0-9],[0-9]{3}|[0-9]{2},[0-9]{3})"
_AXIS = rb"([-+ ]" + _MAGNITUDE + rb")  "
_ASCII_RE = re.compile(_AXIS * 3 + rb"\r")
_ASCII_CHARS = frozenset(b" +-0123456789,")

_BIG_ENDIAN_XYZ = struct.Struct(">hhh")
_T = TypeVar("_T", bound=np.generic)
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]


def counts_to_tesla(counts: int) -> float:
    """One axis reading in counts → T."""
    return counts / COUNTS_PER_TESLA


def _sample(t_ns: int, x: int, y: int, z: int) -> MagSample:
    return MagSample(t_ns, counts_to_tesla(x), counts_to_tesla(y), counts_to_tesla(z))


def _plausible(*counts: int) -> bool:
    return all(abs(c) <= MAX_COUNTS for c in counts)


# ------------------------------------------------------------------ binary


# Every shift below is by at most RUN_CAP records (``_chains``: (RUN_CAP - 1) · 7 forward,
# RUN_CAP · 7 backward; the overlap tests: 7). Each array is zero-padded by that much
# once, and a shift is then a view of it: no per-shift copy (a scan shifts ~70 times).
_PAD = BINARY_RECORD * RUN_CAP


class _Padded(Generic[_T]):
    """``a`` zero-padded by ``_PAD`` along its last axis; :meth:`shift` views it shifted."""

    def __init__(self, a: npt.NDArray[_T]) -> None:
        self.n = a.shape[-1]
        self.padded: npt.NDArray[_T] = np.zeros((*a.shape[:-1], self.n + 2 * _PAD), a.dtype)
        self.padded[..., _PAD : _PAD + self.n] = a

    def shift(self, k: int) -> npt.NDArray[_T]:
        """``out[..., i] = a[..., i + k]`` (along the last axis), zero or False outside ``a``
        (a view into the padding: not to be written; ``|k| <= _PAD``)."""
        assert -_PAD <= k <= _PAD
        return self.padded[..., _PAD + k : _PAD + k + self.n]


def _readings(arr: npt.NDArray[np.uint8], n: int) -> IntArray:
    """X, Y, Z counts of the 7-byte window at each of the first ``n`` offsets, shape (3, n)."""
    words = arr[:-1].astype(np.int64) * 256 + arr[1:]
    words = np.where(words >= 32768, words - 65536, words)
    return np.stack([words[k : k + n] for k in (0, 2, 4)])


def _chains(cand: BoolArray, step_change: IntArray) -> tuple[IntArray, FloatArray]:
    """Per candidate: its run (members chained backward and forward, each way capped at
    ``RUN_CAP``) and its roughness (mean reading change between consecutive members)."""
    r = BINARY_RECORD
    cand_p, step_p = _Padded(cand), _Padded(step_change)
    fwd, bwd = cand.astype(np.int64), cand.astype(np.int64)
    run_f, run_b = cand.copy(), cand.copy()
    change = np.zeros(len(cand), dtype=np.int64)
    for k in range(1, RUN_CAP):
        run_f &= cand_p.shift(k * r)
        run_b &= cand_p.shift(-k * r)
        fwd += run_f
        bwd += run_b
        change += np.where(run_f, step_p.shift((k - 1) * r), 0)
        change += np.where(run_b, step_p.shift(-k * r), 0)
    run = np.where(cand, fwd + bwd - 1, 0)
    return run, change / np.maximum(run - 1, 1)


def binary_accepted(data: bytes) -> tuple[BoolArray, IntArray, BoolArray]:
    """Offsets of ``data`` accepted as binary readings, each offset's run (0: no candidate),
    and the implausible readings (a CR at byte 6, a value beyond ±2 gauss, and an
    accepted reading 7 bytes before or after).

    A candidate (a CR at byte 6, plausible values) is rejected when an overlapping candidate's chain is clearly smoother
    (both runs at least ``_SMOOTH_MIN_RUN``, mean reading change ``ROUGHNESS_RATIO``
    times smaller), or when it lies strictly between two consecutive members of a
    chain with a longer run that is not clearly rougher. A pure function of the bytes;
    offsets near either end are decided with the context available (the decoder only
    uses decisions whose context was complete).
    """
    arr = np.frombuffer(data, dtype=np.uint8)
    r = BINARY_RECORD
    n = len(arr) - (r - 1)
    if n <= 0:
        return np.zeros(0, dtype=bool), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool)
    framed = arr[r - 1 :] == CR
    xyz = _readings(arr, n)
    plausible = (np.abs(xyz) <= MAX_COUNTS).all(axis=0)
    cand = framed & plausible
    cand_p = _Padded(cand)
    link = cand & cand_p.shift(r)  # a and a + 7 are consecutive members of one chain
    step_change = np.where(link, np.abs(_Padded(xyz).shift(r) - xyz).sum(axis=0), 0)
    run, rough = _chains(cand, step_change)
    run_p, rough_p, link_p = _Padded(run), _Padded(rough), _Padded(link)
    rejected = np.zeros(n, dtype=bool)
    for d in (*range(1, r), *range(-r + 1, 0)):  # the other candidate o = c + d
        run_o, rough_o = run_p.shift(d), rough_p.shift(d)
        decisive = (run_o >= _SMOOTH_MIN_RUN) & (run >= _SMOOTH_MIN_RUN)
        # (+1 count: two perfectly constant chains are equally smooth)
        o_smoother = decisive & ((rough_o + 1.0) * ROUGHNESS_RATIO < rough + 1.0)
        c_smoother = decisive & ((rough + 1.0) * ROUGHNESS_RATIO < rough_o + 1.0)
        rejected |= cand_p.shift(d) & o_smoother
        if d < 0:  # c lies strictly between o and o + 7
            rejected |= link_p.shift(d) & (run_o > run) & ~c_smoother
    accepted = cand & ~rejected
    accepted_p = _Padded(accepted)
    beside = accepted_p.shift(-r) | accepted_p.shift(r)
    return accepted, run, framed & ~plausible & beside


def _binary_counts(frame: bytes) -> tuple[int, int, int]:
    x, y, z = _BIG_ENDIAN_XYZ.unpack_from(frame)
    return int(x), int(y), int(z)


AXES_NOTE = "HMR2300 X/Y/Z as marked on the device; mounting rotation to body FRD not applied"


class Hmr2300BinaryDecoder(FramedDecoder):
    """HMR2300 binary readings (see the module docstring for resynchronisation)."""

    protocol = "hmr2300-binary"

    def __init__(self, options: Mapping[str, str] | None = None) -> None:
        super().__init__(options)
        self.stream_meta["mag_axes"] = AXES_NOTE
        self._decided = 0  # buffer offsets below this are decided
        self._covered_end = 0  # end of the last emitted record (buffer offset, may be < 0)

    def _scan(self, buffer: bytes, final: bool) -> Scan:
        n = len(buffer)
        start = self._decided
        if not final and n - start < _LOOKAHEAD + _SCAN_BATCH:
            return Scan([], 0, 0, 0)
        stop = n if final else max(start, n - _LOOKAHEAD + 1)
        accepted, _, implausible = binary_accepted(buffer)
        self.stats.implausible += int(np.count_nonzero(implausible[start:stop]))
        frames: list[tuple[int, int]] = []
        covered = np.zeros(n, dtype=bool)
        covered[: max(0, self._covered_end)] = True
        for i in np.flatnonzero(accepted[start:stop]) + start:
            s = int(i)
            frames.append((s, BINARY_RECORD))
            covered[s : s + BINARY_RECORD] = True
            self._covered_end = s + BINARY_RECORD
        skipped = int(np.count_nonzero(~covered[start:stop]))
        truncated = final and 0 < n - max(self._covered_end, 0) < BINARY_RECORD
        consumed = n if final else max(0, stop - _HISTORY)
        self._decided = stop - consumed
        self._covered_end -= consumed
        return Scan(frames, 0, skipped, consumed, truncated)

    def _decode_frame(self, frame: bytes, t_ns: int) -> list[Record]:
        self.stats.count("HMR2300")
        return [_sample(t_ns, *_binary_counts(frame))]


# ------------------------------------------------------------------ ASCII


def _ascii_counts(match: re.Match[bytes]) -> tuple[int, int, int]:
    values = [
        int(g.replace(b",", b"").replace(b" ", b"").replace(b"+", b"")) for g in match.groups()
    ]
    return values[0], values[1], values[2]


class Hmr2300AsciiDecoder(FramedDecoder):
    """HMR2300 ASCII readings: the 27 bytes before each CR that match the layout."""

    protocol = "hmr2300-ascii"

    def __init__(self, options: Mapping[str, str] | None = None) -> None:
        super().__init__(options)
        self.stream_meta["mag_axes"] = AXES_NOTE

    def _scan(self, buffer: bytes, final: bool) -> Scan:
        frames: list[tuple[int, int]] = []
        covered, last_end = 0, 0
        for match in _ASCII_RE.finditer(buffer):
            last_end = match.end()
            if _plausible(*_ascii_counts(match)):
                frames.append((match.start(), ASCII_RECORD))
                covered += ASCII_RECORD
            else:
                self.stats.implausible += 1
        n = len(buffer)
        # Any reading still to come ends at a CR not yet received, so starts ≥ n - 27.
        consumed = n if final else max(last_end, n - (ASCII_RECORD - 1))
        tail = buffer[buffer.rfind(b"\r") + 1 :]
        truncated = final and 0 < len(tail) < ASCII_RECORD and set(tail) <= _ASCII_CHARS
        return Scan(frames, 0, consumed - covered, consumed, truncated)

    def _decode_frame(self, frame: bytes, t_ns: int) -> list[Record]:
        match = _ASCII_RE.fullmatch(frame)
        if match is None:  # cannot happen: _scan only passes matching frames
            self.stats.implausible += 1
            return []
        self.stats.count("HMR2300")
        return [_sample(t_ns, *_ascii_counts(match))]


# ------------------------------------------------------------------ encoders


def _counts(record: Record) -> tuple[int, int, int]:
    if not isinstance(record, MagSample):
        raise ValueError(f"the HMR2300 carries magnetometer samples, not {type(record).__name__}")
    values = (record.mag_x_t, record.mag_y_t, record.mag_z_t)
    if not all(abs(v) * COUNTS_PER_TESLA <= MAX_COUNTS + 0.5 for v in values):  # also NaN
        raise ValueError(f"field {values} T is beyond the HMR2300's ±2 gauss")
    x, y, z = (round(v * COUNTS_PER_TESLA) for v in values)
    return x, y, z


def encode_binary(record: Record) -> bytes:
    """One binary reading (7 bytes) of a ``MagSample``, quantised to counts."""
    return _BIG_ENDIAN_XYZ.pack(*_counts(record)) + b"\r"


def _ascii_axis(counts: int) -> bytes:
    sign = "-" if counts < 0 else " "
    return f"{sign}{abs(counts):>6,}  ".encode("ascii")


def encode_ascii(record: Record) -> bytes:
    """One ASCII reading (28 bytes) of a ``MagSample``, quantised to counts."""
    return b"".join(_ascii_axis(c) for c in _counts(record)) + b"\r"


def _has_cr_byte(*counts: int) -> bool:
    return CR in _BIG_ENDIAN_XYZ.pack(*counts)


def example_records(rng: random.Random, n: int) -> list[Record]:
    """``n`` readings around an Earth-like field (≈ 0.5 gauss), exact multiples of a count,
    now and then a strong one near full scale.

    No example has a data byte equal to 0x0D: an isolated binary reading with one can
    be lost after garbage (module docstring), and the generic robustness harness
    expects every isolated reading back. Such readings, which real data has (X of
    0.222-0.239 gauss), are exercised by this protocol's own tests.
    """
    out: list[Record] = []
    while len(out) < n:
        counts = [round(rng.gauss(mu, 1500.0)) for mu in (3300.0, -250.0, 6300.0)]
        if rng.random() < 0.1:
            counts = [rng.randint(-MAX_COUNTS, MAX_COUNTS) for _ in range(3)]
        x, y, z = (max(-MAX_COUNTS, min(MAX_COUNTS, c)) for c in counts)
        if not _has_cr_byte(x, y, z):
            out.append(_sample(0, x, y, z))
    return out


# ------------------------------------------------------------------ sniffing


def sniff_binary(head: bytes) -> float:
    """Fraction of ``head`` in plausible binary readings that chain at least three in a row
    (isolated CR-terminated 7-byte windows are common in other protocols' bytes)."""
    if not head:
        return 0.0
    accepted, run, _ = binary_accepted(head)
    good = int(np.count_nonzero(accepted & (run >= _SNIFF_MIN_RUN)))
    return min(1.0, good * BINARY_RECORD / len(head))


def sniff_ascii(head: bytes) -> float:
    """Fraction of ``head`` in ASCII readings (0 with fewer than two)."""
    return sniff_by_decoding(Hmr2300AsciiDecoder, head)


registry.register(
    ProtocolSpec(
        name="hmr2300-binary",
        decoder=Hmr2300BinaryDecoder,
        encode=encode_binary,
        example_records=example_records,
        sniff=sniff_binary,
        description="Honeywell HMR2300 magnetometer, binary readings (X, Y, Z int16 + CR)",
        sensors=("mag",),
        checksummed=False,
    )
)
registry.register(
    ProtocolSpec(
        name="hmr2300-ascii",
        decoder=Hmr2300AsciiDecoder,
        encode=encode_ascii,
        example_records=example_records,
        sniff=sniff_ascii,
        description="Honeywell HMR2300 magnetometer, ASCII readings (28 bytes + CR)",
        sensors=("mag",),
        checksummed=False,
    )
)
