"""Live ports: the serial lines and network streams ``record`` reads and ``play`` writes.

A port is named on the command line as ``NAME=WHERE``:

* ``record``: ``NAME=DEVICE:BAUD:PROTOCOL``, ``NAME=udp://HOST:PORT:PROTOCOL`` (bind
  HOST:PORT and receive datagrams, as a ground station receives MAVLink) or
  ``NAME=tcp://HOST:PORT:PROTOCOL`` (connect to a server, as to a NovAtel ICOM port or a
  u-blox receiver's TCP output), each optionally followed by ``,KEY=VALUE`` channel
  metadata (``sensor=radar``, ``range_unit=cm``…; :func:`parse_record_port`);
* ``play``: ``NAME=DEVICE[:BAUD]`` (a serial port or a pty; the baud defaults to the
  recorded port's), ``NAME=udp://HOST:PORT`` (send datagrams there),
  ``NAME=tcp://HOST:PORT`` (listen there and serve the first client that connects, as a
  receiver's TCP port would) or ``NAME=pty`` (a new pseudo-terminal pair, in raw mode:
  play prints the slave's path, e.g. ``/dev/pts/7``, for the flight code to open as
  its serial port, and starts once it is open; :func:`parse_play_port`).

A :class:`Source` returns what one read of the port returned (one ``os.read`` of a
serial device, one datagram, one ``recv``), which is what the raw-capture profile
stores; a :class:`Sink` writes one recorded read. A port that goes away raises
:class:`PortLostError`; one that cannot be opened is a :class:`NavTuneError`.
Serial ports are opened with pyserial (which sets raw mode and the line rate) and
read through their file descriptor with ``select``: POSIX only.
"""

from __future__ import annotations

import contextlib
import os
import re
import select
import socket
import termios
import threading
import tty
from dataclasses import dataclass, field
from typing import Any, Protocol

from nav_tune.errors import NavTuneError
from nav_tune.parsers import registry

READ_SIZE = 65536  # bytes asked of one read: more than any driver or datagram holds
SENSORS = ("imu", "gps", "mag", "sonar", "radar", "baro", "power")  # a port named so carries that
MIN_BAUD, MAX_BAUD = 50, 20_000_000  # bit/s: the range any UART driver accepts
_NAME = re.compile(r"[A-Za-z0-9_.-]+")
_SCHEMES = ("udp", "tcp")


class PortLostError(Exception):
    """The port went away (unplugged, the other end closed); the message says how."""


@dataclass(frozen=True)
class Endpoint:
    """Where a port is: ``kind`` ``serial`` (``address`` the device, ``baud`` bit/s or
    None when not given), ``udp`` or ``tcp`` (``address`` the host, ``port`` its number),
    ``pty`` (a pseudo-terminal pair ``play`` makes: ``address`` the slave's path once
    made, "" before)."""

    kind: str
    address: str
    port: int = 0
    baud: int | None = None

    def __str__(self) -> str:
        if self.kind == "serial":
            return self.address
        if self.kind == "pty":
            return self.address or "pty"
        host = f"[{self.address}]" if ":" in self.address else self.address
        return f"{self.kind}://{host}:{self.port}"


@dataclass(frozen=True)
class RecordPort:
    """One port to record: its name, where it is, its protocol and channel metadata."""

    name: str
    endpoint: Endpoint
    protocol: str
    sensor: str
    options: dict[str, str] = field(default_factory=dict)
    spec: str = ""  # as given on the command line

    def metadata(self) -> dict[str, str]:
        """The raw-capture channel metadata (``protocol``, ``sensor``, ``device``, ``baud``)."""
        md = {"protocol": self.protocol, "sensor": self.sensor, "device": str(self.endpoint)}
        if self.endpoint.baud is not None:
            md["baud"] = str(self.endpoint.baud)
        return {**md, **self.options}


def _split_name(spec: str, form: str) -> tuple[str, str]:
    name, sep, where = spec.partition("=")
    if not sep or not where:
        raise NavTuneError(f"--port {spec!r}: give it as {form}")
    if not _NAME.fullmatch(name):
        raise NavTuneError(
            f"--port {spec!r}: port name {name!r} must be letters, digits, '_', '.' or '-'"
        )
    return name, where


def _baud(text: str, spec: str) -> int:
    """A baud field: a whole number of bit/s in the range a UART takes."""
    if not text.isdigit() or not MIN_BAUD <= int(text) <= MAX_BAUD:
        raise NavTuneError(
            f"--port {spec!r}: baud {text!r} is not a line rate "
            f"(a whole number of bit/s, {MIN_BAUD}–{MAX_BAUD:,})"
        )
    return int(text)


def _network(scheme: str, rest: str, spec: str) -> Endpoint:
    """``HOST:PORT`` of a ``udp://`` or ``tcp://`` port (an IPv6 host in brackets)."""
    host, sep, number = rest.rpartition(":")
    if not sep or not host or not number.isdigit() or not 0 < int(number) < 65536:
        raise NavTuneError(f"--port {spec!r}: give {scheme}://HOST:PORT (PORT 1–65535)")
    return Endpoint(scheme, host.removeprefix("[").removesuffix("]"), int(number))


def key_values(items: list[str], where: str) -> dict[str, str]:
    """``KEY=VALUE`` arguments as a dict; ``where`` names them in the error (one line)."""
    options = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise NavTuneError(f"{where}: option {item!r} is not KEY=VALUE")
        options[key] = value
    return options


def parse_record_port(spec: str) -> RecordPort:
    """A ``record --port`` argument (module docstring); the protocol must be registered."""
    form = (
        "NAME=DEVICE:BAUD:PROTOCOL, NAME=udp://HOST:PORT:PROTOCOL or NAME=tcp://HOST:PORT:PROTOCOL"
    )
    name, where = _split_name(spec, form)
    where, *extra = where.split(",")
    head, sep, protocol = where.rpartition(":")
    if not sep or not head or not protocol:
        raise NavTuneError(f"--port {spec!r}: give it as {form}")
    scheme, url, rest = head.partition("://")
    if url:
        if scheme not in _SCHEMES:
            raise NavTuneError(f"--port {spec!r}: unknown scheme {scheme!r} (udp or tcp)")
        endpoint = _network(scheme, rest, spec)
    else:
        device, sep, baud = head.rpartition(":")
        if not sep or not device:
            raise NavTuneError(f"--port {spec!r}: give it as {form}")
        endpoint = Endpoint("serial", device, baud=_baud(baud, spec))
    try:
        protocol_spec = registry.get(protocol)
    except NavTuneError as exc:
        raise NavTuneError(f"--port {spec!r}: {exc}") from None
    options = key_values(extra, f"--port {spec!r}")
    default_sensor = name if name in SENSORS else ",".join(protocol_spec.sensors[:1])
    sensor = options.pop("sensor", default_sensor)
    return RecordPort(name, endpoint, protocol, sensor, options, spec)


def parse_play_port(spec: str) -> tuple[str, Endpoint]:
    """A ``play --port`` argument: (name, where to write it) (module docstring)."""
    name, where = _split_name(
        spec, "NAME=DEVICE[:BAUD], NAME=udp://HOST:PORT, tcp://HOST:PORT or NAME=pty"
    )
    if where == "pty":
        return name, Endpoint("pty", "")
    scheme, url, rest = where.partition("://")
    if url:
        if scheme not in _SCHEMES:
            raise NavTuneError(f"--port {spec!r}: unknown scheme {scheme!r} (udp or tcp)")
        return name, _network(scheme, rest, spec)
    device, sep, baud = where.rpartition(":")
    if sep and device and baud.isdigit():
        return name, Endpoint("serial", device, baud=_baud(baud, spec))
    return name, Endpoint("serial", where)


def check_unique(names: list[str]) -> None:
    """Each port is named once."""
    seen = set()
    for name in names:
        if name in seen:
            raise NavTuneError(f"port {name!r} is given twice")
        seen.add(name)


# ------------------------------------------------------------------ reading


class Source(Protocol):
    """A port being read."""

    def read(self, timeout_s: float) -> bytes:
        """What one read returned, waiting at most ``timeout_s`` (s) for data (b'' then);
        raises :class:`PortLostError`."""

    def close(self) -> None: ...


def _wait_readable(fd: int, timeout_s: float) -> bool:
    ready, _, _ = select.select([fd], [], [], max(timeout_s, 0.0))
    return bool(ready)


class SerialSource:
    """A serial port (or pty) in raw mode at its line rate, read one ``os.read`` at a time."""

    def __init__(self, endpoint: Endpoint) -> None:
        import serial  # noqa: PLC0415 - only the commands that open ports need it

        try:
            # exclusive: a second recorder on the same port would steal half its bytes
            baud = endpoint.baud if endpoint.baud is not None else 9600
            self._serial = serial.Serial(endpoint.address, baud, exclusive=True)
        except (serial.SerialException, ValueError, OSError) as exc:
            raise NavTuneError(f"cannot open {endpoint}: {_reason(exc)}") from None
        self._fd = self._serial.fileno()

    def read(self, timeout_s: float) -> bytes:
        if not _wait_readable(self._fd, timeout_s):
            return b""
        try:
            data = os.read(self._fd, READ_SIZE)
        except BlockingIOError:  # readiness without data: nothing to read after all
            return b""
        except OSError as exc:  # EIO: the device (or a pty's other side) went away
            raise PortLostError(f"read failed: {exc.strerror}") from None
        if not data:
            raise PortLostError("the device reports data but returns none (unplugged?)")
        return data

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self._serial.close()


def _reason(exc: BaseException) -> str:
    """An OS error's own words ("No such file or directory"), else the exception's text
    (pyserial wraps the OS error in a longer sentence that repeats the path)."""
    inner = exc.__context__
    if isinstance(exc, socket.gaierror):  # its errno is the resolver's, not the OS's
        return f"unknown host ({exc.strerror})"
    if isinstance(inner, termios.error) and len(inner.args) == 2:
        return f"not a serial port ({inner.args[1]})"  # e.g. a plain file: no line settings
    if "exclusively lock" in str(exc):
        return "another program has it open (it is locked for one reader)"
    for err in (exc, inner):
        if isinstance(err, OSError) and isinstance(err.errno, int):
            return os.strerror(err.errno)
    return str(exc)


def _address(endpoint: Endpoint, kind: socket.SocketKind) -> tuple[socket.AddressFamily, Any]:
    """(family, socket address) of a network endpoint (its host name looked up)."""
    try:
        info = socket.getaddrinfo(endpoint.address, endpoint.port, type=kind)
    except socket.gaierror as exc:
        raise NavTuneError(f"{endpoint}: unknown host ({exc.strerror})") from None
    family, _, _, _, address = info[0]
    return family, address


class UdpSource:
    """A UDP port bound at HOST:PORT: each datagram is one read."""

    def __init__(self, endpoint: Endpoint) -> None:
        family, address = _address(endpoint, socket.SOCK_DGRAM)
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self._sock.bind(address)
        except OSError as exc:
            self._sock.close()
            raise NavTuneError(f"cannot listen on {endpoint}: {exc.strerror}") from None

    def read(self, timeout_s: float) -> bytes:
        if not _wait_readable(self._sock.fileno(), timeout_s):
            return b""
        return self._sock.recv(READ_SIZE)

    def close(self) -> None:
        self._sock.close()


class TcpSource:
    """A TCP connection to HOST:PORT (a receiver's or a server's data port)."""

    CONNECT_TIMEOUT_S = 5.0

    def __init__(self, endpoint: Endpoint) -> None:
        address = (endpoint.address, endpoint.port)
        try:
            self._sock = socket.create_connection(address, timeout=self.CONNECT_TIMEOUT_S)
        except OSError as exc:
            raise NavTuneError(f"cannot connect to {endpoint}: {_reason(exc)}") from None
        self._sock.settimeout(None)

    def read(self, timeout_s: float) -> bytes:
        if not _wait_readable(self._sock.fileno(), timeout_s):
            return b""
        try:
            data = self._sock.recv(READ_SIZE)
        except OSError as exc:
            raise PortLostError(f"connection failed: {exc.strerror}") from None
        if not data:
            raise PortLostError("the other end closed the connection")
        return data

    def close(self) -> None:
        self._sock.close()


def open_source(endpoint: Endpoint) -> Source:
    """Open a port for reading (:class:`NavTuneError` naming it when it cannot be)."""
    if endpoint.kind == "udp":
        return UdpSource(endpoint)
    if endpoint.kind == "tcp":
        return TcpSource(endpoint)
    return SerialSource(endpoint)


# ------------------------------------------------------------------ writing


class Sink(Protocol):
    """A port being written."""

    def write(self, data: bytes) -> None:
        """Send one recorded read; raises :class:`PortLostError`."""

    def close(self) -> None: ...


class SerialSink:
    """A serial port (or pty) in raw mode at ``endpoint.baud`` (``default_baud`` if unset)."""

    def __init__(self, endpoint: Endpoint, default_baud: int) -> None:
        import serial  # noqa: PLC0415 - only the commands that open ports need it

        baud = endpoint.baud if endpoint.baud is not None else default_baud
        try:
            self._serial = serial.Serial(endpoint.address, baud, write_timeout=None)
        except (serial.SerialException, ValueError, OSError) as exc:
            raise NavTuneError(f"cannot open {endpoint}: {_reason(exc)}") from None
        self._error = serial.SerialException

    def write(self, data: bytes) -> None:
        try:
            self._serial.write(data)
        except (self._error, OSError) as exc:
            raise PortLostError(f"write failed: {_reason(exc)}") from None

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self._serial.close()


class UdpSink:
    """Datagrams to HOST:PORT, one per recorded read (nobody listening is no error: UDP)."""

    def __init__(self, endpoint: Endpoint) -> None:
        family, self._address = _address(endpoint, socket.SOCK_DGRAM)
        self._sock = socket.socket(family, socket.SOCK_DGRAM)

    def write(self, data: bytes) -> None:
        try:
            self._sock.sendto(data, self._address)
        except OSError as exc:
            raise PortLostError(f"send failed: {exc.strerror}") from None

    def close(self) -> None:
        self._sock.close()


class TcpSink:
    """A TCP server at HOST:PORT that serves the recorded stream to its first client."""

    def __init__(self, endpoint: Endpoint) -> None:
        family, address = _address(endpoint, socket.SOCK_STREAM)
        self.endpoint = endpoint
        self._server = socket.socket(family, socket.SOCK_STREAM)
        self._server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._server.bind(address)
            self._server.listen(1)
        except OSError as exc:
            self._server.close()
            raise NavTuneError(f"cannot listen on {endpoint}: {exc.strerror}") from None
        self._client: socket.socket | None = None

    def accept(self, stop: threading.Event, poll_s: float = 0.2) -> bool:
        """Wait for the client (True), or for ``stop`` (False)."""
        while not stop.is_set():
            if _wait_readable(self._server.fileno(), poll_s):
                self._client, _ = self._server.accept()
                self._client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                return True
        return False

    def write(self, data: bytes) -> None:
        assert self._client is not None, "accept() first"
        try:
            self._client.sendall(data)
        except OSError as exc:
            raise PortLostError(f"the client went away: {exc.strerror}") from None

    def close(self) -> None:
        if self._client is not None:
            with contextlib.suppress(OSError):
                self._client.shutdown(socket.SHUT_RDWR)
            self._client.close()
        self._server.close()


class PtySink:
    """A new pseudo-terminal pair: play writes the master, a program opens the slave
    (``endpoint.address``) as its serial port. Raw mode (no echo, no newline translation:
    the bytes arrive as recorded); no baud rate (a pty has no line rate).

    Written by hand (``os.openpty``, ``termios`` via ``tty``; pyserial opens ports, it
    makes none). While no program has the slave open, the master polls as hung up
    (Linux): :meth:`accept` waits for the program as :class:`TcpSink` waits for its
    client, and a write after the program closed it is a lost port."""

    def __init__(self) -> None:
        try:
            self._master, slave = os.openpty()
        except OSError as exc:
            raise NavTuneError(f"cannot make a pseudo-terminal: {exc.strerror}") from None
        try:
            tty.setraw(slave)
            self.endpoint = Endpoint("pty", os.ttyname(slave))
        finally:
            os.close(slave)  # the program opens its own; ours would hide its open/close
        self._poll = select.poll()
        self._poll.register(self._master, select.POLLOUT | select.POLLHUP)

    def _open_by_someone(self, timeout_s: float) -> bool:
        events = self._poll.poll(max(timeout_s, 0.0) * 1000)
        return bool(events) and not any(e & select.POLLHUP for _, e in events)

    def accept(self, stop: threading.Event, poll_s: float = 0.2) -> bool:
        """Wait until a program opens the slave (True), or for ``stop`` (False)."""
        while not stop.is_set():
            if self._open_by_someone(0.0):
                return True
            stop.wait(min(poll_s, 0.05))
        return False

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            if not self._open_by_someone(0.0) and not self._open_by_someone(0.05):
                raise PortLostError(f"the program reading {self.endpoint} closed it")
            try:
                view = view[os.write(self._master, view) :]
            except OSError as exc:
                raise PortLostError(f"write failed: {exc.strerror}") from None

    def close(self) -> None:
        with contextlib.suppress(OSError):
            os.close(self._master)


def open_sink(endpoint: Endpoint, default_baud: int) -> Sink:
    """Open a port for writing (:class:`NavTuneError` naming it when it cannot be)."""
    if endpoint.kind == "pty":
        return PtySink()
    if endpoint.kind == "udp":
        return UdpSink(endpoint)
    if endpoint.kind == "tcp":
        return TcpSink(endpoint)
    return SerialSink(endpoint, default_baud)
