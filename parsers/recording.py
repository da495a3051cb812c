"""Record live ports into raw-capture MCAP files (``nav-tune record``).

Threads, so that nothing waits on anything slower than itself:

* one reader per port (:func:`_read_port`) stamps each read with the host clock the
  moment it returns and queues it, twice: for the writer and for the monitor;
* one writer (:class:`_Writer`), the only thread that touches the disk: a slow or full
  disk never delays a read (the queue takes up the slack, up to a bound: see below);
* one monitor (:class:`_Monitor`) feeds every read to the decoder the port's protocol
  registers, for the live status (bytes, frames, CRC errors, rate): decoding never
  delays the writer either;
* the caller's thread waits for the end (``duration_s``, ``stop`` set by a signal
  handler, or the disk failing) and draws the status.

What survives what: the file is a :class:`~nav_tune.parsers.capture.CaptureWriter` in
live mode (published at once, only appended to) and the writer closes a chunk and syncs
it at least every :data:`FLUSH_S`, so a recording killed at any moment (SIGKILL, power
loss) keeps every read up to the last flush, which :mod:`nav_tune.mcapio` reads back. A
clean stop writes the summary. A port that goes away is a warning, reopened each
:data:`REOPEN_S` until it is back, and the others go on;
a disk that refuses a write ends the recording with an error, the file so far kept.

Memory is bounded: each queue (:class:`ReadQueue`) holds at most :data:`QUEUE_BYTES`
(the writer's; about 12 minutes of a 921600-baud port) or :data:`MONITOR_QUEUE_BYTES`
(the monitor's) of reads. Policy when a queue is full (a disk stalled that long): the
new read is dropped from that queue — never one already queued, so what reaches the file
is every read up to the stall and every read after it, each intact — counted per port
(``dropped_reads``/``dropped_bytes`` in the summary and the status) and warned about
once when the dropping starts and once when it ends. The reader is never blocked:
blocking it would leave the bytes in the serial driver's buffer (a few KiB, full within
milliseconds at a high baud rate), lost there without a count. Reads dropped only from
the monitor's queue are still recorded; the live status then undercounts.

Host time: ``time.time_ns()`` (UTC) is paired with ``time.monotonic_ns()`` once, at the
start (:class:`HostClock`, kept in the ``recording`` record); each read is stamped UTC at
start + monotonic time since, so a clock step during the flight (NTP) bends no interval.
"""

from __future__ import annotations

import collections
import dataclasses
import datetime
import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from nav_tune import __version__
from nav_tune.errors import NavTuneError
from nav_tune.log import PortStats
from nav_tune.parsers import registry
from nav_tune.parsers.base import Decoder
from nav_tune.parsers.capture import CaptureWriter
from nav_tune.parsers.ports import PortLostError, RecordPort, Source, open_source

log_ = logging.getLogger(__name__)

FLUSH_S = 1.0  # s: the longest a read waits in memory before it is in a synced chunk
POLL_S = 0.2  # s: how long a reader waits for data before it looks at the stop flag
REOPEN_S = 1.0  # s between two tries to open a port that went away
DRAIN_S = 0.5  # s: at most this long, at a stop, to take what the ports already hold
RECORD = "recording"  # metadata record: the host clock pairing, ports, part number
_NS = 1_000_000_000

QUEUE_BYTES = 64 << 20  # bytes of reads the writer's queue holds at most
MONITOR_QUEUE_BYTES = 16 << 20  # bytes of reads the monitor's queue holds at most

Read = tuple[str, int, bytes]  # (port name, host time ns, bytes of one read)


class ReadQueue:
    """A FIFO of reads holding at most ``limit_bytes`` of data (see the module docstring
    for the policy): :meth:`put` drops, counts and warns about a read that does not fit;
    :meth:`end` queues the end mark, always accepted. ``name`` says whose queue it is in
    the warnings."""

    def __init__(self, limit_bytes: int, name: str) -> None:
        self.limit_bytes, self.name = limit_bytes, name
        self.dropped: dict[str, list[int]] = {}  # port → [reads, bytes] dropped
        self._items: collections.deque[Read | None] = collections.deque()
        self._bytes = 0
        self._dropping: dict[str, int] = {}  # port → reads dropped in the current overflow
        self._ready = threading.Condition()

    @property
    def queued_bytes(self) -> int:
        """Bytes of reads waiting in the queue now."""
        with self._ready:
            return self._bytes

    def put(self, item: Read) -> bool:
        """Queue a read; False (the read dropped and counted) when it does not fit."""
        port, _, data = item
        with self._ready:
            if self._bytes + len(data) > self.limit_bytes:
                counts = self.dropped.setdefault(port, [0, 0])
                counts[0] += 1
                counts[1] += len(data)
                if port not in self._dropping:
                    log_.warning(
                        "port %s: the %s is %d MiB behind: dropping reads until it catches up",
                        port, self.name, self.limit_bytes >> 20,
                    )  # fmt: skip
                self._dropping[port] = self._dropping.get(port, 0) + 1
                return False
            if port in self._dropping:
                log_.warning(
                    "port %s: the %s caught up; %d reads were dropped",
                    port, self.name, self._dropping.pop(port),
                )  # fmt: skip
            self._items.append(item)
            self._bytes += len(data)
            self._ready.notify()
            return True

    def end(self) -> None:
        """Queue the end mark (after every read already queued)."""
        with self._ready:
            self._items.append(None)
            self._ready.notify()

    def get(self, timeout: float | None = None) -> Read | None:
        """The oldest read, or None for the end mark; :class:`queue.Empty` when nothing
        came within ``timeout`` s (None: wait as long as it takes)."""
        with self._ready:
            if not self._ready.wait_for(lambda: bool(self._items), timeout):
                raise queue.Empty
            item = self._items.popleft()
            if item is not None:
                self._bytes -= len(item[2])
            return item

    def dropped_counts(self, port: str) -> tuple[int, int]:
        """(reads, bytes) of ``port`` dropped so far."""
        with self._ready:
            reads, size = self.dropped.get(port, (0, 0))
            return reads, size


@dataclass(frozen=True)
class HostClock:
    """The host clock of a recording: UTC ``utc_ns`` at monotonic time ``monotonic_ns``."""

    utc_ns: int
    monotonic_ns: int

    @classmethod
    def start(cls) -> HostClock:
        """Pair the two clocks: of a few tries, the one read closest together (the pairing
        is then good to the time between two clock reads, about a microsecond)."""
        best: tuple[int, int, int] | None = None
        for _ in range(5):
            before = time.monotonic_ns()
            utc = time.time_ns()
            gap = time.monotonic_ns() - before
            if best is None or gap < best[0]:
                best = (gap, utc, before + gap // 2)
        assert best is not None
        return cls(best[1], best[2])

    def now_ns(self) -> int:
        """UTC now in ns, as the monotonic clock counts it since the pairing."""
        return self.utc_ns + time.monotonic_ns() - self.monotonic_ns

    def as_dict(self) -> dict[str, Any]:
        return {
            "utc_ns": self.utc_ns,
            "monotonic_ns": self.monotonic_ns,
            "utc": _iso(self.utc_ns),
            "rule": "log_time = utc_ns + (monotonic clock when the read returned - monotonic_ns)",
        }


def _iso(t_ns: int) -> str:
    return datetime.datetime.fromtimestamp(t_ns / _NS, datetime.timezone.utc).isoformat()


def part_path(output: Path, part: int) -> Path:
    """File ``part`` (from 1) of a recording split into several: ``flight-001.mcap``…"""
    return output.with_name(f"{output.stem}-{part:03d}{output.suffix}")


# ------------------------------------------------------------------ the writer


class _Writer(threading.Thread):
    """Takes queued reads into the capture file(s): flushes at least every
    :data:`FLUSH_S`, rotates to a new file each ``split_ns`` of host time."""

    def __init__(
        self,
        output: Path,
        ports: list[RecordPort],
        *,
        vehicle: Mapping[str, Any],
        clock: HostClock,
        split_ns: int | None,
        stop: threading.Event,
        queue_bytes: int = QUEUE_BYTES,
    ) -> None:
        super().__init__(name="nav-tune record writer", daemon=True)
        self.output, self.ports, self.vehicle = output, ports, dict(vehicle)
        self.clock, self.split_ns, self.stop = clock, split_ns, stop
        self.queue = ReadQueue(queue_bytes, "writer")
        self.files: list[Path] = []
        self.reads = dict.fromkeys((p.name for p in ports), 0)
        self.error: str | None = None  # why the disk refused, when it did
        self.synced_until_ns: int | None = None  # host time of the last read on disk
        self._cap: CaptureWriter | None = None
        self._boundary: int | None = None
        self._last_ns: int | None = None
        self._part_reads = 0  # reads in the current file
        self._ended = False  # the end of the queue was taken

    def open_first(self) -> None:
        """Open the first file (before any thread starts: a bad output fails at once)."""
        self._open(1)
        if self.split_ns is not None:
            self._boundary = self.clock.utc_ns + self.split_ns

    def _open(self, part: int) -> None:
        path = self.output if self.split_ns is None else part_path(self.output, part)
        cap = CaptureWriter(path, self.vehicle, live=True)
        cap.__enter__()
        try:
            cap.add_record(RECORD, self._record(part))
            for p in self.ports:
                md = p.metadata()
                cap.add_port(p.name, protocol=md.pop("protocol"), sensor=md.pop("sensor"), **md)
        except BaseException as exc:
            cap.__exit__(type(exc), exc, exc.__traceback__)
            raise
        self._cap = cap
        self._part_reads = 0  # reads in this file
        self.files.append(path)

    def _record(self, part: int) -> dict[str, Any]:
        return {
            "recorder": f"nav_tune {__version__}",
            "clock": self.clock.as_dict(),
            "ports": {p.name: p.spec for p in self.ports},
            "part": part,
            "split_s": None if self.split_ns is None else self.split_ns / _NS,
            "flush_s": FLUSH_S,
        }

    def run(self) -> None:
        try:
            self._loop()
        except (OSError, NavTuneError) as exc:  # the disk refused (full, removed, a size limit)
            self.error = (exc.strerror or str(exc)) if isinstance(exc, OSError) else str(exc)
            self.stop.set()
            self._close(exc if isinstance(exc, OSError) else OSError(str(exc)))
            while not self._ended:  # take reads off the queue until the stop
                self._ended = self.queue.get() is None

    def _loop(self) -> None:
        next_flush = time.monotonic() + FLUSH_S
        while True:
            try:
                item = self.queue.get(timeout=max(next_flush - time.monotonic(), 0.0))
            except queue.Empty:
                pass  # nothing came: only flush
            else:
                if item is None:
                    self._ended = True
                    break
                self._write(*item)
            if time.monotonic() >= next_flush:
                self._flush()
                next_flush = time.monotonic() + FLUSH_S
        self._close()

    def _write(self, port: str, t_ns: int, data: bytes) -> None:
        if self._boundary is not None and t_ns >= self._boundary:
            self._rotate(t_ns)
        assert self._cap is not None
        self._cap.write(port, t_ns, data)
        self.reads[port] += 1
        self._part_reads += 1
        self._last_ns = t_ns

    def _rotate(self, t_ns: int) -> None:
        """Past a boundary of the host-time grid (start + k × split): close this file and
        open the next, the read at ``t_ns`` the new file's first, so every read is in
        exactly one file and none is lost between two. Rotation happens on a read, and
        only out of a file that holds reads: a silent period (no port sent anything for
        one or more parts' time) makes no empty part; its reads, when they come, start
        the next part (or go on in the current one if it has none yet). The boundary
        moves to the next grid line after ``t_ns``."""
        assert self._boundary is not None and self.split_ns is not None
        if self._part_reads:
            self._close()
            self._open(len(self.files) + 1)
        periods = (t_ns - self._boundary) // self.split_ns + 1
        self._boundary += periods * self.split_ns

    def _flush(self) -> None:
        assert self._cap is not None
        self._cap.flush()
        self.synced_until_ns = self._last_ns

    def _close(self, error: OSError | None = None) -> None:
        """Finish the current file; after a disk ``error`` only close it as it is (it may
        end in a partial record, which a summary must not follow)."""
        cap, self._cap = self._cap, None
        if cap is None:
            return
        if error is None:
            cap.__exit__(None, None, None)
            self.synced_until_ns = self._last_ns
        else:
            cap.__exit__(type(error), error, error.__traceback__)


# ------------------------------------------------------------------ the monitor


@dataclass(frozen=True)
class PortStatus:
    """A port's counts so far: ``reads``; the decoder's ``stats``; ``lost``: why the port
    went away (None while it is there); ``dropped_reads``/``dropped_bytes``: reads the
    writer's full queue dropped (see the module docstring)."""

    name: str
    reads: int
    stats: PortStats
    lost: str | None
    dropped_reads: int = 0
    dropped_bytes: int = 0


class _Monitor(threading.Thread):
    """Decodes a copy of every read with the port's registered decoder, for the status."""

    def __init__(self, ports: list[RecordPort], queue_bytes: int = MONITOR_QUEUE_BYTES) -> None:
        super().__init__(name="nav-tune record monitor", daemon=True)
        self.queue = ReadQueue(queue_bytes, "live status decoder")
        self.decoders: dict[str, Decoder] = {
            p.name: registry.get(p.protocol).decoder(p.metadata()) for p in ports
        }
        self.reads = dict.fromkeys(self.decoders, 0)
        self._lock = threading.Lock()

    def run(self) -> None:
        while (item := self.queue.get()) is not None:
            name, t_ns, data = item
            with self._lock:
                self.decoders[name].feed(data, t_ns)  # records not kept: only the counts
                self.reads[name] += 1
        with self._lock:
            for decoder in self.decoders.values():
                decoder.finish()

    def snapshot(self, lost: Mapping[str, str | None]) -> list[PortStatus]:
        """Every port's counts so far, with why it is gone (``lost``) where it is."""
        with self._lock:
            return [
                PortStatus(
                    n,
                    self.reads[n],
                    dataclasses.replace(d.stats, messages=dict(d.stats.messages)),
                    lost.get(n),
                )
                for n, d in self.decoders.items()
            ]


# ------------------------------------------------------------------ readers


@dataclass
class Outage:
    """A time a port was gone: from ``at_s`` (s after the start; ``reason``) to ``back_s``
    (None while it is still gone)."""

    at_s: float
    reason: str
    back_s: float | None = None

    def as_dict(self) -> dict[str, Any]:
        return {"at_s": self.at_s, "reason": self.reason, "back_s": self.back_s}


class _Reader:
    """Reads one port until the stop, then takes what the port already holds. A port
    that goes away (unplugged, the server gone) is warned about once and reopened every
    :data:`REOPEN_S` until it is back: a USB adapter re-plugged mid-flight, a receiver
    that rebooted, records on."""

    def __init__(
        self,
        port: RecordPort,
        source: Source,
        *,
        clock: HostClock,
        queues: tuple[ReadQueue, ...],
        stop: threading.Event,
    ) -> None:
        self.port, self.clock, self.queues, self.stop = port, clock, queues, stop
        self.outages: list[Outage] = []  # appended to by this reader's thread only
        self._source: Source | None = source

    @property
    def lost(self) -> str | None:
        """Why the port is gone now (None while it is there)."""
        last = self.outages[-1] if self.outages else None
        return last.reason if last is not None and last.back_s is None else None

    def _put(self, data: bytes) -> None:
        item = (self.port.name, self.clock.now_ns(), data)  # stamped first: the read returned
        for q in self.queues:
            q.put(item)

    def _elapsed_s(self) -> float:
        return (self.clock.now_ns() - self.clock.utc_ns) / _NS

    def run(self) -> None:
        try:
            while self._source is not None:
                try:
                    self._read(self._source)
                    return
                except PortLostError as exc:
                    self._source.close()
                    self._source = None
                    self._lose(str(exc))
                    self._source = self._reopen()
        finally:
            if self._source is not None:
                self._source.close()

    def _read(self, source: Source) -> None:
        while not self.stop.is_set():
            if data := source.read(POLL_S):
                self._put(data)
        deadline = time.monotonic() + DRAIN_S
        while time.monotonic() < deadline and (data := source.read(0.0)):
            self._put(data)

    def _lose(self, reason: str) -> None:
        outage = Outage(round(self._elapsed_s(), 3), reason)
        self.outages.append(outage)
        log_.warning(
            "port %s: lost at t = %.1f s: %s; reopening it every %g s, the other ports go on",
            self.port.name, outage.at_s, reason, REOPEN_S,
        )  # fmt: skip

    def _reopen(self) -> Source | None:
        """The port opened again, or None when the recording stopped first."""
        while not self.stop.wait(REOPEN_S):
            try:
                source = open_source(self.port.endpoint)
            except NavTuneError:
                continue  # not back yet
            outage = self.outages[-1]
            outage.back_s = round(self._elapsed_s(), 3)
            log_.warning(
                "port %s: back at t = %.1f s, after %.1f s gone",
                self.port.name, outage.back_s, outage.back_s - outage.at_s,
            )  # fmt: skip
            return source
        return None


def open_sources(ports: list[RecordPort]) -> dict[str, Source]:
    """Open every port, or none (a port that cannot be opened is a one-line error)."""
    sources: dict[str, Source] = {}
    try:
        for p in ports:
            try:
                sources[p.name] = open_source(p.endpoint)
            except NavTuneError as exc:
                raise NavTuneError(f"port {p.name}: {exc}") from None
    except BaseException:
        for s in sources.values():
            s.close()
        raise
    return sources


# ------------------------------------------------------------------ the recording


Status = Callable[[list[PortStatus], float], None]  # (ports, seconds recorded)


@dataclass
class _Run:
    """The threads of one recording."""

    ports: list[RecordPort]
    clock: HostClock
    writer: _Writer
    monitor: _Monitor
    readers: list[_Reader]
    threads: list[threading.Thread]
    stop: threading.Event

    def elapsed_s(self) -> float:
        return (self.clock.now_ns() - self.clock.utc_ns) / _NS

    def snapshot(self) -> list[PortStatus]:
        ports = self.monitor.snapshot({r.port.name: r.lost for r in self.readers})
        out = []
        for p in ports:
            reads, size = self.writer.queue.dropped_counts(p.name)
            out.append(dataclasses.replace(p, dropped_reads=reads, dropped_bytes=size))
        return out

    def wait(self, duration_s: float | None, status: Status | None, period_s: float) -> str:
        """Wait for the end; why it came ("duration", "stopped" or "disk"). A port that
        went away does not end it, even the last: its reader waits for it to come back."""
        next_status = 0.0
        while True:
            if self.writer.error is not None:
                return "disk"
            if self.stop.is_set():
                return "stopped"
            elapsed = self.elapsed_s()
            if duration_s is not None and elapsed >= duration_s:
                return "duration"
            if status is not None and elapsed >= next_status:
                status(self.snapshot(), elapsed)
                next_status = elapsed + period_s
            left = POLL_S if duration_s is None else min(POLL_S, duration_s - elapsed)
            self.stop.wait(max(left, 0.0))

    def end(self) -> None:
        """Stop the readers, let the writer and the monitor take everything queued."""
        self.stop.set()
        for t in self.threads:
            t.join()
        self.writer.queue.end()
        self.monitor.queue.end()
        self.writer.join()
        self.monitor.join()


def record(
    ports: list[RecordPort],
    output: Path,
    *,
    vehicle: Mapping[str, Any] | None = None,
    duration_s: float | None = None,
    split_s: float | None = None,
    stop: threading.Event | None = None,
    status: Status | None = None,
    status_period_s: float = 1.0,
    started: Callable[[list[Path]], None] | None = None,
    queue_bytes: int = QUEUE_BYTES,
) -> dict[str, Any]:
    """Record ``ports`` into ``output`` (or its parts, a new one each ``split_s`` s of host
    time) until ``duration_s`` s have passed or ``stop`` is set (a port that goes away is
    reopened until it is back);
    ``status(ports, seconds)`` is called every ``status_period_s`` s and ``started(files)``
    once every port is open and being read; ``queue_bytes`` bounds the reads waiting for
    the disk (see the module docstring for what a full queue does). Returns the summary
    ``nav-tune record --json`` prints; a disk error is a :class:`NavTuneError` after the
    recording so far has been kept."""
    stop = stop if stop is not None else threading.Event()
    split_ns = None if split_s is None else round(split_s * _NS)
    sources = open_sources(ports)
    clock = HostClock.start()
    writer = _Writer(
        output,
        ports,
        vehicle=vehicle or {},
        clock=clock,
        split_ns=split_ns,
        stop=stop,
        queue_bytes=queue_bytes,
    )
    try:
        monitor = _Monitor(ports)
        writer.open_first()
    except BaseException:
        for s in sources.values():
            s.close()
        raise
    readers = [
        _Reader(p, sources[p.name], clock=clock, queues=(writer.queue, monitor.queue), stop=stop)
        for p in ports
    ]
    threads = [
        threading.Thread(target=r.run, name=f"nav-tune record {r.port.name}", daemon=True)
        for r in readers
    ]
    run = _Run(ports, clock, writer, monitor, readers, threads, stop)
    for t in (writer, monitor, *threads):
        t.start()
    try:
        if started is not None:
            started(list(writer.files))
        reason = run.wait(duration_s, status, status_period_s)
    finally:
        run.end()
    if writer.error is not None:
        raise NavTuneError(_disk_error(writer))
    return _summary(run, reason)


def _disk_error(writer: _Writer) -> str:
    assert writer.error is not None
    path = writer.files[-1] if writer.files else writer.output
    until = (
        "nothing of it reached the disk"
        if writer.synced_until_ns is None
        else f"readable up to t = {(writer.synced_until_ns - writer.clock.utc_ns) / _NS:.1f} s"
    )
    return f"cannot write {path}: {writer.error}; the recording so far is kept ({until})"


def _summary(run: _Run, reason: str) -> dict[str, Any]:
    snapshot = {s.name: s for s in run.snapshot()}
    outages = {r.port.name: [o.as_dict() for o in r.outages] for r in run.readers}
    ports = {}
    for p in run.ports:
        s = snapshot[p.name]
        ports[p.name] = {
            "device": str(p.endpoint),
            **{k: v for k, v in p.metadata().items() if k != "device"},
            "reads": run.writer.reads[p.name],
            **s.stats.as_dict(),
            "lost": s.lost,
            "outages": outages[p.name],
            "dropped_reads": s.dropped_reads,
            "dropped_bytes": s.dropped_bytes,
        }
    return {
        "output": str(run.writer.output),
        "files": [str(f) for f in run.writer.files],
        "started_utc": _iso(run.clock.utc_ns),
        "duration_s": run.elapsed_s(),
        "stopped_by": reason,
        "clock": run.clock.as_dict(),
        "ports": ports,
    }


def parse_duration(text: str, option: str) -> float:
    """A duration such as ``600``, ``90s``, ``10min`` or ``2h``, in seconds (> 0)."""
    units = {"h": 3600.0, "min": 60.0, "m": 60.0, "s": 1.0, "": 1.0}
    stripped = text.strip()
    number = stripped.rstrip("hmins")
    unit = stripped[len(number) :]
    try:
        value = float(number) * units[unit]
    except (ValueError, KeyError):
        raise NavTuneError(
            f"{option} {text!r}: give a duration such as 600, 90s, 10min or 2h"
        ) from None
    if not (math.isfinite(value) and value > 0):
        raise NavTuneError(f"{option} {text!r}: must be more than 0 s")
    return value
