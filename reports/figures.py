"""The report's plots (plotly figures), each with a stable id and a title.

Decimated for display only (:func:`display_index`: at most :data:`DISPLAY_POINTS` points a
trace, the first and last sample kept), in float32 (plotly packs numpy arrays as typed
binary; a 30-minute flight's report stays a few MB); the numbers of :mod:`.data` are computed
on the full data. Times are seconds from the log start, positions NED about the log origin
(m), attitude as roll, pitch, yaw (deg, ZYX Euler of the body→NED quaternion), the bands
±3σ of the filter's own covariance. Every text that can come from a file (a sensor name of
an estimate file) is HTML-escaped here: plotly draws its text as markup.
"""

from __future__ import annotations

import html
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots
from scipy.spatial.transform import Rotation

from nav_tune.estimatefile import estimate_stream
from nav_tune.estimation import F64, ReplayResult
from nav_tune.log import Stream
from nav_tune.metrics import errors_against
from nav_tune.reports.data import (
    ReportInputs,
    as_list,
    autocorrelation,
    nis_bounds,
    normalized_innovations,
    sensor_label,
)
from nav_tune.series import strided_index
from nav_tune.tuning.allan import WALK_READ_TAU_S, WHITE_READ_TAU_S

DISPLAY_POINTS: Final = 1500
COLOURS: Final = {
    "replay": "#1f77b4",
    "reference": "#2ca02c",
    "tuned": "#d62728",
    "truth": "#111111",
    "onboard_estimate": "#ff7f0e",
}
NAMES: Final = {
    "replay": "replay",
    "reference": "reference (smoother)",
    "tuned": "replay, tuned",
    "truth": "truth",
    "onboard_estimate": "onboard estimate",
}
NIS_WINDOW: Final = 20  # updates averaged in the NIS plot's moving mean


@dataclass(frozen=True)
class Plot:
    """One figure of the report: its section, a stable id (the page's div), its title."""

    section: str
    id: str
    title: str
    figure: go.Figure


def text(value: str) -> str:
    """A string for plotly's text (titles, trace names): HTML-escaped."""
    return html.escape(value, quote=True)


def display_index(n: int, points: int = DISPLAY_POINTS) -> np.ndarray:
    """Indices of at most about ``points`` of ``n`` samples, evenly strided, the last kept
    (:func:`nav_tune.series.strided_index`)."""
    return strided_index(n, points)


def _f32(x: Any) -> np.ndarray:
    return np.asarray(x, dtype=np.float32)


def _seconds(t_ns: np.ndarray, t0_ns: int) -> F64:
    return np.asarray((t_ns - np.int64(t0_ns)).astype(np.float64) * 1e-9, dtype=np.float64)


def _euler_deg(q_wxyz: F64) -> F64:
    """Roll, pitch, yaw (deg) of body→NED quaternions; NaN rows stay NaN."""
    out = np.full((len(q_wxyz), 3), np.nan)
    ok = np.isfinite(q_wxyz).all(axis=1) & (np.linalg.norm(q_wxyz, axis=1) > 0)
    if ok.any():
        rot = Rotation.from_quat(q_wxyz[ok][:, [1, 2, 3, 0]])
        out[ok] = rot.as_euler("ZYX", degrees=True)[:, ::-1]
    return out


@dataclass(frozen=True)
class Track:
    """One trajectory to overlay: its role (a key of :data:`COLOURS`), time (s from the log
    start), NED position (m), velocity (m/s), roll/pitch/yaw (deg)."""

    role: str
    t_s: F64
    position: F64
    velocity: F64
    euler_deg: F64


def _track(role: str, stream: Mapping[str, np.ndarray], t0_ns: int) -> Track:
    p = np.stack([stream[c] for c in ("pn_m", "pe_m", "pd_m")], axis=1)
    v = np.stack([stream[c] for c in ("vn_mps", "ve_mps", "vd_mps")], axis=1)
    q = np.stack([stream[c] for c in ("qw", "qx", "qy", "qz")], axis=1)
    return Track(role, _seconds(stream["t_ns"], t0_ns), p, v, _euler_deg(q))


def tracks(inputs: ReportInputs, results: Mapping[str, ReplayResult], t0_ns: int) -> list[Track]:
    """The estimates (replay, reference, tuned), the truth and the onboard estimate."""
    out = [_track(role, estimate_stream(r).columns, t0_ns) for role, r in results.items()]
    for name in ("truth", "onboard_estimate"):
        s = inputs.log.streams.get(name)
        if s is not None and len(s):
            out.append(_track(name, s.columns, t0_ns))
    return out


def _line(x: Any, y: Any, role: str, *, name: str = "", show: bool = True, **kw: Any) -> go.Scatter:
    idx = display_index(len(x))
    return go.Scatter(
        x=_f32(np.asarray(x)[idx]), y=_f32(np.asarray(y)[idx]), mode="lines",
        name=text(name or NAMES[role]), legendgroup=role, showlegend=show,
        line={"color": COLOURS.get(role, "#7f7f7f"), "width": 1.2}, **kw,
    )  # fmt: skip


def _band(
    fig: go.Figure, row: int, t: F64, centre: F64, sigma: F64, *, role: str, show: bool
) -> None:
    """±3σ about ``centre`` as a filled band (two traces) in subplot ``row``."""
    idx = display_index(len(t))
    colour = COLOURS[role]
    lo, hi = centre - 3.0 * sigma, centre + 3.0 * sigma
    common = {"mode": "lines", "line": {"width": 0, "color": colour}, "legendgroup": f"{role}-3s",
              "hoverinfo": "skip"}  # fmt: skip
    fig.add_trace(go.Scatter(x=_f32(t[idx]), y=_f32(hi[idx]), showlegend=False, **common),
                  row=row, col=1)  # fmt: skip
    fig.add_trace(
        go.Scatter(x=_f32(t[idx]), y=_f32(lo[idx]), fill="tonexty", opacity=0.25,
                   fillcolor=_rgba(colour, 0.2), name=text(f"{NAMES[role]} ±3σ"),
                   showlegend=show, **common),
        row=row, col=1,
    )  # fmt: skip


def _rgba(hex_colour: str, alpha: float) -> str:
    r, g, b = (int(hex_colour[i : i + 2], 16) for i in (1, 3, 5))
    return f"rgba({r},{g},{b},{alpha})"


def _figure() -> go.Figure:
    """An empty figure without plotly's default template (applying a template to every
    figure cost 0.4 s each; the style is set in :func:`_layout` instead)."""
    return go.Figure(layout={"template": "none"})


def _subplots(**kw: Any) -> go.Figure:
    return make_subplots(figure=_figure(), **kw)


def _layout(fig: go.Figure, title: str, height: int = 420) -> go.Figure:
    fig.update_layout(
        title={"text": text(title)}, height=height, paper_bgcolor="white",
        plot_bgcolor="white", font={"size": 12},
        margin={"l": 60, "r": 20, "t": 50, "b": 40},
        # Below the x axis's title (which takes about 60 px) whatever the figure's height.
        legend={"orientation": "h", "y": -min(0.3, 75.0 / height)},
    )  # fmt: skip
    grid = {"showgrid": True, "gridcolor": "#e8e8e8", "zeroline": False, "linecolor": "#999999"}
    fig.update_xaxes(**grid)
    fig.update_yaxes(**grid)
    return fig


def plan(ts: Sequence[Track]) -> go.Figure:
    """X–Y plan: east against north (m), equal axes."""
    fig = _figure()
    for tr in ts:
        fig.add_trace(_line(tr.position[:, 1], tr.position[:, 0], tr.role))
    fig.update_xaxes(title_text="east (m)")
    fig.update_yaxes(title_text="north (m)", scaleanchor="x", scaleratio=1)
    return _layout(fig, "plan (north against east)", 520)


def altitude(ts: Sequence[Track]) -> go.Figure:
    fig = _figure()
    for tr in ts:
        fig.add_trace(_line(tr.t_s, -tr.position[:, 2], tr.role))
    fig.update_xaxes(title_text="time (s)")
    fig.update_yaxes(title_text="height above the origin (m)")
    return _layout(fig, "altitude", 360)


def _against_time(
    ts: Sequence[Track], results: Mapping[str, ReplayResult], what: str, *,
    labels: Sequence[str], unit: str, title: str,
) -> go.Figure:  # fmt: skip
    """Three components against time, one subplot each, the replay's ±3σ band (for the
    attitude: the σ of the attitude error about N, E, D shown on roll, pitch, yaw — the
    same axes near level flight)."""
    fig = _subplots(rows=3, cols=1, shared_xaxes=True, vertical_spacing=0.04)
    replay = results["replay"]
    t_replay = next(tr.t_s for tr in ts if tr.role == "replay")
    sigma = {
        "position": np.sqrt(replay.p_diag[:, 0:3]),
        "velocity": np.sqrt(replay.p_diag[:, 3:6]),
        "attitude": np.degrees(np.sqrt(replay.att_var)),
    }[what]
    for axis in range(3):
        row = axis + 1
        centre = _component(next(tr for tr in ts if tr.role == "replay"), what, axis)
        _band(fig, row, t_replay, centre, sigma[:, axis], role="replay", show=axis == 0)
        for tr in ts:
            fig.add_trace(_line(tr.t_s, _component(tr, what, axis), tr.role, show=axis == 0),
                          row=row, col=1)  # fmt: skip
        fig.update_yaxes(title_text=f"{labels[axis]} ({unit})", row=row, col=1)
    fig.update_xaxes(title_text="time (s)", row=3, col=1)
    return _layout(fig, title, 640)


def _component(tr: Track, what: str, axis: int) -> F64:
    if what == "position":
        return tr.position[:, axis]
    if what == "velocity":
        return tr.velocity[:, axis]
    return tr.euler_deg[:, axis]


def biases(result: ReplayResult, t_s: F64) -> go.Figure:
    """Accelerometer and gyro biases and the terrain height, with ±3σ."""
    fig = _subplots(rows=3, cols=1, shared_xaxes=True, vertical_spacing=0.06,
                        subplot_titles=("accelerometer bias (m/s²)", "gyro bias (deg/s)",
                                        "terrain height state (m, down)"))  # fmt: skip
    groups = (
        (1, range(10, 13), 1.0),
        (2, range(13, 16), math.degrees(1.0)),
        (3, range(16, 17), 1.0),
    )
    names = ("x", "y", "z")
    palette = ("#1f77b4", "#ff7f0e", "#2ca02c")
    for row, cols, scale in groups:
        for k, i in enumerate(cols):
            x = result.x[:, i] * scale
            s = np.sqrt(result.p_diag[:, i]) * scale
            idx = display_index(len(t_s))
            colour = palette[k]
            label = ("accel " + names[k], "gyro " + names[k], "terrain")[row - 1]
            fig.add_trace(go.Scatter(x=_f32(t_s[idx]), y=_f32((x + 3 * s)[idx]), mode="lines",
                                     line={"width": 0.5, "color": colour, "dash": "dot"},
                                     showlegend=False, hoverinfo="skip"), row=row, col=1)  # fmt: skip
            fig.add_trace(go.Scatter(x=_f32(t_s[idx]), y=_f32((x - 3 * s)[idx]), mode="lines",
                                     line={"width": 0.5, "color": colour, "dash": "dot"},
                                     showlegend=False, hoverinfo="skip"), row=row, col=1)  # fmt: skip
            fig.add_trace(go.Scatter(x=_f32(t_s[idx]), y=_f32(x[idx]), mode="lines",
                                     name=f"{label} (±3σ dotted)", line={"color": colour},
                                     showlegend=True), row=row, col=1)  # fmt: skip
    fig.update_xaxes(title_text="time (s)", row=3, col=1)
    return _layout(fig, "biases and terrain (replay)", 700)


def innovations(sensor: str, result: ReplayResult, t_shift_s: float) -> go.Figure:
    """One sensor's innovation components with ±3√S_ii; rejected updates as crosses."""
    innov = result.innovations[sensor]
    y = np.asarray(innov.innovation, dtype=np.float64).reshape(len(innov), -1)
    dim = y.shape[1]
    s = np.asarray(innov.s, dtype=np.float64).reshape(len(innov), dim, dim)
    t = innov.t_s + t_shift_s
    fig = _subplots(rows=dim, cols=1, shared_xaxes=True, vertical_spacing=0.05)
    accepted = innov.accepted
    for i in range(dim):
        row = i + 1
        bound = 3.0 * np.sqrt(s[:, i, i])
        idx = display_index(len(t))
        for sign in (1.0, -1.0):
            fig.add_trace(go.Scatter(x=_f32(t[idx]), y=_f32(sign * bound[idx]), mode="lines",
                                     line={"color": "#999999", "width": 1, "dash": "dash"},
                                     name="±3√S", legendgroup="bound",
                                     showlegend=i == 0 and sign > 0), row=row, col=1)  # fmt: skip
        ok = np.flatnonzero(accepted)
        sub = ok[display_index(len(ok))]
        fig.add_trace(go.Scatter(x=_f32(t[sub]), y=_f32(y[sub, i]), mode="markers",
                                 marker={"size": 3, "color": COLOURS["replay"]},
                                 name="accepted", legendgroup="acc", showlegend=i == 0),
                      row=row, col=1)  # fmt: skip
        bad = np.flatnonzero(~accepted)
        if len(bad):
            sub = bad[display_index(len(bad))]
            fig.add_trace(go.Scatter(x=_f32(t[sub]), y=_f32(y[sub, i]), mode="markers",
                                     marker={"size": 5, "color": COLOURS["tuned"], "symbol": "x"},
                                     name="not accepted", legendgroup="rej", showlegend=i == 0),
                          row=row, col=1)  # fmt: skip
        fig.update_yaxes(title_text=f"component {i}", row=row, col=1)
    fig.update_xaxes(title_text="time (s)", row=dim, col=1)
    return _layout(fig, f"{sensor_label(sensor)}: innovations and ±3√S", 220 + 160 * dim)


def nis(sensor: str, result: ReplayResult, t_shift_s: float) -> go.Figure:
    """NIS of the accepted updates against the 95 % χ² interval of one NIS, and its moving
    mean over :data:`NIS_WINDOW` updates against that mean's interval."""
    innov = result.innovations[sensor]
    dim = int(np.asarray(innov.innovation).reshape(len(innov), -1).shape[1])
    ok = innov.accepted
    t, values = innov.t_s[ok] + t_shift_s, np.asarray(innov.nis, dtype=np.float64)[ok]
    fig = _figure()
    idx = display_index(len(t))
    fig.add_trace(go.Scatter(x=_f32(t[idx]), y=_f32(values[idx]), mode="markers",
                             marker={"size": 3, "color": COLOURS["replay"]}, name="NIS"))  # fmt: skip
    n = min(NIS_WINDOW, len(values))
    if n >= 1:
        mean = np.convolve(values, np.ones(n) / n, mode="valid")
        tm = t[n - 1 :]
        idx = display_index(len(tm))
        fig.add_trace(go.Scatter(x=_f32(tm[idx]), y=_f32(mean[idx]), mode="lines",
                                 line={"color": COLOURS["tuned"]},
                                 name=f"mean of {n} updates"))  # fmt: skip
        lo_n, hi_n = (float(b) / n for b in nis_bounds(n * dim))
        for b, label in ((lo_n, "lower"), (hi_n, "upper")):
            fig.add_hline(y=b, line={"color": COLOURS["tuned"], "dash": "dot", "width": 1},
                          annotation_text=f"95 % of the mean ({label})")  # fmt: skip
    lo, hi = nis_bounds(dim)
    for b in (lo, hi):
        fig.add_hline(y=b, line={"color": "#999999", "dash": "dash", "width": 1})
    fig.add_hline(y=dim, line={"color": "#555555", "width": 1}, annotation_text=f"expected {dim}")
    fig.update_xaxes(title_text="time (s)")
    fig.update_yaxes(title_text="NIS", type="log")
    return _layout(fig, f"{sensor_label(sensor)}: NIS against χ²({dim}) 95 % bounds", 380)


def whiteness(sensor: str, result: ReplayResult) -> go.Figure:
    """Autocorrelation of each normalized innovation component, lags 0–20, ±1.96/√n."""
    innov = result.innovations[sensor]
    z = normalized_innovations(innov)
    fig = _figure()
    for i in range(z.shape[1]):
        r = autocorrelation(z[:, i])
        fig.add_trace(go.Bar(x=np.arange(len(r)), y=_f32(r), name=f"component {i}"))
    if len(z):
        bound = 1.96 / math.sqrt(len(z))
        for b in (bound, -bound):
            fig.add_hline(y=b, line={"color": "#999999", "dash": "dash", "width": 1})
    fig.update_xaxes(title_text="lag (updates)")
    fig.update_yaxes(title_text="autocorrelation")
    return _layout(fig, f"{sensor_label(sensor)}: innovation autocorrelation (±1.96/√n)", 340)


def before_after(
    inputs: ReportInputs, results: Mapping[str, ReplayResult], t0_ns: int
) -> go.Figure | None:
    """Position and attitude error norms of the replay (input configuration) and the tuned
    replay against the truth, else against the reference; None without either."""
    against_name, against = _against(inputs)
    if against is None:
        return None
    fig = _subplots(rows=2, cols=1, shared_xaxes=True, vertical_spacing=0.06,
                        subplot_titles=(f"position error against the {against_name} (m)",
                                        f"attitude error against the {against_name} (deg)"))  # fmt: skip
    for role in ("replay", "tuned"):
        err = errors_against(estimate_stream(results[role]).columns, against)
        if len(err) == 0:
            continue
        t = _seconds(err.t_ns, t0_ns)
        name = "input configuration" if role == "replay" else "tuned configuration"
        fig.add_trace(_line(t, np.linalg.norm(err.position, axis=1), role, name=name), row=1, col=1)
        fig.add_trace(
            _line(t, np.degrees(err.angle_rad), role, name=name, show=False), row=2, col=1
        )
    fig.update_xaxes(title_text="time (s)", row=2, col=1)
    return _layout(fig, "before and after tuning: errors", 560)


def _against(inputs: ReportInputs) -> tuple[str, Stream | Mapping[str, np.ndarray] | None]:
    truth = inputs.log.streams.get("truth")
    if truth is not None and len(truth):
        return "truth", truth
    if inputs.reference is not None:
        return "reference", inputs.reference["estimate"].columns
    return "", None


METHOD_COLOURS: Final = {
    "likelihood": COLOURS["replay"],
    "smoother": COLOURS["reference"],
    "xcorr": COLOURS["onboard_estimate"],
}
METHOD_NAMES: Final = {
    "likelihood": "likelihood",
    "smoother": "smoother (GPS time offsets)",
    "xcorr": "cross-correlation",
}
AGREEMENT: Final = {True: "the methods agree", False: "the methods do NOT agree", None: ""}


def latency_profiles(
    curves: Mapping[str, Any], latency: Mapping[str, Any]
) -> Iterator[tuple[str, go.Figure]]:
    """The likelihood profile of each GPS latency (ms) with the three methods' estimates
    marked: a dashed line at each value and, above the curve, the value with its 95 %
    interval; the title says whether the intervals agree, a note why a method is missing.
    ``latency``: :func:`~nav_tune.reports.data.latency_methods`."""
    for name, c in sorted((curves.get("latency_profiles") or {}).items()):
        fig = _figure()
        grid = np.asarray(c["grid_s"], dtype=np.float64) * 1e3
        fig.add_trace(go.Scatter(x=grid, y=c["rise"], mode="lines+markers",
                                 name="−log L rise (profile)", line={"color": COLOURS["replay"]}))  # fmt: skip
        fig.add_hline(y=1.920729410347062, line={"dash": "dot", "color": "#999999"},
                      annotation_text="½χ²₁(95 %)")  # fmt: skip
        found = (latency.get("latencies") or {}).get(name) or {"methods": {}, "agree": None}
        top = max([*c["rise"], 1.920729410347062])
        for k, method in enumerate(m for m in METHOD_NAMES if m in found["methods"]):
            _method_mark(fig, method, found["methods"][method], y=top * (1.15 + 0.15 * k))
        if "smoother" not in found["methods"]:
            fig.add_annotation(text=text(f"smoother: {latency.get('smoother', '')}"),
                               xref="paper", yref="paper", x=0.0, y=1.0, showarrow=False,
                               xanchor="left", font={"size": 10, "color": "#666666"})  # fmt: skip
        fig.update_xaxes(title_text="latency (ms)")
        fig.update_yaxes(title_text="rise of −log L above its minimum")
        what = sensor_label(name.removesuffix("_latency_s"))
        verdict = AGREEMENT[found["agree"]]
        title = f"{what} latency: likelihood profile and the methods' estimates" + (
            f" — {verdict}" if verdict else ""
        )
        yield name, _layout(fig, title, 420)


def _method_mark(fig: go.Figure, method: str, est: Mapping[str, Any], *, y: float) -> None:
    """One method's latency (s in ``est``, drawn in ms): a dashed vertical line and a marker
    at height ``y`` with its 95 % interval as a horizontal error bar."""
    value = float(est["value"]) * 1e3
    colour = METHOD_COLOURS[method]
    ci = est.get("ci95")
    label = f"{METHOD_NAMES[method]} {value:.1f} ms"
    error: dict[str, Any] = {"visible": False}
    if ci is not None and est["excited"]:
        lo, hi = (float(b) * 1e3 for b in ci)
        label += f", 95 % [{lo:.1f}, {hi:.1f}]"
        error = {"type": "data", "symmetric": False, "array": [hi - value],
                 "arrayminus": [value - lo], "color": colour, "thickness": 1.5}  # fmt: skip
    elif not est["excited"]:
        label += " (not excited: the prior)"
    fig.add_vline(x=value, line={"color": colour, "dash": "dash", "width": 1})
    fig.add_trace(go.Scatter(x=[value], y=[y], mode="markers", error_x=error, name=text(label),
                             marker={"color": colour, "size": 8}))  # fmt: skip


AXIS_COLOURS: Final = {"x": "#1f77b4", "y": "#ff7f0e", "z": "#2ca02c"}


def allan(curves: Mapping[str, Any], values: Mapping[str, Any]) -> go.Figure | None:
    """Allan deviation of the six IMU axes on the longest static stretch (log-log), with the
    lines the tune read its values on: σ = N/√τ over the white-noise fit range, N marked at
    τ = 1 s, and σ = K·√(τ/3) over the random-walk range, K marked at τ = 3 s (``values``:
    the tune's ``allan`` parameters; an axis without a range has no line)."""
    items = curves.get("allan") or []
    if not items:
        return None
    fig = _subplots(rows=1, cols=2, subplot_titles=("accelerometer (m/s²)", "gyro (rad/s)"))
    for c in items:
        col = 1 if c["sensor"] == "accel" else 2
        colour = AXIS_COLOURS.get(c["axis"], "#555555")
        group = f"{c['sensor']}-{c['axis']}"
        fig.add_trace(go.Scatter(x=c["tau_s"], y=c["adev"], mode="lines+markers",
                                 marker={"size": 3}, line={"color": colour}, legendgroup=group,
                                 name=text(f"{c['sensor']} {c['axis']}"),
                                 error_y={"type": "data", "symmetric": False,
                                          "array": [h - a for h, a in zip(c["hi"], c["adev"], strict=True)],
                                          "arrayminus": [a - lo for lo, a in zip(c["lo"], c["adev"], strict=True)],
                                          "thickness": 0.5}),
                      row=1, col=col)  # fmt: skip
        for trace in _allan_lines(c, values, colour, group):
            fig.add_trace(trace, row=1, col=col)
    fig.update_xaxes(type="log", title_text="τ (s)")
    fig.update_yaxes(type="log")
    segment = curves.get("allan_segment_s")
    where = f" ({segment[0]:.1f}–{segment[1]:.1f} s)" if segment else ""
    return _layout(fig, f"Allan deviation of the IMU, longest static stretch{where}", 480)


# The lines of an Allan curve (tuning.allan): the fit range's key, the value's name, the
# line's slope, the τ it is read at (where σ is the value: σ(1 s) = N, σ(3 s) = K), its symbol.
_ALLAN_LINES: Final = (
    ("white_fit_s", "noise_density", -0.5, WHITE_READ_TAU_S, "N"),
    ("walk_fit_s", "bias_rw", 0.5, WALK_READ_TAU_S, "K"),
)


def _allan_lines(
    c: Mapping[str, Any], values: Mapping[str, Any], colour: str, group: str
) -> Iterator[go.Scatter]:
    """The fitted −½ and +½ lines of one curve over their fit ranges, and the value read."""
    axis = "xyz".index(c["axis"]) if c["axis"] in ("x", "y", "z") else -1
    for range_key, name, slope, tau_read, symbol in _ALLAN_LINES:
        fit, p = c.get(range_key), values.get(f"{c['sensor']}_{name}")
        if axis < 0 or not isinstance(p, Mapping):
            continue
        if not fit:
            if symbol == "K":
                yield from _walk_bound(c, p, axis, colour, group)
            continue
        value = float(as_list(p["value"])[axis])
        lo, hi = float(fit[0]), float(fit[1])
        tau = np.geomspace(lo, hi, 12)
        label = f"{c['sensor']} {c['axis']}: {symbol} = {value:.3g} (fit on τ {lo:.3g}–{hi:.3g} s)"
        yield go.Scatter(x=tau.tolist(), y=(value * (tau / tau_read) ** slope).tolist(),
                         mode="lines", line={"color": colour, "dash": "dash", "width": 2},
                         legendgroup=group, name=text(label))  # fmt: skip
        if not lo <= tau_read <= hi:  # the line carried on, dotted, to where it is read
            near = hi if tau_read > hi else lo
            ext = np.geomspace(min(near, tau_read), max(near, tau_read), 8)
            yield go.Scatter(x=ext.tolist(), y=(value * (ext / tau_read) ** slope).tolist(),
                             mode="lines", line={"color": colour, "dash": "dot", "width": 1},
                             legendgroup=group, showlegend=False, hoverinfo="skip")  # fmt: skip
        yield go.Scatter(x=[tau_read], y=[value], mode="markers", legendgroup=group,
                         marker={"color": colour, "size": 9, "symbol": "diamond"},
                         name=text(f"{c['sensor']} {c['axis']}: {symbol} read at τ = {tau_read:g} s"),
                         showlegend=False)  # fmt: skip


def _walk_bound(
    c: Mapping[str, Any], p: Mapping[str, Any], axis: int, colour: str, group: str
) -> Iterator[go.Scatter]:
    """A curve without a +½ range: the +½ line of K's upper bound (what the longest τ
    allows, :mod:`nav_tune.tuning.allan`) over the curve's last decade, dotted."""
    ci = as_list(p["ci95"])[axis]
    bound = ci[1] if isinstance(ci, list) and len(ci) == 2 else None
    if not isinstance(bound, int | float) or not bound > 0:
        return
    tau_max = float(c["tau_s"][-1])
    tau = np.geomspace(tau_max / 10.0, tau_max, 8)
    label = f"{c['sensor']} {c['axis']}: K ≤ {bound:.3g} (no +½ slope in the record)"
    yield go.Scatter(x=tau.tolist(), y=(bound * np.sqrt(tau / WALK_READ_TAU_S)).tolist(),
                     mode="lines", line={"color": colour, "dash": "dot", "width": 1.5},
                     legendgroup=group, name=text(label))  # fmt: skip


def compass_heading(curves: Mapping[str, Any], compass: Mapping[str, Any]) -> go.Figure:
    """The tilt-compensated compass heading minus the reference's (deg) against time, with
    the configuration's calibration and the fitted one (RMS in the legend)."""
    return _before_after_series(
        curves, curves["heading_error_deg"], compass["heading_rms_deg"], unit="°",
        ytitle="compass heading − reference (deg)",
        title=f"compass heading error against the {compass['reference']}'s attitude",
    )  # fmt: skip


def compass_field(curves: Mapping[str, Any], compass: Mapping[str, Any]) -> go.Figure:
    """|calibrated field| − the model's intensity (µT) against time, before and after."""
    return _before_after_series(
        curves, curves["field_residual_ut"], compass["field_rms_ut"], unit=" µT",
        ytitle="|field| − model intensity (µT)",
        title="magnetic field magnitude residual",
    )  # fmt: skip


def _before_after_series(
    curves: Mapping[str, Any], series: Mapping[str, Any], rms: Mapping[str, float], *,
    unit: str, ytitle: str, title: str,
) -> go.Figure:  # fmt: skip
    fig = _figure()
    t = np.asarray(curves["t_s"], dtype=np.float64)
    for which, role, label in (("before", "replay", "before (the configuration's calibration)"),
                               ("after", "tuned", "after (the fitted calibration)")):  # fmt: skip
        fig.add_trace(_line(t, np.asarray(series[which], dtype=np.float64), role,
                            name=f"{label}, RMS {rms[which]:.3g}{unit}"))  # fmt: skip
    fig.update_xaxes(title_text="time (s)")
    fig.update_yaxes(title_text=ytitle)
    return _layout(fig, title, 380)


def compass_horizontal(curves: Mapping[str, Any]) -> go.Figure:
    """The horizontal field (µT; the body frame levelled by the reference's roll and pitch:
    forward, right) of the raw and the calibrated readings, and the circle of radius F cos I
    the calibrated ones should lie on; equal axes."""
    fig = _figure()
    h = curves["horizontal_ut"]
    for which, role, label in (("raw", "replay", "raw readings"),
                               ("calibrated", "tuned", "calibrated")):  # fmt: skip
        x, y = (np.asarray(v, dtype=np.float64) for v in h[which])
        idx = display_index(len(x))
        fig.add_trace(go.Scatter(x=_f32(y[idx]), y=_f32(x[idx]), mode="markers", name=label,
                                 marker={"size": 3, "color": COLOURS[role]}))  # fmt: skip
    r = float(curves["horizontal_radius_ut"])
    angle = np.linspace(0.0, 2.0 * math.pi, 181)
    fig.add_trace(go.Scatter(x=_f32(r * np.sin(angle)), y=_f32(r * np.cos(angle)),
                             mode="lines", line={"color": "#111111", "dash": "dash", "width": 1},
                             name=f"F cos I = {r:.3g} µT"))  # fmt: skip
    fig.update_xaxes(title_text="right (µT, levelled)")
    fig.update_yaxes(title_text="forward (µT, levelled)", scaleanchor="x", scaleratio=1)
    return _layout(fig, "horizontal field: raw against calibrated", 560)


def _tuning_plots(
    inputs: ReportInputs, results: Mapping[str, ReplayResult], tuning: Mapping[str, Any], t0: int
) -> list[Plot]:
    """The tuning section's plots: before/after, latency profiles, Allan, the compass fit."""
    plots = []
    if "tuned" in results:
        fig = before_after(inputs, results, t0)
        if fig is not None:
            plots.append(Plot("tuning", "before-after", "before and after", fig))
    tune = inputs.tune or {}
    curves = tune.get("curves") or {}
    for name, fig in latency_profiles(curves, tuning.get("latency") or {}):
        plots.append(Plot("tuning", f"latency-{name}", name, fig))
    fig = allan(curves, tune.get("allan") or {})
    if fig is not None:
        plots.append(Plot("tuning", "allan", "Allan deviation", fig))
    compass, compass_data = curves.get("compass"), tune.get("compass")
    if compass and compass_data:
        plots += [
            Plot("tuning", "compass-heading", "compass heading error",
                 compass_heading(compass, compass_data)),
            Plot("tuning", "compass-field", "field magnitude residual",
                 compass_field(compass, compass_data)),
            Plot("tuning", "compass-horizontal", "horizontal field",
                 compass_horizontal(compass)),
        ]  # fmt: skip
    return plots


def build(
    inputs: ReportInputs, results: Mapping[str, ReplayResult], data: Mapping[str, Any]
) -> list[Plot]:
    """Every plot of the report, in page order."""
    replay = results["replay"]
    t0 = replay.t0_ns
    ts = tracks(inputs, results, t0)
    t_replay = ts[0].t_s
    plots = [
        Plot("trajectory", "plan", "plan", plan(ts)),
        Plot("trajectory", "altitude", "altitude", altitude(ts)),
        Plot("trajectory", "position", "position",
             _against_time(ts, results, "position", labels=("north", "east", "down"), unit="m",
                           title="position NED with the replay's ±3σ")),
        Plot("trajectory", "velocity", "velocity",
             _against_time(ts, results, "velocity", labels=("north", "east", "down"),
                           unit="m/s", title="velocity NED with the replay's ±3σ")),
        Plot("trajectory", "attitude", "attitude",
             _against_time(ts, results, "attitude", labels=("roll", "pitch", "yaw"),
                           unit="deg", title="attitude with the replay's ±3σ")),
        Plot("trajectory", "biases", "biases", biases(replay, t_replay)),
    ]  # fmt: skip
    for k, sensor in enumerate(data["estimates"]["replay"]["sensors"]):
        label = sensor_label(sensor)
        plots += [
            Plot("sensors", f"innovations-{k}", f"{label} innovations", innovations(sensor, replay, 0.0)),
            Plot("sensors", f"nis-{k}", f"{label} NIS", nis(sensor, replay, 0.0)),
            Plot("sensors", f"whiteness-{k}", f"{label} autocorrelation", whiteness(sensor, replay)),
        ]  # fmt: skip
    plots += _tuning_plots(inputs, results, data["tuning"] or {}, t0)
    return plots
