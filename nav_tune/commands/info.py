"""``nav-tune info``: what a log or capture contains."""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

from nav_tune import vehicle
from nav_tune.clock import fit_clock
from nav_tune.commands._inputs import add_log_arguments, load_inputs
from nav_tune.commands._text import say
from nav_tune.log import Log, Stream
from nav_tune.mcapio import RECOVERY_RECORD

INPUTS = ("log",)
OUTPUTS: tuple[str, ...] = ()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_log_arguments(parser, many=False)


def run(args: argparse.Namespace) -> dict[str, Any]:
    return summarize(load_inputs(args))


def _clock(stream: Stream) -> dict[str, Any] | None:
    """Sensor→host clock fit of a stream that carries its own time tags."""
    if "sensor_time_ns" not in stream.columns or len(stream) < 3:
        return None
    sensor = stream["sensor_time_ns"]
    if sensor.max() == sensor.min() or np.array_equal(sensor, stream.t_ns):
        return None  # no clock to align: the stream is already on sensor time
    return fit_clock(sensor, stream.t_ns).as_dict()


def _onboard(log: Log) -> dict[str, Any]:
    """Which onboard estimate and innovation record the log holds."""
    innovations: dict[str, list[str]] = {}
    for s in log.of_kind("onboard_innovation"):
        sensor = s.meta.get("sensor", "?")
        innovations.setdefault(sensor, []).append(s.meta.get("component", s.name))
    autopilot = log.vehicle.get(vehicle.AUTOPILOT)
    return {
        "estimates": [s.name for s in log.of_kind("onboard_estimate")],
        "source": next((s.meta.get("source", "") for s in log.of_kind("onboard_estimate")), ""),
        "filter": autopilot.get("filter", "") if isinstance(autopilot, dict) else "",
        "innovations": {k: sorted(set(v)) for k, v in sorted(innovations.items())},
    }


def summarize(log: Log) -> dict[str, Any]:
    """The JSON summary of ``log``: streams, ports, origin, vehicle facts, clock fits."""
    span = log.time_span_ns
    streams = {
        s.name: {
            "count": len(s),
            "rate_hz": round(s.rate_hz, 6),
            "duration_s": round(s.duration_s, 9),
            "columns": list(s.columns),
            **({"time_reference": s.meta["time_reference"]} if "time_reference" in s.meta else {}),
        }
        for s in log
    }
    clocks = {s.name: c for s in log if (c := _clock(s)) is not None}
    return {
        "onboard": _onboard(log),
        "duration_s": (span[1] - span[0]) * 1e-9 if span else 0.0,
        "origin": log.origin.as_dict() if log.origin else None,
        "streams": streams,
        "ports": {k: v.as_dict() for k, v in log.ports.items()},
        "clock": clocks,
        "vehicle": log.vehicle,
        "records": sorted(log.metadata),
        # MCAP inputs (or the sources of a log) that were cut short or damaged: what was lost
        "recovery": log.metadata.get(RECOVERY_RECORD, {}),
    }


def render(result: dict[str, Any], console: Console) -> None:
    streams = Table(title=f"streams ({result['duration_s']:.1f} s)", title_justify="left")
    for col in ("stream", "samples", "rate Hz", "duration s", "clock jitter ms"):
        streams.add_column(col, justify="left" if col == "stream" else "right")
    innovation_streams = 0
    for name, s in result["streams"].items():
        if name.startswith("onboard_innovation"):
            innovation_streams += 1
            continue
        clock = result["clock"].get(name)
        jitter = f"{clock['jitter_ms']:.3f}" if clock else ""
        streams.add_row(
            name, str(s["count"]), f"{s['rate_hz']:.2f}", f"{s['duration_s']:.2f}", jitter
        )
    console.print(streams)
    _render_onboard(result["onboard"], innovation_streams, console)
    ports = Table(title="ports", title_justify="left")
    for col in (
        "port",
        "protocol",
        "bytes",
        "frames",
        "crc errors",
        "skipped bytes",
        "truncated",
        "messages",
    ):
        ports.add_column(
            col, justify="right" if col not in ("port", "protocol", "messages") else "left"
        )
    for name, p in result["ports"].items():
        messages = _messages_summary(p["messages"])
        ports.add_row(
            name,
            p["protocol"],
            str(p["bytes"]),
            str(p["frames"]),
            str(p["crc_errors"]),
            str(p["skipped_bytes"]),
            str(p["truncated"]),
            messages,
        )
    if result["ports"]:
        console.print(ports)
    if result["origin"]:
        o = result["origin"]
        say(
            console,
            f"origin: {o['lat_deg']:.7f}° {o['lon_deg']:.7f}° {o['height_m']:.2f} m (WGS-84)",
        )
    _render_vehicle(result["vehicle"], console)
    for name, r in result["recovery"].items():
        console.print(
            f"recovered from a cut-off or damaged file: {name} ({r['kind']}), "
            f"{r['messages']} messages, {r['unreadable_bytes']} bytes unreadable, "
            f"{r['damaged_chunks']} damaged chunks"
        )


def _messages_summary(messages: dict[str, int], most: int = 8) -> str:
    """The ``most`` commonest message types of a port, the rest summed up."""
    ranked = sorted(messages.items(), key=lambda kv: (-kv[1], kv[0]))
    shown = ", ".join(f"{k} {v}" for k, v in sorted(ranked[:most]))
    rest = ranked[most:]
    return shown + (f", … {len(rest)} more types" if rest else "")


def _render_onboard(onboard: dict[str, Any], innovation_streams: int, console: Console) -> None:
    if not onboard["estimates"]:
        return
    what = ", ".join(onboard["estimates"])
    source = f" from {onboard['source']}" if onboard["source"] else ""
    filt = f" ({onboard['filter']})" if onboard["filter"] else ""
    say(console, f"onboard estimate{filt}: {what}{source}")
    if onboard["innovations"]:
        sensors = "; ".join(f"{k} {'/'.join(v)}" for k, v in onboard["innovations"].items())
        say(console, f"onboard innovations ({innovation_streams} streams): {sensors}")


def _render_vehicle(facts: dict[str, Any], console: Console) -> None:
    """Vehicle facts, the tunable ones (positions, delays, filter noise) as a table."""
    if not facts:
        return
    table = Table(title="vehicle facts (tunable starting values)", title_justify="left")
    table.add_column("fact")
    table.add_column("value", justify="right")
    noise = facts.get(vehicle.FILTER_NOISE, {})
    for key, value in sorted(facts.items()):
        if key not in (
            vehicle.FILTER_NOISE,
            vehicle.AUTOPILOT,
            vehicle.ORIGIN,
            vehicle.SENSOR_MODELS,
        ):
            table.add_row(key, _fmt(value))
    for key, value in sorted(noise.items() if isinstance(noise, dict) else []):
        table.add_row(f"filter_noise.{key}", _fmt(value))
    console.print(table)
    models = facts.get(vehicle.SENSOR_MODELS)
    if isinstance(models, dict):
        say(console, "sensor models: " + "; ".join(f"{k}: {v}" for k, v in models.items()))
    autopilot = facts.get(vehicle.AUTOPILOT)
    if isinstance(autopilot, dict):
        say(console, "autopilot: " + ", ".join(f"{k} {v}" for k, v in autopilot.items()))


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, list):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    if isinstance(value, dict):
        return ", ".join(f"{k}={_fmt(v)}" for k, v in value.items())
    return str(value)
