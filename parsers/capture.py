"""Raw-capture MCAP files (DESIGN.md's raw-capture profile): read and write.

One channel per serial port, topic ``/raw/<port>``, ``message_encoding``
``raw``, schema id 0; channel metadata ``protocol``, ``sensor`` and optional
``device``, ``baud`` (plus protocol options such as ``range_unit``); each
message is the bytes one read of the port returned, with ``log_time`` =
``publish_time`` = host time (ns) of that read. Vehicle facts go in the
metadata record ``vehicle``; a simulated capture adds the ``/truth`` channel
(nav_tune stream rows, as in a normalized log) and the ``simulation`` record.

Reading goes through :mod:`nav_tune.mcapio`: a cut-off or damaged capture gives
the reads of every intact chunk and one warning (:attr:`RawCapture.recovery`).
"""

from __future__ import annotations

import contextlib
import json
import sys
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Any

from mcap.writer import Writer

from nav_tune import __version__
from nav_tune.atomic import GrowingOutput, atomic_output
from nav_tune.log import Stream
from nav_tune.logfile import CHUNK_SIZE, StreamChannelWriter, read_stream_channels
from nav_tune.mcapio import McapFile, Recovery, probe_channels

RAW_PREFIX = "/raw/"
TRUTH_TOPIC = "/truth"
KIND = "raw capture"  # what messages call the file


@dataclass(frozen=True)
class Port:
    """One recorded serial port: its name (topic without ``/raw/``) and channel metadata."""

    name: str
    metadata: dict[str, str]

    @property
    def protocol(self) -> str:
        return self.metadata.get("protocol", "")

    @property
    def topic(self) -> str:
        return RAW_PREFIX + self.name


def _vehicle_value(text: str) -> Any:
    """Vehicle facts are JSON text when nav_tune wrote them; other recorders may write plain strings."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


class RawCapture:
    """Read access to a raw-capture MCAP file (intact, or what of it is intact)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file = McapFile(path, KIND)
        self.ports = [
            Port(ch.topic[len(RAW_PREFIX) :], dict(ch.metadata))
            for ch in sorted(self._file.channels.values(), key=lambda c: c.id)
            if ch.topic.startswith(RAW_PREFIX)
        ]
        records = {m.name: dict(m.metadata) for m in self._file.metadata}
        self.vehicle: dict[str, Any] = {
            k: _vehicle_value(v) for k, v in records.get("vehicle", {}).items()
        }
        self.metadata: dict[str, dict[str, Any]] = {
            name: {k: _vehicle_value(v) for k, v in values.items()}
            for name, values in records.items()
            if name != "vehicle"
        }

    @property
    def recovery(self) -> Recovery | None:
        """What reading a cut-off or damaged capture lost; None for an intact one."""
        return self._file.recovery

    def chunks(self) -> Iterator[tuple[Port, int, bytes]]:
        """(port, host time ns, bytes) of every read, in file order.

        File order is each port's byte order as the recorder wrote its reads; a port's
        frames are reassembled from it. (A merge of all ports into log-time order is
        not needed for that and cost a fifth of the sample capture's decode time.)
        """
        by_topic = {p.topic: p for p in self.ports}
        for channel, message in self._file.messages(topics=list(by_topic)):
            yield by_topic[channel.topic], message.log_time, message.data

    def streams(self) -> dict[str, Stream]:
        """The nav_tune stream channels (``/truth`` of a simulated capture) by stream name."""
        return read_stream_channels(self._file)


def is_raw_capture(path: Path) -> bool:
    """True when ``path`` is an MCAP file with at least one ``/raw/`` channel.

    Decided from the channels that can be read, so a cut-off capture is one too.
    """
    return any(c.topic.startswith(RAW_PREFIX) for c in probe_channels(path).values())


class CaptureWriter:
    """Write a raw-capture MCAP. Use as a context manager::

    with CaptureWriter(path) as cap:
        cap.add_port("gps", protocol="novatel-oem", sensor="gps", baud="115200")
        cap.write("gps", t_ns, chunk)

    By default the file appears only when the block completes (atomically, the
    metadata records at the end). With ``live=True`` (a recording from live ports)
    the file must survive its writer being killed: it is published as soon as its
    head (header and ``vehicle`` record) is written, metadata records go out when
    they are added, and :meth:`flush` closes the chunk in progress and syncs it to
    disk, so a cut-off file holds every read up to the last flush
    (:class:`~nav_tune.atomic.GrowingOutput`). A live file is kept whatever
    ends the block; it is finished with its summary unless the disk failed.
    """

    def __init__(
        self,
        path: Path,
        vehicle: Mapping[str, Any] | None = None,
        *,
        chunk_size: int = CHUNK_SIZE,
        live: bool = False,
    ) -> None:
        """``chunk_size``: bytes of records per MCAP chunk, what a damaged file loses at most."""
        self.path = path
        self.chunk_size = chunk_size
        self.live = live
        self.vehicle = dict(vehicle or {})
        self._channels: dict[str, int] = {}
        self._records: dict[str, dict[str, Any]] = {}
        self._truth: Stream | None = None
        self._cm: Any = None
        self._growing: GrowingOutput | None = None
        self._file: IO[bytes] | None = None
        self._writer: Writer | None = None

    def __enter__(self) -> CaptureWriter:
        if self.live:
            self._growing = GrowingOutput(self.path)
            self._file = self._growing.file
        else:
            self._cm = atomic_output(self.path)
            self._file = self._cm.__enter__()
        try:
            self._writer = Writer(self._file, chunk_size=self.chunk_size, enable_crcs=True)
            self._writer.start(profile="", library=f"nav_tune {__version__}")
            if self._growing is not None:
                self._add_metadata("vehicle", self.vehicle)
                self._growing.publish()
        except BaseException:
            self._abandon(*sys.exc_info())
            raise
        return self

    def add_port(self, name: str, protocol: str, sensor: str, **metadata: str) -> None:
        """Declare a port; ``metadata`` adds channel metadata (``device``, ``baud``, ``range_unit``…)."""
        assert self._writer is not None, "use CaptureWriter as a context manager"
        if name in self._channels:
            raise ValueError(f"port {name!r} added twice")
        md = {"protocol": protocol, "sensor": sensor, **{k: str(v) for k, v in metadata.items()}}
        self._channels[name] = self._writer.register_channel(
            topic=RAW_PREFIX + name, message_encoding="raw", schema_id=0, metadata=md
        )

    def write(self, port: str, t_ns: int, data: bytes) -> None:
        """Record one read of ``port`` that returned ``data`` at host time ``t_ns``."""
        assert self._writer is not None
        self._writer.add_message(self._channels[port], log_time=t_ns, publish_time=t_ns, data=data)

    def flush(self) -> None:
        """Close the chunk in progress and sync the file to disk (a live capture's
        promise: a reader of the file cut after this finds every read written so far).
        Raises OSError when the disk refuses (full, removed)."""
        assert self._writer is not None
        self._writer.flush()
        if self._growing is not None:
            self._growing.sync()

    def set_truth(self, truth: Stream) -> None:
        """The true state of a simulated flight (a ``truth`` stream), written as ``/truth``."""
        if truth.kind != "truth":
            raise ValueError("the /truth channel takes a 'truth' stream")
        self._truth = truth

    def add_record(self, name: str, values: Mapping[str, Any]) -> None:
        """A metadata record (e.g. ``simulation``), values JSON-encoded; a live capture
        writes it at once, so that it survives the recording being cut off."""
        if self._growing is not None:
            self._add_metadata(name, values)
        else:
            self._records[name] = dict(values)

    def _add_metadata(self, name: str, values: Mapping[str, Any]) -> None:
        assert self._writer is not None
        self._writer.add_metadata(name, {k: json.dumps(v) for k, v in values.items()})

    def _finish(self) -> None:
        assert self._writer is not None
        if self._growing is None:
            self._add_metadata("vehicle", self.vehicle)
        for name, values in self._records.items():
            self._add_metadata(name, values)
        if self._truth is not None:
            StreamChannelWriter(self._writer).write(self._truth, topic=TRUTH_TOPIC)
        self._writer.finish()
        if self._growing is not None:
            self._growing.sync()

    def _abandon(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        """End after an error: an atomic file is dropped; a live one is kept, finished
        when the error was not the disk's (after a failed write the file ends in a
        partial record that a summary must not follow)."""
        if self._growing is None:
            self._cm.__exit__(exc_type, exc, tb)
            return
        if self._writer is not None and not isinstance(exc, OSError):
            with contextlib.suppress(OSError):
                self._finish()
        self._growing.close()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is not None:
            self._abandon(exc_type, exc, tb)
            return
        try:
            self._finish()
        except BaseException:
            self._abandon(*sys.exc_info())
            raise
        if self._growing is not None:
            self._growing.close()
        else:
            self._cm.__exit__(None, None, None)
