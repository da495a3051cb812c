"""nav_tune's chunk-by-chunk MCAP message reader gives what mcap's indexed reader gives.

:meth:`McapFile.messages` reads an intact file's chunks in file order and splits each
chunk's records itself (:func:`nav_tune.mcapio.chunk_messages`). The reference here is
mcap's own ``SeekingReader.iter_messages(log_time_order=False)``, what nav_tune used
before: every message, every field, in the same order, on simulated captures (several
protocols and ports), the log ingest makes of one, the bundled sample capture, and
files written with each chunk compression; and ingesting through either gives the
same log, column for column.
"""

from __future__ import annotations

import random
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Message
from mcap.writer import CompressionType, Writer

from nav_tune import mcapio
from nav_tune.commands.simulate import simulate_capture
from nav_tune.log import Log
from nav_tune.logfile import save_log
from nav_tune.mcapio import McapFile
from nav_tune.parsers.ingest import ingest

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "examples" / "sample_capture.mcap"
SIMULATIONS = {
    "four_port": ("mission", {"radar.enabled": False}),
    "five_port": ("fig16", {}),
    "ascii_ubx": ("fig18", {"mag.protocol": "hmr2300-ascii", "gps.protocol": "ubx"}),
    "nmea_baro": ("aggressive", {"gps.protocol": "nmea", "baro.enabled": True}),
}


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = {"sample": SAMPLE}
    folder = tmp_path_factory.mktemp("read_order")
    for name, (scenario, settings) in SIMULATIONS.items():
        out[name] = folder / f"{name}.mcap"
        simulate_capture(scenario, out[name], duration_s=20.0, seed=7, settings=settings)
    out["log"] = folder / "log.mcap"
    save_log(ingest([out["four_port"]], progress=False), out["log"])
    return out


def _reference(path: Path, topics: list[str] | None = None) -> list[tuple[str, Message]]:
    with path.open("rb") as f:
        reader = make_reader(f, validate_crcs=True)
        return [
            (channel.topic, message)
            for _schema, channel, message in reader.iter_messages(
                topics=topics, log_time_order=False
            )
        ]


def _ours(path: Path, topics: list[str] | None = None) -> list[tuple[str, Message]]:
    return [(channel.topic, message) for channel, message in McapFile(path, "x").messages(topics)]


@pytest.mark.parametrize("name", ["sample", *SIMULATIONS, "log"])
def test_every_message_as_mcaps_indexed_reader_gives_it(files: dict[str, Path], name: str) -> None:
    want = _reference(files[name])
    assert len(want) > 100
    assert _ours(files[name]) == want
    topics = sorted({t for t, _ in want})
    for some in (topics[:1], topics[1::2]):
        assert _ours(files[name], some) == _reference(files[name], some)


def _ingested(path: Path) -> Log:
    return ingest([path], progress=False)


def _through_mcap(self: McapFile, topics: list[str] | None = None) -> Iterator[tuple[object, ...]]:
    """The reader nav_tune used before: mcap's indexed reader in file order."""
    with self.path.open("rb") as f:
        for _s, channel, message in make_reader(f, validate_crcs=True).iter_messages(
            topics=topics, log_time_order=False
        ):
            yield channel, message


@pytest.mark.parametrize("name", ["sample", *SIMULATIONS])
def test_ingest_gives_the_same_log(
    files: dict[str, Path], name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    ours = _ingested(files[name])
    monkeypatch.setattr(McapFile, "messages", _through_mcap)
    theirs = _ingested(files[name])
    assert list(ours.streams) == list(theirs.streams)
    for stream in ours:
        other = theirs[stream.name]
        assert stream.meta == other.meta
        assert list(stream.columns) == list(other.columns)
        for column, values in stream.columns.items():
            assert values.dtype == other.columns[column].dtype
            assert np.array_equal(values, other.columns[column], equal_nan=True), column
    assert ours.ports == theirs.ports
    assert ours.metadata == theirs.metadata and ours.vehicle == theirs.vehicle


@pytest.mark.parametrize("compression", [CompressionType.NONE, CompressionType.LZ4])
def test_other_chunk_compressions(tmp_path: Path, compression: CompressionType) -> None:
    path = tmp_path / "raw.mcap"
    rng = random.Random(3)
    with path.open("wb") as f:
        writer = Writer(f, chunk_size=2048, compression=compression)
        writer.start()
        ids = [
            writer.register_channel(topic=f"/raw/p{k}", message_encoding="raw", schema_id=0)
            for k in range(3)
        ]
        for t in range(600):
            data = bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 40)))
            writer.add_message(rng.choice(ids), log_time=t, publish_time=t + 1, data=data)
        writer.finish()
    want = _reference(path)
    assert len(want) == 600
    assert _ours(path) == want


def test_a_record_that_does_not_frame_is_damage() -> None:
    message = b"\x05" + (22 + 3).to_bytes(8, "little") + bytes(22) + b"abc"
    assert [m.data for m in mcapio.chunk_messages(message * 2)] == [b"abc", b"abc"]
    for bad in (
        message[:-1],
        message + b"\x05\x00",
        b"\x05" + (5).to_bytes(8, "little") + bytes(5),
    ):
        with pytest.raises(mcapio._DamageError):
            mcapio.chunk_messages(bad)
