"""The report's HTML: one self-contained file, rendered from the numbers of :mod:`.data`.

plotly.js is embedded once (``include_plotlyjs=True``'s script, :func:`plotly_script`) and
each figure's JSON sits in its own ``<script type="application/json">`` with a stable id,
drawn by one small script at the end: no CDN, no request of any kind, and the same inputs
give the same bytes (no random div ids, no timestamp). The numbers themselves are embedded
too (``<script type="application/json" id="report-data">``: the ``--json`` object).

Escaping: every string goes into HTML text through :func:`esc` (``html.escape``), and every
JSON embedded in a script has ``<``, ``>`` and ``&`` written as ``\\u003c``, ``\\u003e``,
``\\u0026`` (:func:`script_json`), so no string from a log — a stream, port, message or
vehicle-fact name — can close the script or open a tag.
"""

from __future__ import annotations

import html
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from functools import cache
from typing import Any, Final

import plotly.io as pio

from nav_tune import __version__
from nav_tune.reports.data import sensor_label
from nav_tune.reports.figures import Plot

SECTIONS: Final = {
    "trajectory": "Trajectory",
    "sensors": "Per sensor",
    "tuning": "Tuning",
}
CSS: Final = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:0 auto;max-width:1200px;
padding:1em 2em;color:#222}
h1{font-size:1.6em;margin-bottom:.2em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}
table{border-collapse:collapse;margin:.6em 0;font-size:.9em}
th,td{border:1px solid #ddd;padding:.25em .6em;text-align:right;vertical-align:top}
th{background:#f4f4f4}td.l,th.l{text-align:left}
.warnings{background:#fff4e5;border-left:4px solid #f0a020;padding:.5em 1em}
.verdict{font-size:1.15em;font-weight:600}
tr.unexcited td{color:#999}
.note{color:#666;font-size:.9em}
.plot{min-height:300px;margin:.6em 0}
"""


def esc(value: Any) -> str:
    """``value`` as HTML text, escaped (quotes too: safe in attributes)."""
    return html.escape(str(value), quote=True)


def script_json(value: Any) -> str:
    """JSON text safe inside a ``<script>``: ``<``, ``>``, ``&`` as unicode escapes (the
    same JSON once parsed)."""
    text = json.dumps(value, sort_keys=True, ensure_ascii=False, allow_nan=False)
    return text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


@cache
def plotly_script() -> str:
    """plotly.js, embedded once: the script ``include_plotlyjs=True`` writes."""
    from plotly.offline import get_plotlyjs  # noqa: PLC0415 - 4 MB of text, read once

    return str(get_plotlyjs())


def fmt(value: Any, digits: int = 3) -> str:
    """A number for a table cell (None and NaN: "–"; lists comma-separated)."""
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        if not math.isfinite(value):
            return "–"
        return f"{value:.{digits}g}"
    if isinstance(value, list | tuple):
        return ", ".join(fmt(v, digits) for v in value)
    return str(value)


def table(headers: Sequence[str], rows: Iterable[Sequence[Any]], left: int = 1,
          row_class: Sequence[str] = ()) -> str:  # fmt: skip
    """An HTML table (every cell escaped); the first ``left`` columns left-aligned."""
    head = "".join(
        f'<th class="l">{esc(h)}</th>' if i < left else f"<th>{esc(h)}</th>"
        for i, h in enumerate(headers)
    )
    body = []
    for k, row in enumerate(rows):
        cls = f' class="{esc(row_class[k])}"' if k < len(row_class) and row_class[k] else ""
        cells = "".join(
            f'<td class="l">{esc(c)}</td>' if i < left else f"<td>{esc(c)}</td>"
            for i, c in enumerate(row)
        )
        body.append(f"<tr{cls}>{cells}</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def _warnings(data: Mapping[str, Any]) -> str:
    items = data["warnings"]
    if not items:
        return '<p class="note">No warnings.</p>'
    lis = "".join(f"<li>{esc(w)}</li>" for w in items)
    return f'<div class="warnings" id="warnings"><strong>Warnings</strong><ul>{lis}</ul></div>'


def _overview(data: Mapping[str, Any]) -> str:
    ov = data["overview"]
    parts = [
        f'<p class="verdict" id="verdict">{esc(ov["verdict"])}</p>',
        f"<p>Log <code>{esc(ov['log'])}</code>, {ov['duration_s']:.1f} s.</p>",
    ]
    if ov["origin"]:
        o = ov["origin"]
        parts.append(
            f"<p>Origin {o['lat_deg']:.7f}° {o['lon_deg']:.7f}°, {o['height_m']:.2f} m (WGS-84).</p>"
        )
    rows = []
    for name, s in ov["streams"].items():
        gaps = s.get("gaps") or {}
        gap = f"{gaps['count']} (longest {gaps['longest_s']:.2f} s)" if gaps.get("count") else "–"
        rows.append([name, s["count"], f"{s['rate_hz']:.2f}", f"{s['duration_s']:.1f}", gap])
    parts.append(
        "<h3>Streams</h3>" + table(("stream", "samples", "rate Hz", "duration s", "gaps"), rows)
    )
    if ov["ports"]:
        rows = [
            [name, p["protocol"], p["bytes"], p["frames"], p["crc_errors"], p["skipped_bytes"],
             p["truncated"], ", ".join(f"{k} {v}" for k, v in p["messages"].items())]
            for name, p in ov["ports"].items()
        ]  # fmt: skip
        headers = ("port", "protocol", "bytes", "frames", "CRC errors", "skipped bytes",
                   "truncated", "messages")  # fmt: skip
        parts.append("<h3>Parse statistics</h3>" + table(headers, rows, left=2))
    if ov["vehicle"]:
        rows = [
            [k, json.dumps(v, sort_keys=True, ensure_ascii=False)]
            for k, v in sorted(ov["vehicle"].items())
        ]
        parts.append("<h3>Vehicle</h3>" + table(("fact", "value"), rows, left=2))
    parts.append(_errors_table(data))
    return "\n".join(parts)


def _errors_table(data: Mapping[str, Any]) -> str:
    rows = []
    for e in data["estimates"].values():
        for against, err in e["errors"].items():
            rows.append([
                e["label"], against.replace("_", " "), fmt(err.get("position_rms_m")),
                fmt(err.get("horizontal_rms_m")), fmt(err.get("vertical_rms_m")),
                fmt(err.get("velocity_rms_mps")), fmt(err.get("attitude_rms_deg")),
                "/".join(fmt(err.get(f"{g}_within_3sigma"), 2)
                         for g in ("position", "velocity", "attitude")),
            ])  # fmt: skip
    if not rows:
        return (
            '<p class="note">No truth, onboard estimate or reference to measure errors against.</p>'
        )
    headers = ("estimate", "against", "position m", "horizontal m", "vertical m",
               "velocity m/s", "attitude °", "within 3σ (pos/vel/att)")  # fmt: skip
    return "<h3>Errors (RMS)</h3>" + table(headers, rows, left=2)


def _sensors(data: Mapping[str, Any]) -> str:
    rows = []
    for e in data["estimates"].values():
        for name, s in e["sensors"].items():
            other = ", ".join(f"{k} {v}" for k, v in s["other"].items()) or "–"
            rows.append([
                e["label"], sensor_label(name), s["updates"], s["accepted"], s["rejected"], other,
                fmt(s["rejected_fraction"], 2), fmt(s["mean_nis"]), s["nis_dof"],
                fmt(s["nis_in_bounds_fraction"], 2), fmt(s["autocorrelation_lag1"], 2),
            ])  # fmt: skip
    headers = ("estimate", "sensor", "updates", "accepted", "rejected", "other",
               "rejected share", "mean NIS", "dof", "NIS in χ² 95 %", "lag-1 autocorrelation")  # fmt: skip
    return table(headers, rows, left=2)


def _interval(ci: Any) -> str:
    if ci is None:
        return "–"
    if ci and isinstance(ci[0], list | type(None)):
        return "; ".join(_interval(c) for c in ci)
    return f"[{fmt(ci[0], 4)}, {fmt(ci[1], 4)}]"


def _tuning(data: Mapping[str, Any]) -> str:
    tune = data["tuning"]
    if tune is None:
        return '<p class="note">No tuned configuration given (report --tuned T.toml).</p>'
    parts = [f"<p>Tuned configuration <code>{esc(tune['config'])}</code>.</p>"]
    if not tune["sidecar"]:
        parts.append(
            '<p class="note">The tune result (T.tune.json, written by nav-tune tune -o T.toml '
            "beside the TOML) was not found: the table is read from the TOML's comments; the "
            "latency profiles and Allan deviation curves need the sidecar.</p>"
        )
    rows, classes = [], []
    for r in tune["parameters"]:
        excited = r["excited"] if isinstance(r["excited"], list) else [r["excited"]]
        rows.append([r["parameter"], r["unit"], fmt(r["value"], 4), _interval(r["ci95"]),
                     r["method"], fmt(r["excited"]), r["note"] if not all(excited) else ""])  # fmt: skip
        classes.append("" if all(excited) else "unexcited")
    headers = ("parameter", "unit", "value", "95 % interval", "method", "excited",
               "what would excite it")  # fmt: skip
    parts.append(table(headers, rows, left=2, row_class=classes))
    parts.append(_latency_table(tune.get("latency") or {}))
    compass = tune.get("compass")
    if compass:
        h, f = compass["heading_rms_deg"], compass["field_rms_ut"]
        parts.append(
            f"<h3>Magnetometer fit</h3><p>Against the {esc(compass['reference'])}'s attitude: "
            f"heading {fmt(h['before'])} → {fmt(h['after'])}° RMS, field magnitude residual "
            f"{fmt(f['before'])} → {fmt(f['after'])} µT RMS ({compass['readings']:,} readings, "
            f"{compass['outliers']:,} outliers; heading covered {fmt(compass['yaw_coverage_deg'])}°).</p>"
        )
        parts.append(_compass_table(tune.get("compass_terms") or []))
    if tune["warnings"]:
        lis = "".join(f"<li>{esc(w)}</li>" for w in tune["warnings"])
        parts.append(f"<h3>The tune's warnings</h3><ul>{lis}</ul>")
    return "\n".join(parts)


def _compass_table(terms: Sequence[Mapping[str, Any]]) -> str:
    rows = [[t["term"], t["unit"], fmt(t["value"], 4), _interval(t["ci95"]), t["method"],
             fmt(t["excited"]), t["note"]] for t in terms]  # fmt: skip
    headers = ("term", "unit", "value", "95 % interval", "method", "excited",
               "what would excite it")  # fmt: skip
    classes = ["" if t["excited"] else "unexcited" for t in terms]
    return f'<div id="compass-terms">{table(headers, rows, left=2, row_class=classes)}</div>'


def _latency_table(latency: Mapping[str, Any]) -> str:
    """The GPS latencies three ways (ms) and whether their intervals agree."""
    rows = []
    for name, found in (latency.get("latencies") or {}).items():
        for method, est in found["methods"].items():
            ci = [1e3 * b for b in est["ci95"]] if est["ci95"] else None
            rows.append([sensor_label(name.removesuffix("_latency_s")), method,
                         fmt(1e3 * est["value"], 4), _interval(ci), fmt(est["excited"]),
                         fmt(found["agree"])])  # fmt: skip
    if not rows:
        return ""
    headers = ("latency", "method", "value ms", "95 % interval ms", "excited", "methods agree")
    note = f'<p class="note">Smoother: {esc(latency.get("smoother", ""))}.</p>'
    return (
        '<h3>GPS latency, three methods</h3><div id="latency-methods">'
        f"{table(headers, rows, left=2)}</div>{note}"
    )


def _plot_div(plot: Plot) -> str:
    figure = json.loads(pio.to_json(plot.figure, validate=False, pretty=False))
    return (
        f'<div class="plot" id="{esc(plot.id)}" data-title="{esc(plot.title)}"></div>'
        f'<script type="application/json" id="{esc(plot.id)}-data">{script_json(figure)}</script>'
    )


DRAW: Final = """
document.querySelectorAll("div.plot").forEach(function (div) {
  var fig = JSON.parse(document.getElementById(div.id + "-data").textContent);
  Plotly.newPlot(div, fig.data, fig.layout, {responsive: true, displaylogo: false});
});
"""


def render(data: Mapping[str, Any], plots: Sequence[Plot]) -> str:
    """The whole page."""
    by_section: dict[str, list[str]] = {s: [] for s in SECTIONS}
    for p in plots:
        by_section[p.section].append(_plot_div(p))
    title = f"nav_tune report: {data['overview']['log']}"
    body = [
        f"<h1>{esc(title)}</h1>",
        f'<p class="note">nav_tune {esc(__version__)}</p>',
        _warnings(data),
        '<h2 id="overview">Overview</h2>',
        _overview(data),
        '<h2 id="trajectory">Trajectory</h2>',
        *by_section["trajectory"],
        '<h2 id="sensors">Per sensor</h2>',
        _sensors(data),
        *by_section["sensors"],
        '<h2 id="tuning">Tuning</h2>',
        _tuning(data),
        *by_section["tuning"],
    ]
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>{esc(title)}</title><style>{CSS}</style>"
        f"<script>{plotly_script()}</script></head><body>\n"
        + "\n".join(body)
        + f'\n<script type="application/json" id="report-data">{script_json(data)}</script>'
        + f"\n<script>{DRAW}</script>\n</body></html>\n"
    )
