"""``nav-tune record`` and ``nav-tune play`` on real ports (issue 18): pseudo-terminal pairs
joined like a null-modem cable, UDP and TCP sockets on localhost, and the commands run as
the processes a user starts (so that SIGINT and SIGKILL reach them as they would).

Timing is compared only with what the test measures (the lateness ``play`` reports) plus
a generous allowance for the relay and the recorder on a loaded machine: speeds are the
benchmarks' business, never asserted here.
"""

from __future__ import annotations

import contextlib
import fcntl
import io
import json
import logging
import os
import random
import select
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import tty
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rich.console import Console
from rich.live import Live

from nav_tune import cli
from nav_tune.commands.record import StatusLines
from nav_tune.commands.simulate import simulate_capture
from nav_tune.errors import NavTuneError
from nav_tune.log import PortStats
from nav_tune.logfile import load_log
from nav_tune.parsers import registry
from nav_tune.parsers.capture import RawCapture
from nav_tune.parsers.ports import parse_play_port, parse_record_port
from nav_tune.parsers.recording import (
    FLUSH_S,
    REOPEN_S,
    PortStatus,
    ReadQueue,
    parse_duration,
    record,
)

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "examples" / "sample_capture.mcap"
TIMEOUT_S = 120.0  # safety timeout of any one wait: only a hang reaches it
STARTED = "nav-tune record: recording"


# ------------------------------------------------------------------ helpers


class Proc:
    """A ``nav-tune`` process whose stdout and stderr are collected as it runs."""

    def __init__(self, *args: str | Path, prefix: tuple[str, ...] = ()) -> None:
        argv = [*prefix, sys.executable, "-m", "nav_tune.cli", *map(str, args)]
        self.proc = subprocess.Popen(
            argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        self.out: list[str] = []
        self.err: list[str] = []
        self._threads = [
            threading.Thread(target=self._drain, args=(self.proc.stdout, self.out), daemon=True),
            threading.Thread(target=self._drain, args=(self.proc.stderr, self.err), daemon=True),
        ]
        for t in self._threads:
            t.start()

    @staticmethod
    def _drain(stream: object, lines: list[str]) -> None:
        for line in stream:  # type: ignore[attr-defined]
            lines.append(line)

    def wait_for(self, text: str) -> None:
        deadline = time.monotonic() + TIMEOUT_S
        while not any(text in line for line in self.err):
            assert self.proc.poll() is None, f"exited {self.proc.returncode}: {''.join(self.err)}"
            assert time.monotonic() < deadline, f"no {text!r} on stderr: {''.join(self.err)}"
            time.sleep(0.02)

    def finish(self) -> tuple[int, str, str]:
        rc = self.proc.wait(timeout=TIMEOUT_S)
        for t in self._threads:
            t.join(timeout=TIMEOUT_S)
        return rc, "".join(self.out), "".join(self.err)

    def kill(self, sig: int) -> None:
        self.proc.send_signal(sig)


@dataclass
class _Link:
    play_master: int
    play_slave: int
    record_master: int
    record_slave: int
    received: bytearray = field(default_factory=bytearray)
    unplug: threading.Event = field(default_factory=threading.Event)
    unplugged: bool = False


class NullModem:
    """For each port, two pty pairs joined like a null-modem cable: what ``play`` writes
    into :meth:`play_path` comes out of :meth:`record_path`. The test keeps every slave
    open, so neither side sees a hang-up when the other opens or closes its end."""

    def __init__(self, names: list[str]) -> None:
        self.links: dict[str, _Link] = {}
        for name in names:
            pm, ps = os.openpty()
            rm, rs = os.openpty()
            for fd in (ps, rs):
                tty.setraw(fd)  # no echo, no line editing: a binary line from the start
            fcntl.fcntl(rm, fcntl.F_SETFL, fcntl.fcntl(rm, fcntl.F_GETFL) | os.O_NONBLOCK)
            self.links[name] = _Link(pm, ps, rm, rs)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._relay, daemon=True)
        self._thread.start()

    def play_path(self, name: str) -> str:
        return os.ttyname(self.links[name].play_slave)

    def record_path(self, name: str) -> str:
        return os.ttyname(self.links[name].record_slave)

    def _relay(self) -> None:
        by_fd = {link.play_master: link for link in self.links.values()}
        while not self._stop.is_set():
            ready, _, _ = select.select(list(by_fd), [], [], 0.05)
            for fd in ready:
                link = by_fd[fd]
                data = os.read(fd, 65536)
                if link.unplug.is_set() and not link.unplugged:
                    os.close(link.record_master)  # the recorder's side of the cable is gone
                    link.unplugged = True
                if not link.unplugged:
                    self._send(link.record_master, data)
                    link.received += data

    def _send(self, fd: int, data: bytes) -> None:
        view = memoryview(data)
        while view and not self._stop.is_set():
            try:
                view = view[os.write(fd, view) :]
            except BlockingIOError:  # the recorder is behind: wait for room, as a cable can't
                select.select([], [fd], [], 0.05)

    def wait_until(self, sent: dict[str, bytes]) -> None:
        deadline = time.monotonic() + TIMEOUT_S
        while any(len(self.links[n].received) < len(b) for n, b in sent.items()):
            assert time.monotonic() < deadline, "the relay did not get every byte"
            time.sleep(0.02)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=TIMEOUT_S)
        for link in self.links.values():
            fds = [link.play_master, link.play_slave, link.record_slave]
            for fd in fds if link.unplugged else [*fds, link.record_master]:
                os.close(fd)


@contextlib.contextmanager
def null_modem(names: list[str]) -> Iterator[NullModem]:
    modem = NullModem(names)
    try:
        yield modem
    finally:
        modem.close()


def free_port(kind: socket.SocketKind) -> int:
    """A localhost port number nothing uses now (bound once by the OS, then released)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def reads_by_port(path: Path) -> dict[str, list[bytes]]:
    reads: dict[str, list[bytes]] = {}
    for port, _t, data in RawCapture(path).chunks():
        reads.setdefault(port.name, []).append(data)
    return reads


def _record_datagrams(
    path: Path, datagrams: list[bytes], **options: Any
) -> tuple[dict[str, Any], list[list[PortStatus]]]:
    """``record`` one UDP MAVLink port ``imu`` into ``path`` while ``datagrams`` are sent to it
    from localhost, until the live status has counted every one of them (``options``: more
    ``record`` keywords). Returns the summary and every live status seen."""
    port = free_port(socket.SOCK_DGRAM)
    seen: list[list[PortStatus]] = []
    stop = threading.Event()
    sent = threading.Event()

    def status(ports: list[PortStatus], _elapsed_s: float) -> None:
        seen.append(ports)
        if sent.is_set() and ports[0].reads == len(datagrams):
            stop.set()

    def send(_files: list[Path]) -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for d in datagrams:
                s.sendto(d, ("127.0.0.1", port))
        sent.set()

    result = record(
        [parse_record_port(f"imu=udp://127.0.0.1:{port}:mavlink")], path,
        stop=stop, status=status, status_period_s=0.02, started=send, duration_s=TIMEOUT_S,
        **options,
    )  # fmt: skip
    return result, seen


def joined(reads: dict[str, list[bytes]]) -> dict[str, bytes]:
    return {name: b"".join(r) for name, r in reads.items()}


def record_spec(name: str, where: str, metadata: dict[str, str]) -> str:
    """A ``record --port`` argument carrying a capture port's protocol and options."""
    options = {k: v for k, v in metadata.items() if k not in ("protocol", "device", "baud")}
    extra = "".join(f",{k}={v}" for k, v in options.items())
    return f"{name}={where}:{metadata['protocol']}{extra}"


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 20 s simulated fig16 flight: five ports (imu, gps, mag, sonar, radar)."""
    path = tmp_path_factory.mktemp("flight") / "flight.mcap"
    simulate_capture("fig16", path, duration_s=20.0, seed=3)
    return path


def _toml(value: object) -> str:
    """A vehicle fact as TOML (JSON numbers, strings and arrays are TOML too)."""
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return json.dumps(value)


def vehicle_toml(capture: Path, path: Path) -> Path:
    """The capture's vehicle facts as the ``--vehicle`` file a user would write."""
    facts = RawCapture(capture).vehicle
    path.write_text("".join(f"{json.dumps(k)} = {_toml(v)}\n" for k, v in facts.items()))
    return path


def ingest_cli(capture: Path, out: Path) -> dict[str, object]:
    run = subprocess.run(
        [sys.executable, "-m", "nav_tune.cli", "ingest", str(capture), "-o", str(out), "--json"],
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    result: dict[str, object] = json.loads(run.stdout)
    return result


# ------------------------------------------------------------------ through ptys


def test_a_simulated_flight_played_into_ptys_and_recorded_ingests_the_same(
    flight: Path, tmp_path: Path
) -> None:
    """Five ports at once at speed 1 (their real rates): not a byte lost, the same streams
    and counts after ingest, the same values, and times within the measured lateness."""
    ports = RawCapture(flight).ports
    names = [p.name for p in ports]
    sent = joined(reads_by_port(flight))
    out = tmp_path / "recorded.mcap"
    with null_modem(names) as modem:
        specs = []
        for p in ports:
            where = f"{modem.record_path(p.name)}:{p.metadata['baud']}"
            specs += ["--port", record_spec(p.name, where, p.metadata)]
        facts = vehicle_toml(flight, tmp_path / "facts.toml")
        rec = Proc("record", *specs, "--vehicle", facts, "-o", out, "--json")
        rec.wait_for(STARTED)
        play = Proc(
            "play", flight, *[a for n in names for a in ("--port", f"{n}={modem.play_path(n)}")],
            "--json",
        )  # fmt: skip
        rc, stdout, err = play.finish()
        assert rc == 0, err
        played = json.loads(stdout)
        modem.wait_until(sent)
        rec.kill(signal.SIGINT)
        rc, stdout, err = rec.finish()
    assert rc == 0, err
    recorded = json.loads(stdout)
    assert recorded["stopped_by"] == "stopped"
    assert joined(reads_by_port(out)) == sent  # every byte of every port, in order
    assert RawCapture(out).vehicle == RawCapture(flight).vehicle  # from --vehicle

    original = ingest_cli(flight, tmp_path / "original_log.mcap")
    again = ingest_cli(out, tmp_path / "recorded_log.mcap")
    streams = {k: v["count"] for k, v in original["streams"].items() if k != "truth"}  # type: ignore[attr-defined]
    assert {k: v["count"] for k, v in again["streams"].items()} == streams  # type: ignore[attr-defined]
    assert len(streams) >= 5
    for name in names:
        want = original["ports"][f"/raw/{name}"]  # type: ignore[index]
        assert again["ports"][f"/raw/{name}"] == want  # type: ignore[index]
        live = recorded["ports"][name]  # what the status line showed, decoded on the fly
        assert (live["bytes"], live["frames"], live["crc_errors"]) == (
            want["bytes"], want["frames"], want["crc_errors"],
        )  # fmt: skip
    _same_values_and_times(
        tmp_path / "original_log.mcap", tmp_path / "recorded_log.mcap", played["lateness_ms"]
    )


def _same_values_and_times(a_path: Path, b_path: Path, lateness_ms: dict[str, float]) -> None:
    """Every decoded value is equal; the times differ by one offset plus jitter no larger
    than play's lateness and a generous allowance for the relay and the recorder."""
    a, b = load_log(a_path), load_log(b_path)
    offsets = []
    for stream in b:
        orig = a[stream.name]
        for col in stream.columns:
            if col != "t_ns":
                np.testing.assert_array_equal(stream[col], orig[col], err_msg=col)
        offsets.append(stream.t_ns - orig.t_ns)
    d = np.concatenate(offsets).astype(np.float64) / 1e6  # ms
    jitter = np.abs(d - np.median(d))
    p99, worst = float(np.percentile(jitter, 99)), float(jitter.max())
    print(f"recorded − original time: p99 {p99:.3f} ms, max {worst:.3f} ms; play {lateness_ms}")
    assert p99 <= lateness_ms["p99"] + 100.0
    assert worst <= lateness_ms["max"] + 500.0


# ------------------------------------------------------------------ round trip


def test_play_then_record_is_byte_identical_per_port(tmp_path: Path) -> None:
    """The bundled capture over UDP (one datagram per recorded read), TCP (play serves,
    record connects, as to a NovAtel ICOM port) and a pty pair, at speed 4: the timing is
    not under test here, and 5 s instead of 20 s keeps the suite quick."""
    imu, sonar = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_DGRAM)
    gps = free_port(socket.SOCK_STREAM)
    original = reads_by_port(SAMPLE)
    meta = {p.name: p.metadata for p in RawCapture(SAMPLE).ports}
    out = tmp_path / "again.mcap"
    with null_modem(["mag"]) as modem:
        play = Proc(
            "play", SAMPLE, "--speed", "4", "--json",
            "--port", f"imu=udp://127.0.0.1:{imu}", "--port", f"sonar=udp://127.0.0.1:{sonar}",
            "--port", f"mag={modem.play_path('mag')}", "--port", f"gps=tcp://127.0.0.1:{gps}",
        )  # fmt: skip
        play.wait_for("waiting for a client")
        rec = Proc(
            "record", "-o", out, "--json",
            "--port", record_spec("imu", f"udp://127.0.0.1:{imu}", meta["imu"]),
            "--port", record_spec("sonar", f"udp://127.0.0.1:{sonar}", meta["sonar"]),
            "--port", record_spec("mag", f"{modem.record_path('mag')}:9600", meta["mag"]),
            "--port", record_spec("gps", f"tcp://127.0.0.1:{gps}", meta["gps"]),
        )  # fmt: skip
        rc, stdout, err = play.finish()
        assert rc == 0, err
        assert json.loads(stdout)["complete"]
        modem.wait_until({"mag": b"".join(original["mag"])})
        rec.wait_for("port gps: lost")  # the TCP server closed after its last read
        rec.kill(signal.SIGINT)
        rc, stdout, err = rec.finish()
    assert rc == 0, err
    again = reads_by_port(out)
    assert joined(again) == joined(original)
    for name in ("imu", "sonar"):  # a datagram is a read: the reads themselves are identical
        assert again[name] == original[name]
    assert "the other end closed the connection" in json.loads(stdout)["ports"]["gps"]["lost"]


def test_play_into_its_own_pty_pair(tmp_path: Path) -> None:
    """``--port NAME=pty``: play makes a pseudo-terminal pair, prints the slave's path,
    starts once a program opens it, and the program reads the port's bytes unchanged
    (raw mode: no newline translation, no echo)."""
    original = b"".join(reads_by_port(SAMPLE)["mag"])
    play = Proc("play", SAMPLE, "--speed", "20", "--json", "--port", "mag=pty")
    play.wait_for("waiting for a program to open it")
    line = next(x for x in play.err if "port mag: pty " in x)
    path = line.split("port mag: pty ", 1)[1].split(":", 1)[0]
    assert path.startswith("/dev/")
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
    got = bytearray()
    try:
        deadline = time.monotonic() + TIMEOUT_S
        while len(got) < len(original) and time.monotonic() < deadline:
            ready, _, _ = select.select([fd], [], [], 1.0)
            if ready:
                got += os.read(fd, 65536)
        rc, stdout, err = play.finish()
    finally:
        os.close(fd)
    assert rc == 0, err
    assert bytes(got) == original and b"\r" in original  # a CR would show a translation
    result = json.loads(stdout)
    assert result["complete"] and result["ports"]["mag"]["target"] == path
    assert result["ports"]["mag"]["bytes"] == len(original)


def test_play_loops_until_stopped(tmp_path: Path) -> None:
    """``--loop`` starts the capture again; SIGTERM stops it cleanly with a report."""
    port = free_port(socket.SOCK_DGRAM)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sink:
        sink.bind(("127.0.0.1", port))
        play = Proc("play", SAMPLE, "--port", f"sonar=udp://127.0.0.1:{port}", "--speed", "20",
                    "--loop", "--json")  # fmt: skip
        sonar = reads_by_port(SAMPLE)["sonar"]
        got = []
        while len(got) < len(sonar) + 10:
            ready, _, _ = select.select([sink], [], [], TIMEOUT_S)
            assert ready, "play sent nothing"
            got.append(sink.recv(65536))
        play.kill(signal.SIGTERM)
        rc, stdout, err = play.finish()
    assert rc == 0, err
    result = json.loads(stdout)
    assert got[: len(sonar)] == sonar and got[len(sonar) : len(sonar) + 10] == sonar[:10]
    assert result["ports"]["sonar"]["written"] >= len(sonar) + 10 and result["complete"]


# ------------------------------------------------------------------ what survives


def test_an_unplugged_port_is_a_warning_and_the_others_go_on(tmp_path: Path) -> None:
    """The magnetometer's pty goes away mid-flight (its master closed, as a USB adapter
    pulled out): one warning, its bytes so far kept, the IMU recorded whole, exit 0."""
    imu = free_port(socket.SOCK_DGRAM)
    meta = {p.name: p.metadata for p in RawCapture(SAMPLE).ports}
    original = reads_by_port(SAMPLE)
    out = tmp_path / "unplugged.mcap"
    with null_modem(["mag"]) as modem:
        rec = Proc(
            "record", "-o", out, "--json",
            "--port", record_spec("imu", f"udp://127.0.0.1:{imu}", meta["imu"]),
            "--port", record_spec("mag", f"{modem.record_path('mag')}:9600", meta["mag"]),
        )  # fmt: skip
        rec.wait_for(STARTED)
        play = Proc("play", SAMPLE, "--speed", "4", "--port", f"imu=udp://127.0.0.1:{imu}",
                    "--port", f"mag={modem.play_path('mag')}")  # fmt: skip
        modem.wait_until({"mag": b"".join(original["mag"])[:1000]})
        modem.links["mag"].unplug.set()
        rec.wait_for("port mag: lost")
        assert play.finish()[0] == 0
        rec.kill(signal.SIGINT)
        rc, stdout, err = rec.finish()
    assert rc == 0, err
    assert [line for line in err.splitlines() if "warning" in line] == [
        next(line for line in err.splitlines() if "port mag: lost at t = " in line)
    ]
    result = json.loads(stdout)
    assert result["ports"]["mag"]["lost"] and result["ports"]["imu"]["lost"] is None
    kept = reads_by_port(out)
    assert kept["imu"] == original["imu"]
    mag = b"".join(kept["mag"])
    assert 1000 <= len(mag) < len(b"".join(original["mag"]))
    assert mag == b"".join(original["mag"])[: len(mag)]
    assert RawCapture(out).recovery is None  # the file was finished at the stop


def test_sigkill_keeps_everything_up_to_the_last_flush(tmp_path: Path) -> None:
    """A recorder killed mid-flight: the file is readable by ``nav-tune info``, its reads
    are exactly the first ones sent, and they reach to within a flush period of the kill
    (plus a second's allowance for a loaded machine)."""
    imu, gps = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_DGRAM)
    out = tmp_path / "killed.mcap"
    meta = {p.name: p.metadata for p in RawCapture(SAMPLE).ports}
    rec = Proc(
        "record", "-o", out,
        "--port", record_spec("imu", f"udp://127.0.0.1:{imu}", meta["imu"]),
        "--port", record_spec("gps", f"udp://127.0.0.1:{gps}", meta["gps"]),
    )  # fmt: skip
    rec.wait_for(STARTED)
    play = Proc("play", SAMPLE, "--port", f"imu=udp://127.0.0.1:{imu}",
                "--port", f"gps=udp://127.0.0.1:{gps}")  # fmt: skip
    # Mid-flight (the sample lasts 20 s), and half-way between two flushes: the writer
    # flushes each second from when it started, just before it said so.
    time.sleep(4.5)
    killed_ns = time.time_ns()
    rec.kill(signal.SIGKILL)
    assert rec.finish()[0] == -signal.SIGKILL
    play.kill(signal.SIGINT)
    assert play.finish()[0] == 0

    info = subprocess.run(
        [sys.executable, "-m", "nav_tune.cli", "info", str(out), "--json"],
        capture_output=True, text=True, timeout=TIMEOUT_S, check=False,
    )  # fmt: skip
    assert info.returncode == 0, info.stderr
    assert "file is cut short (raw capture)" in info.stderr
    assert json.loads(info.stdout)["streams"]["imu"]["count"] > 0
    original = reads_by_port(SAMPLE)
    kept = reads_by_port(out)
    for name, reads in kept.items():
        assert reads == original[name][: len(reads)], name
    last_ns = max(t for _, t, _ in RawCapture(out).chunks())
    lost_s = (killed_ns - last_ns) / 1e9
    print(f"reads lost at SIGKILL: the last {lost_s:.3f} s")
    assert lost_s <= FLUSH_S + 1.0


def _unshare_available() -> bool:
    if shutil.which("unshare") is None or os.geteuid() != 0:
        return False
    probe = subprocess.run(
        ["unshare", "-m", "sh", "-c", "mount -t tmpfs -o size=64k tmpfs /mnt"],
        capture_output=True, timeout=TIMEOUT_S, check=False,
    )  # fmt: skip
    return probe.returncode == 0


needs_mounts = pytest.mark.skipif(
    not _unshare_available(), reason="needs root and mount namespaces (unshare -m)"
)


def _in_small_disk(folder: Path, options: str, kept: Path | None = None) -> tuple[str, ...]:
    """A prefix that runs the command with a fresh tmpfs mounted (``options``) on
    ``folder`` in a mount namespace of its own; the output is copied to ``kept`` after."""
    copy = f'; rc=$?; cp "{folder}"/* "{kept}"/; exit $rc' if kept else ""
    script = f'mount -t tmpfs -o {options} tmpfs "{folder}" && "$@"{copy}'
    return ("unshare", "-m", "sh", "-c", script, "sh")


@needs_mounts
def test_a_full_disk_is_one_error_and_keeps_the_recording(tmp_path: Path) -> None:
    disk, kept = tmp_path / "disk", tmp_path / "kept"
    disk.mkdir()
    kept.mkdir()
    imu = free_port(socket.SOCK_DGRAM)
    meta = {p.name: p.metadata for p in RawCapture(SAMPLE).ports}
    rec = Proc(
        "record", "-o", disk / "flight.mcap", "--duration", "60",
        "--port", record_spec("imu", f"udp://127.0.0.1:{imu}", meta["imu"]),
        prefix=_in_small_disk(disk, "size=32k", kept),
    )  # fmt: skip
    rec.wait_for(STARTED)
    play = Proc("play", SAMPLE, "--port", f"imu=udp://127.0.0.1:{imu}", "--speed", "4")
    rc, _out, err = rec.finish()
    play.kill(signal.SIGINT)
    play.finish()
    lines = [line for line in err.splitlines() if not line.startswith(STARTED)]
    assert rc == 2 and len(lines) == 1, err
    assert "flight.mcap: No space left on device; the recording so far is kept" in lines[0]
    reads = reads_by_port(kept / "flight.mcap")["imu"]
    assert 0 < len(reads) < len(reads_by_port(SAMPLE)["imu"])
    assert reads == reads_by_port(SAMPLE)["imu"][: len(reads)]


@needs_mounts
def test_a_read_only_output_folder_is_one_error(tmp_path: Path) -> None:
    folder = tmp_path / "ro"
    folder.mkdir()
    rec = Proc(
        "record", "-o", folder / "flight.mcap", "--duration", "1",
        "--port", f"imu=udp://127.0.0.1:{free_port(socket.SOCK_DGRAM)}:mavlink",
        prefix=_in_small_disk(folder, "ro"),
    )  # fmt: skip
    rc, _out, err = rec.finish()
    assert rc == 2 and err.count("\n") == 1, err
    assert f"folder {folder} is not writable" in err


def test_split_rotates_files_without_a_gap(tmp_path: Path) -> None:
    imu, gps = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_DGRAM)
    meta = {p.name: p.metadata for p in RawCapture(SAMPLE).ports}
    rec = Proc(
        "record", "-o", tmp_path / "flight.mcap", "--split", "1.5s", "--json",
        "--port", record_spec("imu", f"udp://127.0.0.1:{imu}", meta["imu"]),
        "--port", record_spec("gps", f"udp://127.0.0.1:{gps}", meta["gps"]),
    )  # fmt: skip
    rec.wait_for(STARTED)
    play = Proc("play", SAMPLE, "--speed", "4", "--port", f"imu=udp://127.0.0.1:{imu}",
                "--port", f"gps=udp://127.0.0.1:{gps}")  # fmt: skip
    assert play.finish()[0] == 0
    rec.kill(signal.SIGTERM)  # a clean stop too: the last part is finished
    rc, stdout, err = rec.finish()
    assert rc == 0, err
    files = [Path(f) for f in json.loads(stdout)["files"]]
    assert [f.name for f in files[:3]] == ["flight-001.mcap", "flight-002.mcap", "flight-003.mcap"]
    together: dict[str, list[bytes]] = {"imu": [], "gps": []}
    for f in files:
        cap = RawCapture(f)
        assert cap.recovery is None  # each part was finished
        assert {p.name for p in cap.ports} == {"imu", "gps"}
        assert cap.metadata["recording"]["part"] == files.index(f) + 1
        for name, reads in reads_by_port(f).items():
            together[name] += reads
    original = reads_by_port(SAMPLE)
    assert together == {"imu": original["imu"], "gps": original["gps"]}


def test_split_makes_no_empty_part_for_a_silent_period(tmp_path: Path) -> None:
    """``--split`` 0.25 s, a burst, more than four parts' time of silence, a burst: two
    parts, each holding one burst (silence before the first read makes no empty first
    part either), every read in exactly one of them."""
    port = free_port(socket.SOCK_DGRAM)
    bursts = [[bytes([b, i]) * 10 for i in range(20)] for b in (1, 2)]
    stop = threading.Event()

    def send(_files: list[Path]) -> None:
        def run() -> None:
            time.sleep(0.6)  # silence first: the first part must not be left empty
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                for i, burst in enumerate(bursts):
                    if i:
                        time.sleep(1.2)
                    for d in burst:
                        s.sendto(d, ("127.0.0.1", port))
            time.sleep(0.3)
            stop.set()

        threading.Thread(target=run, daemon=True).start()

    result = record(
        [parse_record_port(f"imu=udp://127.0.0.1:{port}:mavlink")], tmp_path / "f.mcap",
        split_s=0.25, stop=stop, started=send, duration_s=TIMEOUT_S,
    )  # fmt: skip
    files = [Path(f) for f in result["files"]]
    assert [reads_by_port(f).get("imu", []) for f in files] == bursts
    assert [f.name for f in files] == ["f-001.mcap", "f-002.mcap"]


def test_a_port_that_comes_back_is_reopened(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A TCP receiver that drops its client and takes it back (a reboot): the recorder
    warns, reconnects and records on; the two streams follow each other in the file."""
    first, second = b"$GPGGA,first connection*00\r\n" * 40, b"$GPGGA,and the second*00\r\n" * 40
    server = socket.create_server(("127.0.0.1", 0))
    number = server.getsockname()[1]
    stop = threading.Event()

    def serve() -> None:
        for data in (first, second):
            client, _ = server.accept()
            client.sendall(data)
            client.close()

    def status(ports: list[PortStatus], _elapsed_s: float) -> None:
        if ports[0].stats.bytes == len(first) + len(second):
            stop.set()

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    out = tmp_path / "back.mcap"
    with caplog.at_level(logging.WARNING):
        result = record(
            [parse_record_port(f"gps=tcp://127.0.0.1:{number}:nmea")], out,
            stop=stop, status=status, status_period_s=0.02, duration_s=TIMEOUT_S,
        )  # fmt: skip
    thread.join(timeout=TIMEOUT_S)
    server.close()
    assert result["stopped_by"] == "stopped"
    assert joined(reads_by_port(out)) == {"gps": first + second}
    outage = result["ports"]["gps"]["outages"][0]  # (the second close opens another)
    assert outage["reason"] == "the other end closed the connection" and outage["back_s"]
    assert outage["back_s"] - outage["at_s"] >= REOPEN_S * 0.9  # it waited before the retry
    warnings = [r.getMessage() for r in caplog.records]
    assert warnings[0].startswith("port gps: lost at t = ")
    assert warnings[1].startswith("port gps: back at t = ")


# ------------------------------------------------------------------ live status, in process


def test_the_live_status_counts_what_the_registered_decoder_finds(tmp_path: Path) -> None:
    """MAVLink frames over UDP, every fifth with a payload byte flipped: the status the
    recorder shows while it runs has the frame and CRC-error counts of the registered
    decoder fed the same datagrams."""
    spec = registry.get("mavlink")
    frames = [spec.encode(r) for r in spec.example_records(random.Random(5), 60)]
    datagrams = [
        f if i % 5 else f[:12] + bytes([f[12] ^ 0xFF]) + f[13:] for i, f in enumerate(frames)
    ]
    want = spec.decoder()
    for d in datagrams:
        want.feed(d, 0)
    assert want.stats.crc_errors > 0 and want.stats.frames > 0
    result, seen = _record_datagrams(tmp_path / "s.mcap", datagrams)
    assert result["stopped_by"] == "stopped"
    last = seen[-1][0]
    assert (last.stats.frames, last.stats.crc_errors) == (want.stats.frames, want.stats.crc_errors)
    assert [s[0].stats.bytes for s in seen] == sorted(s[0].stats.bytes for s in seen)
    assert reads_by_port(tmp_path / "s.mcap")["imu"] == datagrams


def test_the_status_lines_on_a_terminal() -> None:
    """What a terminal shows each second: counts, then rates from the previous lines."""
    screen = io.StringIO()
    console = Console(file=screen, force_terminal=True, width=200, color_system=None)
    with Live(console=console, auto_refresh=False) as live:
        show = StatusLines(live)
        for seconds, n in ((1.0, 100), (3.0, 1100)):
            stats = PortStats("mavlink", bytes=n * 10, frames=n, crc_errors=2)
            show([PortStatus("imu", n, stats, None)], seconds)
    text = screen.getvalue()
    assert "imu (mavlink): 1,000 B, 100 frames, 2 CRC errors" in text
    assert "imu (mavlink): 11,000 B, 1,100 frames, 2 CRC errors, 5,000 B/s, 500.0 frames/s" in text


# ------------------------------------------------------------------ user errors


@pytest.mark.parametrize(
    ("port", "message"),
    [
        ("imu=/dev/no-such-tty:115200:mavlink",
         "port imu: cannot open /dev/no-such-tty: No such file or directory"),
        ("imu=/dev/null:115200:mavlink",
         "port imu: cannot open /dev/null: not a serial port (Inappropriate ioctl for device)"),
        ("imu=/dev/ptmx:fast:mavlink", "baud 'fast' is not a line rate"),
        ("imu=/dev/ptmx:0:mavlink", "baud '0' is not a line rate"),
        ("imu=/dev/ptmx:mavlink", "give it as NAME=DEVICE:BAUD:PROTOCOL"),
        ("imu=/dev/ptmx:115200:mavlonk", "unknown protocol 'mavlonk' (known: "),
        ("imu=ftp://host:1:mavlink", "unknown scheme 'ftp'"),
        ("gps=tcp://127.0.0.1:1:novatel-oem",
         "port gps: cannot connect to tcp://127.0.0.1:1: Connection refused"),
        ("gps=tcp://no-such-host.invalid:3001:novatel-oem",
         "port gps: cannot connect to tcp://no-such-host.invalid:3001: unknown host ("),
        ("imu=udp://127.0.0.1:99999:mavlink", "give udp://HOST:PORT (PORT 1–65535)"),
        ("i/mu=/dev/ptmx:115200:mavlink", "port name 'i/mu' must be letters"),
    ],
)  # fmt: skip
def test_record_user_errors_are_one_line_exit_2(
    port: str, message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "x.mcap"
    assert cli.main(["record", "--port", port, "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert message in err
    assert list(tmp_path.iterdir()) == []  # nothing written, not even a temporary file


def test_a_port_another_program_holds_is_one_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import serial  # noqa: PLC0415 - pyserial, as the recorder opens ports

    master, slave = os.openpty()
    path = os.ttyname(slave)
    try:
        with serial.Serial(path, 9600, exclusive=True):  # another recorder on the port
            argv = ["record", "--port", f"gps={path}:9600:ubx", "-o", str(tmp_path / "x.mcap")]
            assert cli.main(argv) == 2
    finally:
        os.close(master)
        os.close(slave)
    err = capsys.readouterr().err
    assert err == (
        f"nav-tune record: error: port gps: cannot open {path}: "
        "another program has it open (it is locked for one reader)\n"
    )


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["-o", "/no/such/folder/x.mcap"], "folder /no/such/folder does not exist"),
        (["-o", "{tmp}/file/x.mcap"], "is a file, not a folder"),
        (["-o", "{tmp}/x.mcap", "--split", "soon"], "--split 'soon': give a duration"),
        (["-o", "{tmp}/x.mcap", "--duration", "0"], "--duration must be more than 0 s"),
        (["-o", "{tmp}/x.mcap", "--vehicle", "{tmp}/none.toml"], "cannot read config"),
        (["-o", "{tmp}/x.mcap", "--vehicle", "{tmp}/dated.toml"],
         "dated.toml: a vehicle fact must be a number, text, list or table"),
        (["-o", "{tmp}/x.mcap", "--port", "imu=/dev/ptmx:9600:maxbotix"], "port 'imu' is given twice"),
    ],
)  # fmt: skip
def test_record_option_errors_are_one_line_exit_2(
    args: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "file").write_text("not a folder")
    (tmp_path / "dated.toml").write_text("calibrated = 2026-12-01\n")  # TOML date: no JSON
    argv = [
        "record",
        "--port",
        "imu=/dev/ptmx:9600:mavlink",
        *[a.format(tmp=tmp_path) for a in args],
    ]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert message in err


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--port", "compass=/dev/ptmx"], "no port compass (it has: imu, gps, mag, sonar)"),
        (["--port", "imu=/dev/no-such-tty"], "port imu: cannot open /dev/no-such-tty"),
        (["--port", "imu=udp://127.0.0.1:5"], "--speed must be more than 0"),
        (["--port", "imu=tcp://127.0.0.1:x"], "give tcp://HOST:PORT"),
    ],
)
def test_play_user_errors_are_one_line_exit_2(
    args: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    speed = ["--speed", "0"] if "speed" in message else []
    assert cli.main(["play", str(SAMPLE), *args, *speed]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert message in err


def test_port_and_duration_grammar() -> None:
    port = parse_record_port("sonar=/dev/ttyUSB2:9600:maxbotix,range_unit=cm,max_range=766")
    assert port.metadata() == {
        "protocol": "maxbotix", "sensor": "sonar", "device": "/dev/ttyUSB2", "baud": "9600",
        "range_unit": "cm", "max_range": "766",
    }  # fmt: skip
    radar = parse_record_port("alt=udp://[::1]:14550:mavlink,sensor=radar")
    assert (str(radar.endpoint), radar.sensor) == ("udp://[::1]:14550", "radar")
    assert parse_record_port("x=COM3:115200:novatel-oem").sensor == "gps"  # the protocol's first
    assert parse_play_port("imu=/dev/pts/7") == ("imu", parse_play_port("imu=/dev/pts/7")[1])
    assert parse_play_port("imu=/dev/ttyUSB0:921600")[1].baud == 921600
    assert parse_play_port("imu=pty")[1].kind == "pty" and str(parse_play_port("a=pty")[1]) == "pty"
    assert [parse_duration(t, "--split") for t in ("600", "90s", "10min", "2h", "1.5s")] == [
        600.0, 90.0, 600.0, 7200.0, 1.5,
    ]  # fmt: skip
    with pytest.raises(NavTuneError, match="more than 0"):
        parse_duration("0s", "--split")


# ------------------------------------------------------------------ bounded queues


def test_a_stalled_consumer_bounds_the_queue_and_the_drops_are_counted(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """A writer that stops taking reads (a disk stall): the queue keeps at most its bound,
    drops the newest reads, not the queued ones, counts them per port and warns once when
    the dropping starts and once when it ends; then it takes reads again."""
    q = ReadQueue(10_000, "writer")
    stalled = threading.Event()
    got: list[tuple[str, int, bytes]] = []

    def consume() -> None:
        stalled.wait()
        while (item := q.get(timeout=TIMEOUT_S)) is not None:
            got.append(item)

    consumer = threading.Thread(target=consume)
    consumer.start()
    caplog.set_level(logging.WARNING, logger="nav_tune.parsers.recording")
    accepted = [
        (port, i, bytes([i % 256]) * 100)
        for i in range(1000)
        for port in ("imu", "gps")
        if q.put((port, i, bytes([i % 256]) * 100))
    ]
    assert q.queued_bytes <= 10_000 and len(accepted) == 100
    assert [a[1] for a in accepted] == [i for i in range(50) for _ in (0, 1)]  # the oldest
    assert q.dropped_counts("imu") == (950, 95_000) and q.dropped_counts("gps") == (950, 95_000)
    stalled.set()
    while q.queued_bytes:
        time.sleep(0.01)
    assert q.put(("imu", 5000, b"after")) and q.dropped_counts("imu") == (950, 95_000)
    q.end()
    consumer.join(TIMEOUT_S)
    assert got == [*accepted, ("imu", 5000, b"after")]
    messages = [r.getMessage() for r in caplog.records]
    assert sum("imu: the writer is 0 MiB behind" in m for m in messages) == 1
    assert sum("gps: the writer is 0 MiB behind" in m for m in messages) == 1
    assert [m for m in messages if "caught up" in m] == [
        "port imu: the writer caught up; 950 reads were dropped"
    ]  # gps has not put a read since


def test_record_counts_the_reads_a_full_queue_drops(tmp_path: Path) -> None:
    """``record`` with a writer queue smaller than any read: every read is dropped from the
    file, and the summary says how many and how many bytes; the live status still counts
    them (the monitor's own queue has room)."""
    datagrams = [bytes([i]) * (20 + i) for i in range(30)]
    result, _ = _record_datagrams(tmp_path / "q.mcap", datagrams, queue_bytes=19)
    imu = result["ports"]["imu"]
    assert (imu["dropped_reads"], imu["dropped_bytes"]) == (30, sum(map(len, datagrams)))
    assert imu["reads"] == 0 and imu["bytes"] == sum(map(len, datagrams))
    assert reads_by_port(tmp_path / "q.mcap").get("imu", []) == []
