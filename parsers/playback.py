"""Play a raw capture back into ports with its recorded timing (``nav-tune play``).

Each port's reads are written to its :class:`~nav_tune.parsers.ports.Sink` by a thread of
its own, read ``i`` at ``start + (t_i − t_0) / speed`` on the monotonic clock, where
``t_0`` is the capture's first read on any port (so the ports keep their relative
timing) and ``start`` comes once every sink is open (a TCP port has its client) plus
:data:`LEAD_S`, so that the threads' start-up is not counted as lateness. With ``loop``
the capture starts again one median read interval after its last read, until stopped.

Lateness is the monotonic time at which a write returned minus its scheduled time (a
thread sleeps until the scheduled time, so it is never early by more than the clock's
wake-up error); its p50, p99 and maximum are reported per port and over all ports.
The whole capture is held in memory (a read costs its bytes plus ~100 bytes).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nav_tune.errors import NavTuneError
from nav_tune.parsers.capture import RawCapture
from nav_tune.parsers.ports import Endpoint, PortLostError, PtySink, Sink, TcpSink, open_sink

log_ = logging.getLogger(__name__)

LEAD_S = 0.1  # s between the last sink opening and the first scheduled write
DEFAULT_BAUD = 115200  # bit/s for a serial port whose capture channel names none
_NS = 1_000_000_000


@dataclass
class PortPlay:
    """One port's recorded reads (host times ns, bytes) and what playing them did."""

    name: str
    t_ns: list[int]
    data: list[bytes]
    lateness_ns: list[int] = field(default_factory=list)
    written: int = 0
    bytes: int = 0
    lost: str | None = None


def load_ports(path: Path, names: list[str]) -> tuple[dict[str, PortPlay], dict[str, str]]:
    """The reads of ports ``names`` of the capture at ``path`` (file order: each port's
    byte order) and each port's recorded ``baud`` ("" when not recorded)."""
    capture = RawCapture(path)
    known = {p.name: p for p in capture.ports}
    missing = [n for n in names if n not in known]
    if missing:
        raise NavTuneError(
            f"{path}: no port {', '.join(missing)} (it has: {', '.join(known) or 'none'})"
        )
    plays = {n: PortPlay(n, [], []) for n in names}
    for port, t_ns, data in capture.chunks():
        if port.name in plays:
            plays[port.name].t_ns.append(t_ns)
            plays[port.name].data.append(data)
    return plays, {n: known[n].metadata.get("baud", "") for n in names}


def _loop_period_ns(plays: Mapping[str, PortPlay]) -> int:
    """Span of one pass: first to last read, plus the median interval between reads."""
    times = np.sort(np.concatenate([np.asarray(p.t_ns, dtype=np.int64) for p in plays.values()]))
    gaps = np.diff(times)
    gap = int(np.median(gaps)) if gaps.size else _NS
    return int(times[-1] - times[0]) + max(gap, 1)


def play_port(
    play: PortPlay,
    sink: Sink,
    schedule: tuple[int, int, float, int | None],
    stop: threading.Event,
) -> None:
    """Write ``play``'s reads at their times: ``schedule`` = (start monotonic ns, t_0 ns,
    speed, loop period ns or None for one pass)."""
    start, t0, speed, period = schedule
    rounds = 0
    while not stop.is_set():
        offset = 0 if period is None else rounds * period
        for t_ns, data in zip(play.t_ns, play.data, strict=True):
            due = start + round((t_ns - t0 + offset) / speed)
            wait = due - time.monotonic_ns()
            if (wait > 0 and stop.wait(wait / _NS)) or stop.is_set():
                return
            try:
                sink.write(data)
            except PortLostError as exc:
                play.lost = str(exc)
                log_.warning("port %s: %s; the other ports go on", play.name, exc)
                return
            play.lateness_ns.append(time.monotonic_ns() - due)
            play.written += 1
            play.bytes += len(data)
        if period is None:
            return
        rounds += 1


def open_sinks(
    targets: Mapping[str, Endpoint],
    bauds: Mapping[str, str],
    stop: threading.Event,
    waiting: Callable[[str, Endpoint], None] | None = None,
) -> dict[str, Sink]:
    """Open every target, or none; a TCP one waits for its client (``waiting(name,
    endpoint)`` is called first, to tell the user)."""
    sinks: dict[str, Sink] = {}
    try:
        for name, endpoint in targets.items():
            baud = int(bauds[name]) if bauds.get(name, "").isdigit() else DEFAULT_BAUD
            try:
                sinks[name] = open_sink(endpoint, baud)
            except NavTuneError as exc:
                raise NavTuneError(f"port {name}: {exc}") from None
        for name, sink in sinks.items():
            if isinstance(sink, TcpSink | PtySink):
                if waiting is not None:
                    waiting(name, sink.endpoint)
                if not sink.accept(stop):
                    raise NavTuneError(f"port {name}: stopped before a client connected")
    except BaseException:
        for s in sinks.values():
            s.close()
        raise
    return sinks


def _percentiles_ms(lateness_ns: list[int]) -> dict[str, float | None]:
    if not lateness_ns:
        return {"p50": None, "p99": None, "max": None}
    late = np.asarray(lateness_ns, dtype=np.float64) / 1e6
    return {
        "p50": float(np.percentile(late, 50)),
        "p99": float(np.percentile(late, 99)),
        "max": float(late.max()),
    }


def play(
    path: Path,
    targets: Mapping[str, Endpoint],
    *,
    speed: float = 1.0,
    loop: bool = False,
    stop: threading.Event | None = None,
    waiting: Callable[[str, Endpoint], None] | None = None,
) -> dict[str, Any]:
    """Play the ports ``targets`` names of the capture ``path`` into those endpoints at
    ``speed`` × the recorded timing (until ``stop`` with ``loop``); the summary
    ``nav-tune play --json`` prints, lateness in ms. ``waiting`` as :func:`open_sinks`."""
    if not (speed > 0 and np.isfinite(speed)):
        raise NavTuneError(f"--speed must be more than 0, got {speed}")
    stop = stop if stop is not None else threading.Event()
    plays, bauds = load_ports(path, list(targets))
    if not any(p.t_ns for p in plays.values()):
        raise NavTuneError(f"{path}: the ports {', '.join(targets)} hold no reads")
    sinks = open_sinks(targets, bauds, stop, waiting)
    targets = {  # a pty is named by the slave path it got
        n: s.endpoint if isinstance(s, PtySink) else targets[n] for n, s in sinks.items()
    }
    t0 = min(p.t_ns[0] for p in plays.values() if p.t_ns)
    period = _loop_period_ns(plays) if loop else None
    start = time.monotonic_ns() + round(LEAD_S * _NS)
    threads = [
        threading.Thread(
            target=play_port,
            args=(plays[n], sinks[n], (start, t0, speed, period), stop),
            name=f"nav-tune play {n}",
            daemon=True,
        )
        for n in targets
    ]
    try:
        for t in threads:
            t.start()
        while any(t.is_alive() for t in threads):
            stop.wait(0.2)
            if stop.is_set():
                break
        for t in threads:
            t.join()
    finally:
        stop.set()
        for s in sinks.values():
            s.close()
    elapsed_s = (time.monotonic_ns() - start) / _NS
    return _summary(path, plays=plays, targets=targets, speed=speed, loop=loop, elapsed_s=elapsed_s)


def _summary(
    path: Path,
    *,
    plays: Mapping[str, PortPlay],
    targets: Mapping[str, Endpoint],
    speed: float,
    loop: bool,
    elapsed_s: float,
) -> dict[str, Any]:
    ports = {
        n: {
            "target": str(targets[n]),
            "reads": len(p.t_ns),
            "written": p.written,
            "bytes": p.bytes,
            "lateness_ms": _percentiles_ms(p.lateness_ns),
            "lost": p.lost,
        }
        for n, p in plays.items()
    }
    everything = [x for p in plays.values() for x in p.lateness_ns]
    return {
        "capture": str(path),
        "speed": speed,
        "loop": loop,
        "duration_s": elapsed_s,
        "complete": all(p.written >= len(p.t_ns) for p in plays.values()),
        "ports": ports,
        "lateness_ms": _percentiles_ms(everything),
    }
