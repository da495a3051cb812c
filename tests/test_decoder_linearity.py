"""Every registered decoder is linear in its input whatever the read boundaries (issue 18).

Two properties per protocol:

* the time per record stays flat as the stream grows, fed one byte per read, one
  record per read and random chunks per read: a ratio measured within one run (the
  per-record time at 8× the stream length against that at 1×), never an absolute
  time, so a slow or shared machine does not fail it while a quadratic scan (8× the
  per-record time at 8× the length) does;
* chunking never changes what is decoded: records (host time aside) and the port
  statistics are those of the whole stream fed in one read, garbage or not.
"""

from __future__ import annotations

import dataclasses
import gc
import random
import time
from collections.abc import Iterator, Sequence

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nav_tune.log import PortStats
from nav_tune.parsers import registry
from nav_tune.parsers.records import Record

PROTOCOLS = sorted(registry.protocols())
BASE_RECORDS = 40  # records in the 1× stream
GROWTH = 8  # the long stream is this many times longer
# A linear decoder's per-record time ratio is ~1; a quadratic one's is ~GROWTH. The
# bound leaves room for a shared machine's noise (the best of REPEATS runs is taken).
MAX_RATIO = 2.5
REPEATS = 3
# Another process can slow every repeat of one measurement (the machine is shared): a
# ratio over the bound is measured again, up to this many times in all. A quadratic
# decoder fails every attempt.
ATTEMPTS = 3


def _frames(name: str, n: int) -> list[bytes]:
    """``n`` frames of the protocol's own example records (a fixed seed)."""
    spec = registry.get(name)
    records = spec.example_records(random.Random(5), 16)
    return [spec.encode(records[i % len(records)]) for i in range(n)]


def _bytewise(frames: Sequence[bytes]) -> Iterator[bytes]:
    data = b"".join(frames)
    return (data[i : i + 1] for i in range(len(data)))


def _per_record(frames: Sequence[bytes]) -> Iterator[bytes]:
    return iter(frames)


def _random_chunks(frames: Sequence[bytes]) -> Iterator[bytes]:
    """Chunks of 1 to 2 × the mean frame length (a record in one to three reads)."""
    data = b"".join(frames)
    rng = random.Random(11)
    top = max(1, 2 * len(data) // len(frames))
    i = 0
    while i < len(data):
        k = rng.randint(1, top)
        yield data[i : i + k]
        i += k


CHUNKINGS = {"byte": _bytewise, "record": _per_record, "random": _random_chunks}


def _seconds_per_record(name: str, frames: Sequence[bytes], chunking: str) -> float:
    """Best of ``REPEATS`` decodes of ``frames`` chunked as ``chunking``, per decoded frame (s)."""
    chunks = list(CHUNKINGS[chunking](frames))
    best = float("inf")
    for _ in range(REPEATS):
        dec = registry.get(name).decoder()
        gc.disable()  # a collection landing in one run only would skew its ratio
        try:
            t0 = time.perf_counter()
            for t_ns, chunk in enumerate(chunks):
                dec.feed(chunk, t_ns)
            dec.finish()
            best = min(best, time.perf_counter() - t0)
        finally:
            gc.enable()
        assert dec.stats.frames >= len(frames), f"{name}: frames lost"
    return best / len(frames)


@pytest.mark.parametrize("chunking", sorted(CHUNKINGS))
@pytest.mark.parametrize("name", PROTOCOLS)
def test_time_per_record_stays_flat(name: str, chunking: str) -> None:
    short = _frames(name, BASE_RECORDS)
    long = _frames(name, BASE_RECORDS * GROWTH)
    _seconds_per_record(name, short, chunking)  # warm-up (imports, caches)
    ratios: list[float] = []
    while len(ratios) < ATTEMPTS and (not ratios or ratios[-1] > MAX_RATIO):
        base = _seconds_per_record(name, short, chunking)
        ratios.append(_seconds_per_record(name, long, chunking) / base)
    assert ratios[-1] <= MAX_RATIO, f"{name}, {chunking} per read: {ratios} per record at 8×"


# ------------------------------------------------------------------ chunking invariance


def _decode(name: str, chunks: Sequence[bytes]) -> tuple[list[Record], PortStats]:
    dec = registry.get(name).decoder()
    out: list[Record] = []
    for i, chunk in enumerate(chunks):
        out.extend(dec.feed(chunk, i))
    out.extend(dec.finish())
    return [dataclasses.replace(r, t_ns=0) for r in out], dec.stats


@pytest.mark.parametrize("name", PROTOCOLS)
@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**16),
    garbage=st.lists(st.binary(max_size=24), min_size=1, max_size=12),
    cuts=st.lists(st.integers(min_value=0, max_value=1 << 16), max_size=60),
)
def test_chunking_never_changes_the_output(
    name: str, seed: int, garbage: list[bytes], cuts: list[int]
) -> None:
    rng = random.Random(seed)
    frames = _frames(name, 24)
    rng.shuffle(frames)
    # Garbage between frames at random places (a corrupted stream), then random reads.
    pieces = list(frames)
    for g in garbage:
        pieces.insert(rng.randrange(len(pieces) + 1), g)
    data = b"".join(pieces)
    points = sorted({c % (len(data) + 1) for c in cuts})
    chunks = [data[a:b] for a, b in zip([0, *points], [*points, len(data)], strict=True)]
    assert _decode(name, chunks) == _decode(name, [data])
