"""Ingest any supported input into one normalized :class:`~nav_tune.log.Log`.

Inputs: raw-capture MCAP (every ``/raw/`` port decoded by the protocol its
channel names; ``/truth`` and the ``vehicle`` / ``simulation`` records kept),
normalized-log MCAP (streams merged in), packet captures (each TCP/UDP flow
decoded as a port) and plain serial capture files (protocol from
``--protocol`` or sniffed).

Plain files carry no host time: their bytes are timed by a byte clock, as if
received at ``baud`` (8N1, 10 bits per byte) from the start of the file, in
chunks of :data:`PLAIN_CHUNK` bytes. Such streams say so in their meta
(``time_reference``); their ``sensor_time_ns`` column, where the protocol
has one, holds the sensor's own clock.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path

import numpy as np

from nav_tune.errors import FormatError, NavTuneError
from nav_tune.log import Log, Origin, PortStats, Stream, instance_name
from nav_tune.logfile import load_log, note_recovery
from nav_tune.mcapio import RECOVERY_RECORD
from nav_tune.parsers import capture, pcap, registry
from nav_tune.parsers.assemble import StreamAssembler
from nav_tune.parsers.base import Decoder, warn_damage
from nav_tune.parsers.detect import InputFormat, detect_input, read_head, sniff_protocol
from nav_tune.parsers.records import Columns, Decoded, RadarRange, Record, SonarRange
from nav_tune.progress import Advance, progress_bar

log_ = logging.getLogger(__name__)

PLAIN_CHUNK = 256
DEFAULT_BAUD = 115200


def _ns_per_byte(baud: int) -> float:
    return 10 * 1e9 / baud


def _range_role(records: Iterable[Decoded], sensor: str) -> Iterator[Decoded]:
    """A port declared as ``radar`` (or ``sonar``) makes its range records that kind."""
    for r in records:
        if isinstance(r, Columns):
            if sensor == "radar" and r.record_type is SonarRange:
                yield dataclasses.replace(r, record_type=RadarRange)
            elif sensor == "sonar" and r.record_type is RadarRange:
                yield dataclasses.replace(r, record_type=SonarRange)
            else:
                yield r
        elif sensor == "radar" and isinstance(r, SonarRange):
            yield RadarRange(r.t_ns, r.range_m, r.valid, r.sensor_time_ns, r.instance)
        elif sensor == "sonar" and isinstance(r, RadarRange):
            yield SonarRange(r.t_ns, r.range_m, r.valid, r.sensor_time_ns, r.instance)
        else:
            yield r


class _Ingest:
    """The state of one ingest run over several inputs."""

    def __init__(self, multiple: bool, advance: Advance) -> None:
        self.multiple = multiple
        self.advance = advance
        self.assembler = StreamAssembler()
        self.ports: dict[str, PortStats] = {}
        self.vehicle: dict[str, object] = {}
        self.metadata: dict[str, dict[str, object]] = {}
        self.extra_streams: list[Stream] = []
        self.origins: list[Origin] = []

    def port_key(self, path: Path, name: str) -> str:
        return f"{path.name}:{name}" if self.multiple else name

    def run_decoder(
        self, key: str, decoder: Decoder, chunks: Iterable[tuple[int, bytes]], meta: dict[str, str]
    ) -> None:
        """Feed a whole port through ``decoder`` and collect what it decoded."""
        records: list[Decoded] = []
        for t_ns, data in chunks:
            records.extend(decoder.feed_columns(data, t_ns))
            self.advance(len(data))
        self.collect(key, decoder, records, meta)

    def collect(
        self, key: str, decoder: Decoder, records: list[Decoded], meta: dict[str, str]
    ) -> None:
        """Finish ``decoder`` and add its records and statistics under port ``key``."""
        records.extend(decoder.finish_columns())
        meta = {**meta, **decoder.stream_meta}
        self.assembler.add(key, _range_role(records, decoder.options.get("sensor", "")), meta)
        self.ports[key] = decoder.stats
        warn_damage(key, decoder.stats)

    # -------------------------------------------------------------- per format

    def raw_capture(self, path: Path) -> None:
        cap = capture.RawCapture(path)
        decoders: dict[str, Decoder] = {}
        for port in cap.ports:
            spec = registry.get(port.protocol) if port.protocol else None
            if spec is None:
                raise FormatError(f"{path}: port {port.topic} has no 'protocol' metadata")
            decoders[port.name] = spec.decoder(port.metadata)
        # Ports are interleaved in the file: decode them side by side in file order (each
        # port's bytes in the order they were read; no merge across ports is needed).
        per_port: dict[str, list[Decoded]] = {name: [] for name in decoders}
        for port, t_ns, data in cap.chunks():
            per_port[port.name].extend(decoders[port.name].feed_columns(data, t_ns))
            self.advance(len(data))
        for port in cap.ports:
            key = self.port_key(path, port.topic)
            self.collect(key, decoders[port.name], per_port[port.name], {"protocol": port.protocol})
        self.vehicle.update(cap.vehicle)
        self.metadata.update(cap.metadata)
        self.extra_streams.extend(cap.streams().values())
        if cap.recovery is not None:
            note_recovery(self.metadata, path, cap.recovery.as_dict())

    def normalized(self, path: Path, other: Log | None = None) -> None:
        """Merge a whole log: a normalized-log file, or ``other`` read from an autopilot log."""
        other = other if other is not None else load_log(path)
        self.extra_streams.extend(other)
        self.ports.update({self.port_key(path, k): v for k, v in other.ports.items()})
        self.vehicle.update(other.vehicle)
        recovered = {
            **self.metadata.get(RECOVERY_RECORD, {}),
            **other.metadata.get(RECOVERY_RECORD, {}),
        }
        self.metadata.update(other.metadata)
        if recovered:  # several cut inputs: keep every file's entry
            self.metadata[RECOVERY_RECORD] = recovered
        if other.origin is not None:
            self.origins.append(other.origin)

    def packet_capture(self, path: Path, protocol: str | None, options: dict[str, str]) -> None:
        flows: dict[str, list[tuple[int, bytes]]] = {}
        try:
            for flow, t_ns, payload in pcap.iter_pcap_payloads(path):
                flows.setdefault(flow, []).append((t_ns, payload))
        except FormatError as exc:
            log_.warning("%s", exc)
        for flow, chunks in flows.items():
            head = b"".join(d for _, d in chunks)[:65536]
            where = f"{path}:{flow}"
            name = protocol or sniff_protocol(head, where)
            self.run_decoder(
                self.port_key(path, flow),
                registry.get(name).decoder(options),
                chunks,
                {"protocol": name},
            )

    def plain(self, path: Path, protocol: str | None, options: dict[str, str], baud: int) -> None:
        name = protocol or sniff_protocol(read_head(path), str(path))
        decoder = registry.get(name).decoder({"baud": str(baud), **options})
        records: list[Record] = []
        for t_ns, data in _plain_chunks(path, baud):
            records.extend(decoder.feed(data, t_ns))
            self.advance(len(data))
        records.extend(decoder.finish())
        timed = _sensor_timed(records)
        if timed is None:
            reference = f"byte clock at {baud} baud from the start of the file"
        else:
            records = timed
            reference = "sensor time tags; records without one placed by byte position"
        meta = {"protocol": name, "time_reference": reference}
        self.collect(self.port_key(path, path.name), decoder, list(records), meta)


def _sensor_timed(records: list[Record]) -> list[Record] | None:
    """Records re-timed onto their own sensor clock, or None when that clock is unusable.

    A plain file has no host time, and a byte clock runs at the line rate, not
    at the sensor's: where the records carry their sensor's time tags, those
    are the better time base. Records without a tag are placed between their
    tagged neighbours by byte position (a byte-clock second is taken as a
    second beyond the first and last tag). Unusable: fewer than two tags, or
    tags that go backwards in byte order (several clocks on one port).
    """
    anchors = [(r.t_ns, r.sensor_time_ns) for r in records if r.sensor_time_ns is not None]
    if len(anchors) < 2:
        return None
    byte_clock = np.array([a for a, _ in anchors], dtype=np.int64)
    sensor = np.array([b for _, b in anchors], dtype=np.int64)
    if np.any(np.diff(sensor) < 0) or sensor[-1] == sensor[0]:
        return None
    out: list[Record] = []
    for r in records:
        if r.sensor_time_ns is not None:
            out.append(dataclasses.replace(r, t_ns=int(r.sensor_time_ns)))
            continue
        if r.t_ns <= byte_clock[0]:
            t = int(sensor[0] - (byte_clock[0] - r.t_ns))
        elif r.t_ns >= byte_clock[-1]:
            t = int(sensor[-1] + (r.t_ns - byte_clock[-1]))
        else:
            t = round(float(np.interp(r.t_ns, byte_clock, sensor)))
        out.append(dataclasses.replace(r, t_ns=t))
    return out


def _plain_chunks(path: Path, baud: int) -> Iterator[tuple[int, bytes]]:
    ns_per_byte = _ns_per_byte(baud)
    offset = 0
    with path.open("rb") as f:
        while chunk := f.read(PLAIN_CHUNK):
            offset += len(chunk)
            yield round(offset * ns_per_byte), chunk


def _total_bytes(paths: Sequence[Path]) -> int:
    total = 0
    for p in paths:
        with contextlib.suppress(OSError):  # a missing file is reported by detect()
            total += p.stat().st_size
    return total


def ingest(
    inputs: Sequence[str | Path],
    *,
    protocol: str | None = None,
    sensor: str | None = None,
    baud: int = DEFAULT_BAUD,
    progress: bool = False,
    port_options: Mapping[str, str] | None = None,
) -> Log:
    """Decode ``inputs`` into one normalized log.

    ``protocol``, ``sensor`` and ``port_options`` (decoder options such as
    ``range_unit`` or ``imu_rate_hz``, as a raw capture's channel metadata
    would give them) apply to plain capture files and packet captures;
    raw-capture MCAP ports name their own. ``baud`` sets the byte clock of
    plain files. Raises :class:`NavTuneError` for user errors.
    """
    paths = [Path(p) for p in inputs]
    if not paths:
        raise NavTuneError("no input given")
    if protocol is not None:
        registry.get(protocol)  # fail early on an unknown name
    if baud <= 0:
        raise NavTuneError(f"--baud must be positive, got {baud}")
    options = {**(port_options or {}), **({"sensor": sensor} if sensor else {})}
    with progress_bar("decoding", _total_bytes(paths), progress) as advance:
        run = _Ingest(len(paths) > 1, advance)
        for path in paths:
            fmt, log_format = detect_input(path)
            if fmt is InputFormat.RAW_CAPTURE:
                run.raw_capture(path)
            elif fmt is InputFormat.NORMALIZED_LOG:
                run.normalized(path)
                advance(path.stat().st_size)
            elif log_format is not None:
                run.normalized(path, log_format.read(path, advance))
            elif fmt is InputFormat.PCAP:
                run.packet_capture(path, protocol, options)
            else:
                run.plain(path, protocol, options, baud)
    return _finish(run)


def _origin(run: _Ingest) -> Origin | None:
    given = run.vehicle.get("origin")
    if isinstance(given, dict):
        return Origin.from_dict(given)
    if run.origins:
        return run.origins[0]
    return run.assembler.first_fix()


def _finish(run: _Ingest) -> Log:
    log = Log(
        origin=_origin(run), vehicle=dict(run.vehicle), ports=run.ports, metadata=dict(run.metadata)
    )
    counts: dict[str, int] = {}
    for s in run.extra_streams:
        n = counts.get(s.kind, 0)
        counts[s.kind] = n + 1
        name = s.name if s.name not in log else instance_name(s.kind, n)
        log.add(dataclasses.replace(s, name=name) if name != s.name else s)
    run.assembler.build(log)
    return log
