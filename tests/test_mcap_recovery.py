"""Cut-off and damaged MCAP files: every intact chunk recovered, the loss reported once.

Each file nav_tune writes (a normalized log, the log `ingest` makes of the
sample capture, a raw capture) is cut at many offsets and has bits flipped in
its chunks. The expected message counts come from the intact file through
mcap's own readers (its chunk index and chunk records), not from
:mod:`nav_tune.mcapio`.
"""

from __future__ import annotations

import io
import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, DataEnd, Message
from mcap.stream_reader import StreamReader, breakup_chunk

from nav_tune import cli
from nav_tune.errors import FormatError
from nav_tune.log import KINDS, Log, Origin, Stream
from nav_tune.logfile import load_log, write_log
from nav_tune.mcapio import RECOVERY_RECORD
from nav_tune.parsers.capture import CaptureWriter, RawCapture
from nav_tune.parsers.ingest import ingest

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "examples" / "sample_capture.mcap"
SMALL_CHUNKS = 4096  # bytes: several chunks per test file
VEHICLE = {"gps_antenna_position_m": [0.1, -0.2, -0.5]}


@dataclass(frozen=True)
class ChunkInfo:
    """One chunk of an intact file: byte range, its messages' channels, channels it declares."""

    start: int
    end: int
    payload_start: int  # first byte of the compressed records
    message_channels: tuple[int, ...]
    declares: frozenset[int]


@dataclass(frozen=True)
class Written:
    kind: str  # "log" or "capture"
    data: bytes
    chunks: tuple[ChunkInfo, ...]
    data_end: int  # offset of the DataEnd record
    summary_start: int  # offset just past it
    vehicle: dict[str, object]  # the intact file's vehicle record, JSON-decoded
    vehicle_end: int  # offset just past that record

    @property
    def total(self) -> int:
        return sum(len(c.message_channels) for c in self.chunks)

    def whole_before(self, cut: int) -> int:
        """Messages whose chunk lies wholly before byte ``cut``."""
        return sum(len(c.message_channels) for c in self.chunks if c.end <= cut)

    def without_chunk(self, k: int) -> int:
        """Messages left when chunk ``k`` and the channel records it holds are lost."""
        lost = self.chunks[k].declares
        return sum(
            sum(1 for cid in c.message_channels if cid not in lost)
            for j, c in enumerate(self.chunks)
            if j != k
        )


def _layout(kind: str, data: bytes) -> Written:
    """Chunk layout of an intact file from mcap's indexed reader and chunk records."""
    f = io.BytesIO(data)
    summary = make_reader(f).get_summary()
    assert summary is not None
    chunks = []
    for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        f.seek(index.chunk_start_offset + 9)
        chunk = Chunk.read(ReadDataStream(f))
        records = breakup_chunk(chunk, validate_crc=True)
        start = index.chunk_start_offset
        chunks.append(
            ChunkInfo(
                start=start,
                end=start + index.chunk_length,
                payload_start=start + index.chunk_length - len(chunk.data),
                message_channels=tuple(r.channel_id for r in records if isinstance(r, Message)),
                declares=frozenset(r.id for r in records if isinstance(r, Channel)),
            )
        )
    (where,) = [m for m in summary.metadata_indexes if m.name == "vehicle"]
    f.seek(0)
    (record,) = [m for m in make_reader(f).iter_metadata() if m.name == "vehicle"]
    vehicle = {k: json.loads(v) for k, v in record.metadata.items()}
    f.seek(0)
    offset, data_end = 8, -1
    stream = StreamReader(f, emit_chunks=True)
    for record in stream.records:
        if isinstance(record, DataEnd):
            data_end = offset
            break
        offset = f.tell()
    summary_start = f.tell()
    return Written(
        kind, data, tuple(chunks), data_end, summary_start, vehicle, where.offset + where.length
    )


def _stream(kind: str, n: int, rng: np.random.Generator, name: str | None = None) -> Stream:
    cols: dict[str, np.ndarray] = {}
    for c in KINDS[kind]:
        if c.dtype == "int64":
            cols[c.name] = rng.integers(0, 1000, n)
        elif c.dtype == "bool":
            cols[c.name] = rng.random(n) > 0.5
        else:
            cols[c.name] = rng.normal(size=n)
    cols["t_ns"] = np.arange(n, dtype=np.int64) * 10_000_000
    return Stream(name or kind, cols, {"protocol": "test"})


def _small_log() -> Log:
    rng = np.random.default_rng(7)
    log = Log(origin=Origin(33.7, -84.4, 290.0), vehicle=dict(VEHICLE))
    for kind, n in (("imu", 400), ("gps_position", 60), ("mag", 150), ("sonar", 90)):
        log.add(_stream(kind, n, rng))
    log.metadata["simulation"] = {"seed": 4}
    return log


def _log_bytes(log: Log) -> bytes:
    out = io.BytesIO()
    write_log(log, out, chunk_size=SMALL_CHUNKS)
    return out.getvalue()


def _capture_bytes(tmp: Path) -> bytes:
    rng = np.random.default_rng(11)
    path = tmp / "capture.mcap"
    with CaptureWriter(path, vehicle=VEHICLE, chunk_size=2048) as cap:
        cap.add_port("gps", protocol="novatel-oem", sensor="gps")
        cap.add_port("imu", protocol="mavlink", sensor="imu")
        for i in range(600):
            port = "imu" if i % 3 else "gps"
            cap.write(port, i * 1_000_000, rng.integers(0, 256, 40, dtype=np.uint8).tobytes())
        cap.set_truth(_stream("truth", 50, rng))
        cap.add_record("simulation", {"seed": 1})
    return path.read_bytes()


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Written]:
    tmp = tmp_path_factory.mktemp("recovery")
    ingested = ingest([SAMPLE])
    files = {
        "small log": _layout("log", _log_bytes(_small_log())),
        "ingested log": _layout("log", _log_bytes(ingested)),
        "capture": _layout("capture", _capture_bytes(tmp)),
        "sample capture": _layout("capture", SAMPLE.read_bytes()),
    }
    for name, w in files.items():
        if name != "sample capture":
            assert len(w.chunks) >= 4, f"{name}: too few chunks to test recovery"
    return files


def _read(w: Written, path: Path) -> tuple[int, dict[str, object]]:
    """(messages recovered, vehicle facts) through the public readers of the file's kind."""
    if w.kind == "log":
        log = load_log(path)
        return sum(len(s) for s in log), log.vehicle
    cap = RawCapture(path)
    return sum(1 for _ in cap.chunks()) + sum(len(s) for s in cap.streams().values()), cap.vehicle


def _check_cut(w: Written, cut: int, path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path.write_bytes(w.data[:cut])
    want = w.whole_before(cut)
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        if want == 0:
            with pytest.raises(FormatError, match="not a readable MCAP file"):
                _read(w, path)
            return
        got, vehicle = _read(w, path)
    assert got == want, f"cut at {cut} of {len(w.data)}"
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    if cut == len(w.data):
        assert warnings == []
        return
    assert len(warnings) == 1, [r.getMessage() for r in warnings]
    text = warnings[0].getMessage()
    kind = "normalized log" if w.kind == "log" else "raw capture"
    assert f"file is cut short ({kind}): recovered {want:,} messages" in text
    if cut >= w.vehicle_end:  # metadata records are recovered wherever they lie
        assert vehicle == w.vehicle


def _sweep(w: Written) -> list[int]:
    """Every chunk boundary ±1, the data end, and ~40 evenly spaced offsets."""
    points = {8, 9, 20, w.data_end, w.data_end + 1, len(w.data) - 10, len(w.data)}
    for c in w.chunks:
        points |= {c.start - 1, c.start, c.start + 1, c.end - 1, c.end, c.end + 1}
    points |= {int(x) for x in np.linspace(8, len(w.data), 40)}
    return sorted(p for p in points if 8 <= p <= len(w.data))


@pytest.mark.parametrize("name", ["small log", "ingested log", "capture", "sample capture"])
def test_cut_sweep_recovers_every_whole_chunk(
    name: str, written: dict[str, Written], tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    w = written[name]
    for cut in _sweep(w):
        _check_cut(w, cut, tmp_path / "cut.mcap", caplog)


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(name=st.sampled_from(["small log", "capture"]), fraction=st.floats(0.0, 1.0))
def test_any_cut_recovers_every_whole_chunk(
    *,
    name: str,
    fraction: float,
    written: dict[str, Written],
    tmp_path: Path,
    caplog: pytest.LogCaptureFixture,
) -> None:
    w = written[name]
    cut = 8 + round(fraction * (len(w.data) - 8))
    _check_cut(w, cut, tmp_path / "any.mcap", caplog)


def _flipped(data: bytes, offset: int, bit: int) -> bytes:
    out = bytearray(data)
    out[offset] ^= 1 << bit
    return bytes(out)


def _read_damaged(
    w: Written, data: bytes, path: Path, caplog: pytest.LogCaptureFixture
) -> tuple[int, list[str]]:
    path.write_bytes(data)
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        got, _ = _read(w, path)
    return got, [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]


@pytest.mark.parametrize("name", ["small log", "capture"])
def test_flipped_payload_bit_loses_exactly_that_chunk(
    name: str, written: dict[str, Written], tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """The summary is intact: its channels stand in for those the chunk held."""
    w = written[name]
    for k, c in enumerate(w.chunks):
        middle = (c.payload_start + c.end) // 2
        got, warnings = _read_damaged(w, _flipped(w.data, middle, 3), tmp_path / "f.mcap", caplog)
        assert got == w.total - len(c.message_channels), f"chunk {k}"
        assert len(warnings) == 1 and "1 damaged chunk skipped" in warnings[0]
        assert f"recovered {got:,} messages" in warnings[0]


@pytest.mark.parametrize("name", ["small log", "capture"])
@pytest.mark.parametrize("where", ["payload", "length"])
def test_damaged_chunk_without_summary_resyncs(
    *,
    name: str,
    where: str,
    written: dict[str, Written],
    tmp_path: Path,
    caplog: pytest.LogCaptureFixture,
) -> None:
    """Summary cut off, one chunk damaged: reading resumes after it (by its length, or, when
    its length field is broken, by scanning for the next record); the channels it declared
    are lost with it."""
    w = written[name]
    data = w.data[: w.data_end]
    for k in range(1, len(w.chunks) - 1):
        c = w.chunks[k]
        offset, bit = (
            ((c.payload_start + c.end) // 2, 5) if where == "payload" else (c.start + 8, 6)
        )
        got, warnings = _read_damaged(w, _flipped(data, offset, bit), tmp_path / "r.mcap", caplog)
        assert got == w.without_chunk(k), f"chunk {k}"
        assert len(warnings) == 1 and "1 damaged chunk skipped" in warnings[0], warnings


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    name=st.sampled_from(["small log", "capture"]),
    which=st.integers(0, 10_000),
    offset=st.integers(0, 1 << 20),
    bit=st.integers(0, 7),
)
def test_any_bit_flip_in_a_chunk(
    *,
    name: str,
    which: int,
    offset: int,
    bit: int,
    written: dict[str, Written],
    tmp_path: Path,
    caplog: pytest.LogCaptureFixture,
) -> None:
    """A flip anywhere in a chunk record loses that chunk or (in its time fields) nothing."""
    w = written[name]
    c = w.chunks[which % len(w.chunks)]
    at = c.start + offset % (c.end - c.start)
    got, warnings = _read_damaged(w, _flipped(w.data, at, bit), tmp_path / "h.mcap", caplog)
    assert got in (w.total, w.total - len(c.message_channels))
    assert len(warnings) == (0 if got == w.total else 1)


def test_every_chunk_header_field_flip_is_survived(
    written: dict[str, Written], tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """Each byte of a chunk's opcode, lengths, times, CRC, compression name and its zstd
    frame header (≤ 18 bytes), flipped low and high: that chunk is lost or nothing is,
    never a crash (hypothesis found a records-length flip that made mcap's indexed reader
    allocate a terabyte, and a frame-header flip its decompressor refused)."""
    w = written["small log"]
    c = w.chunks[0]
    for at in range(c.start, c.payload_start + 18):
        for bit in (0, 6):
            got, warnings = _read_damaged(w, _flipped(w.data, at, bit), tmp_path / "f.mcap", caplog)
            assert got in (w.total, w.total - len(c.message_channels)), (at - c.start, bit)
            assert len(warnings) == (0 if got == w.total else 1), (at - c.start, bit)


@pytest.mark.parametrize("size", [8, 20])
def test_nothing_readable_is_one_error(size: int, tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    path.write_bytes(SAMPLE.read_bytes()[:size])
    with pytest.raises(FormatError) as err:
        load_log(path)
    assert str(err.value) == (
        f"{path}: not a readable MCAP file (cut off after {size} bytes: no complete record)"
    )


def test_cli_info_on_a_cut_capture_warns_once_and_exits_0(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "cut.mcap"
    data = SAMPLE.read_bytes()
    path.write_bytes(data[:-10])
    with caplog.at_level(logging.WARNING):
        assert cli.main(["info", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    w = _layout("capture", data)
    assert warnings == [
        f"{path}: file is cut short (raw capture): recovered {w.total:,} messages; "
        f"{len(data) - 10 - w.summary_start:,} bytes unreadable from offset "
        f"{w.summary_start:,}; no message lost (summary section cut off)"
    ]
    recovery = out["recovery"]["cut.mcap"]
    assert recovery["kind"] == "raw capture" and recovery["messages"] == w.total
    assert recovery["cut"] and recovery["summary_lost"] and recovery["missing_from_s"] is None
    assert sum(s["count"] for s in out["streams"].values()) > 0


def test_cli_ingest_and_replay_inputs_of_a_cut_log(
    written: dict[str, Written], tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    w = written["ingested log"]
    cut = w.chunks[len(w.chunks) // 2].end + 5
    path = tmp_path / "cut_log.mcap"
    path.write_bytes(w.data[:cut])
    out = tmp_path / "again.mcap"
    with caplog.at_level(logging.WARNING):
        assert cli.main(["ingest", str(path), "-o", str(out), "-q"]) == 0
    again = load_log(out)
    assert sum(len(s) for s in again) == w.whole_before(cut)
    assert again.metadata[RECOVERY_RECORD]["cut_log.mcap"]["messages"] == w.whole_before(cut)


@pytest.mark.parametrize("size", [8, 20, 100])
def test_cli_nothing_readable_exits_2_in_one_line(
    size: int, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "x.mcap"
    path.write_bytes(SAMPLE.read_bytes()[:size])
    assert cli.main(["info", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"not a readable MCAP file (cut off after {size} bytes" in err
    assert "normalized log" not in err
