"""Normalized-log MCAP files: save and load a :class:`~nav_tune.log.Log` exactly.

Layout (an interface; other tools may read it):

* one channel per stream, topic ``/<stream name>`` (``/imu``, ``/imu.1``),
  ``message_encoding`` ``cdr`` with a ``ros2msg`` schema
  ``nav_tune_msgs/msg/<Kind>`` holding one field per column, so Foxglove shows
  every column; ``log_time`` = ``publish_time`` = the row's ``t_ns`` (clamped
  at 0, the exact value is in the message);
* channel metadata: ``nav_tune.stream`` (stream name), ``nav_tune.kind``,
  ``nav_tune.columns`` (comma list) and the stream's own ``meta`` under
  ``meta.<key>``;
* metadata records: ``nav_tune`` (format version and origin), ``vehicle``
  (vehicle facts), ``nav_tune.ports`` (decode statistics per input port) and any
  record of :attr:`Log.metadata` under its own name; every value is JSON text.

Saving is atomic: the file appears complete or not at all. Reading goes through
:mod:`nav_tune.mcapio`: a cut-off or damaged file gives every intact chunk, a
warning, and a :data:`~nav_tune.mcapio.RECOVERY_RECORD` entry in the log's metadata.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import IO, Any

from mcap.exceptions import McapError
from mcap.writer import Writer

from nav_tune import __version__
from nav_tune.atomic import atomic_output
from nav_tune.cdr import decode_rows, encode_rows, schema_text
from nav_tune.errors import FormatError
from nav_tune.log import KINDS, Log, Origin, PortStats, Stream
from nav_tune.mcapio import RECOVERY_RECORD, McapFile

FORMAT_NAME = "nav_tune normalized log"
FORMAT_VERSION = 1
KIND = "normalized log"  # what messages call the file
CHUNK_SIZE = 1 << 20  # bytes of records per MCAP chunk (mcap's default)
_RESERVED_RECORDS = ("nav_tune", "vehicle", "nav_tune.ports")


def schema_name(kind: str) -> str:
    """ROS-style message type name of a stream kind: ``gps_position`` → ``nav_tune_msgs/msg/GpsPosition``."""
    return "nav_tune_msgs/msg/" + "".join(part.capitalize() for part in kind.split("_"))


def _json_record(values: Mapping[str, Any]) -> dict[str, str]:
    return {str(k): json.dumps(v, sort_keys=True) for k, v in values.items()}


def _parse_record(name: str, values: Mapping[str, str]) -> dict[str, Any]:
    try:
        return {k: json.loads(v) for k, v in values.items()}
    except json.JSONDecodeError as exc:
        raise FormatError(f"metadata record {name!r} is not JSON-valued: {exc}") from exc


class StreamChannelWriter:
    """Registers stream channels on an open MCAP writer and writes their rows."""

    def __init__(self, writer: Writer) -> None:
        self._writer = writer
        self._schemas: dict[tuple[str, str], int] = {}

    def write(self, stream: Stream, topic: str | None = None) -> None:
        columns = [c for c in KINDS[stream.kind] if c.name in stream.columns]
        text = schema_text(columns)
        key = (stream.kind, text)
        if key not in self._schemas:
            self._schemas[key] = self._writer.register_schema(
                name=schema_name(stream.kind), encoding="ros2msg", data=text.encode()
            )
        metadata = {
            "nav_tune.stream": stream.name,
            "nav_tune.kind": stream.kind,
            "nav_tune.columns": ",".join(c.name for c in columns),
            **{f"meta.{k}": v for k, v in stream.meta.items()},
        }
        channel = self._writer.register_channel(
            topic=topic or f"/{stream.name}",
            message_encoding="cdr",
            schema_id=self._schemas[key],
            metadata=metadata,
        )
        for t, payload in zip(
            stream.t_ns.tolist(), encode_rows(columns, stream.columns), strict=True
        ):
            stamp = max(int(t), 0)
            self._writer.add_message(channel, log_time=stamp, publish_time=stamp, data=payload)


def write_log(log: Log, out: IO[bytes], *, chunk_size: int = CHUNK_SIZE) -> None:
    """Write ``log`` as a normalized-log MCAP to the binary file ``out``.

    ``chunk_size``: bytes of uncompressed records per chunk, the unit a damaged
    or cut-off file loses (chunks carry CRCs).
    """
    writer = Writer(out, chunk_size=chunk_size, enable_crcs=True)
    writer.start(profile="", library=f"nav_tune {__version__}")
    header: dict[str, Any] = {"format": FORMAT_NAME, "version": FORMAT_VERSION}
    if log.origin is not None:
        header["origin"] = log.origin.as_dict()
    writer.add_metadata("nav_tune", _json_record(header))
    writer.add_metadata("vehicle", _json_record(log.vehicle))
    writer.add_metadata(
        "nav_tune.ports", _json_record({k: v.as_dict() for k, v in log.ports.items()})
    )
    for name, record in log.metadata.items():
        if name in _RESERVED_RECORDS:
            raise ValueError(f"metadata record name {name!r} is reserved")
        writer.add_metadata(name, _json_record(record))
    channels = StreamChannelWriter(writer)
    for stream in log:
        channels.write(stream)
    writer.finish()


def save_log(log: Log, path: str | Path, *, chunk_size: int = CHUNK_SIZE) -> None:
    """Save ``log`` to ``path`` atomically (``chunk_size`` in bytes, see :func:`write_log`)."""
    with atomic_output(Path(path)) as out:
        write_log(log, out, chunk_size=chunk_size)


def iter_metadata(source: McapFile) -> Iterator[tuple[str, dict[str, str]]]:
    """(name, values) of every readable metadata record of an MCAP file."""
    for record in source.metadata:
        yield record.name, dict(record.metadata)


def read_stream_channels(source: Path | McapFile) -> dict[str, Stream]:
    """Every channel of ``source`` that carries nav_tune stream rows, as streams by name.

    Channels without messages still make (empty) streams.
    """
    if isinstance(source, Path):
        source = McapFile(source, KIND)
    channels = {cid: ch for cid, ch in source.channels.items() if "nav_tune.stream" in ch.metadata}
    payloads: dict[int, list[bytes]] = {cid: [] for cid in channels}
    topics = {ch.topic for ch in channels.values()}
    for channel, message in source.messages(topics):
        if channel.id in payloads:
            payloads[channel.id].append(message.data)
    streams: dict[str, Stream] = {}
    for cid in sorted(channels):
        stream = _stream_of(channels[cid], payloads.get(cid, []))
        streams[stream.name] = stream
    return streams


def _stream_of(channel: Any, messages: list[bytes]) -> Stream:
    md = dict(channel.metadata)
    name, kind = md["nav_tune.stream"], md.get("nav_tune.kind", "")
    if kind not in KINDS:
        raise FormatError(f"channel {channel.topic!r} has unknown stream kind {kind!r}")
    wanted = md.get("nav_tune.columns", "").split(",")
    columns = [c for c in KINDS[kind] if c.name in wanted]
    if [c.name for c in columns] != wanted:
        raise FormatError(f"channel {channel.topic!r} declares unknown columns {wanted}")
    meta = {k[5:]: v for k, v in md.items() if k.startswith("meta.")}
    return Stream(name, decode_rows(columns, messages), meta)


def load_log(path: str | Path) -> Log:
    """Load a normalized-log MCAP written by :func:`save_log`.

    A cut-off or damaged file gives what is intact (see :mod:`nav_tune.mcapio`);
    what was lost is in ``metadata[RECOVERY_RECORD][<file name>]``.
    """
    path = Path(path)
    try:
        source = McapFile(path, KIND)
        records = dict(iter_metadata(source))
        header = _header(path, records, source)
        log = Log(
            streams=read_stream_channels(source),
            origin=Origin.from_dict(header["origin"]) if "origin" in header else None,
            vehicle=_parse_record("vehicle", records.get("vehicle", {})),
            ports={
                k: PortStats.from_dict(v)
                for k, v in _parse_record("ports", records.get("nav_tune.ports", {})).items()
            },
            metadata={
                n: _parse_record(n, v) for n, v in records.items() if n not in _RESERVED_RECORDS
            },
        )
    except (McapError, OSError, ValueError, KeyError, AssertionError) as exc:
        if isinstance(exc, FormatError):
            raise
        raise FormatError(f"{path}: cannot read normalized log: {exc}") from exc
    if source.recovery is not None:
        note_recovery(log.metadata, path, source.recovery.as_dict())
    return log


def note_recovery(metadata: dict[str, Any], path: Path, recovery: dict[str, Any]) -> None:
    """Add what recovering ``path`` lost to the :data:`RECOVERY_RECORD` of ``metadata``."""
    metadata[RECOVERY_RECORD] = {**metadata.get(RECOVERY_RECORD, {}), path.name: recovery}


def _header(path: Path, records: dict[str, dict[str, str]], source: McapFile) -> dict[str, Any]:
    """The ``nav_tune`` record; in a recovered file whose record was lost, version 1 is assumed."""
    if "nav_tune" not in records:
        streams = any("nav_tune.stream" in c.metadata for c in source.channels.values())
        if source.recovery is not None and streams:
            return {"format": FORMAT_NAME, "version": FORMAT_VERSION}
        raise FormatError(
            f"{path}: an MCAP file with neither nav_tune streams, /raw/ ports nor ROS 2 "
            "messages of a supported type"
        )
    header = _parse_record("nav_tune", records["nav_tune"])
    if header.get("version") != FORMAT_VERSION:
        raise FormatError(f"{path}: unsupported normalized-log version {header.get('version')!r}")
    return header
