"""The report's numbers: one plain dict, gathered from a log and its estimate files.

:func:`report_data` is the ``nav-tune report --json`` output, and the page is rendered from
it (:mod:`nav_tune.reports.page`), so the page and the JSON cannot disagree; the figures
(:mod:`nav_tune.reports.figures`) plot the time series behind these numbers. Every figure
here is computed on the full-rate data: only the plots are decimated.

What it holds: ``overview`` (the log, vehicle, duration, streams with their rates and gaps,
parse statistics, the one-line ``verdict``), ``warnings`` (what a user must not miss: the
estimates' own warnings — an IMU too slow to replay, unused streams —, rejected updates,
NIS or NEES far off their χ² values, sensor gaps, unexcited tuned parameters), ``estimates``
(per estimate — ``replay``, ``reference``, ``tuned`` —: its source, per-sensor update counts
and NIS statistics, innovation whiteness, and its errors against the truth, the onboard
estimate and the reference), and ``tuning`` (when a tuned configuration was given: the
tuned parameters, the compass calibration's terms, the GPS latencies three ways with their
agreement — the smoother's from the reference's GPS time offsets —, the Allan values).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
import tomllib
from scipy.stats import chi2

from nav_tune.errors import NavTuneError
from nav_tune.estimatefile import REPLAY_RECORD, estimate_stream, recorded_config, result_from_log
from nav_tune.estimation import F64, InnovationColumns, ReplayResult
from nav_tune.log import Log, Stream
from nav_tune.metrics import consistency, errors_against, rms_summary, sensor_summary
from nav_tune.replay.config import FIELDS
from nav_tune.smoother.config import SmootherConfig, smoother_config_from
from nav_tune.summary import against_stream
from nav_tune.tuning.export.provenance import TunedConfig
from nav_tune.tuning.latency import JSON_NAMES, intervals_agree, smoother_latency_parameters
from nav_tune.tuning.parameter import Parameter
from nav_tune.tuning.run import NOT_PARAMETERS, REJECTION_WARN_FRACTION

UNITS: Final = {spec.dotted: spec.unit for spec in FIELDS}
# Sensor streams whose gaps the overview reports (the kinds the filter reads).
GAP_KINDS: Final = ("imu", "gps_position", "gps_velocity", "mag", "sonar", "radar", "baro")
# A gap: an interval longer than this many median intervals and than GAP_MIN_S; warned of
# when longer than GAP_WARN_S.
GAP_MEDIANS: Final = 5.0
GAP_MIN_S: Final = 0.2
GAP_WARN_S: Final = 1.0
# A mean NIS this many times above (or below 1/this of) its expected value, the dimension:
# the filter's covariance does not describe its errors (divergence, or noise far too large).
NIS_FAR_FACTOR: Final = 3.0
AUTOCORRELATION_LAGS: Final = 20
ESTIMATE_LABELS: Final = {
    "replay": "replay",
    "reference": "reference (smoother)",
    "tuned": "replay, tuned configuration",
}


@dataclass(frozen=True)
class ReportInputs:
    """What a report shows, already computed.

    ``log``: the flight (its name ``log_name`` as the user gave it); ``estimate``: the
    replay's estimate file (:mod:`nav_tune.estimatefile`: a :class:`~nav_tune.log.Log`);
    ``reference``: the smoother's (the same format; None: none); ``tuned_estimate``: the
    replay with the tuned configuration (None: no tuning); ``tune``: the tune's result, the
    ``T.tune.json`` sidecar ``nav-tune tune -o T.toml`` writes (the ``--json`` dict plus
    ``curves``; None: not available); ``tuned_config``: the tuned TOML's configuration and
    provenance (the parameter table without the sidecar) and ``tuned_name`` its file name.
    """

    log: Log
    log_name: str
    estimate: Log
    reference: Log | None = None
    tuned_estimate: Log | None = None
    tune: Mapping[str, Any] | None = None
    tuned_config: TunedConfig | None = None
    tuned_name: str = ""

    def estimates(self) -> dict[str, Log]:
        """The estimate files by role (``replay``, ``reference``, ``tuned``), those given."""
        out = {"replay": self.estimate}
        if self.reference is not None:
            out["reference"] = self.reference
        if self.tuned_estimate is not None:
            out["tuned"] = self.tuned_estimate
        return out


def sensor_label(sensor: str) -> str:
    """How the page names a sensor: ``gps_position`` → "GPS position"."""
    words = sensor.replace("_", " ")
    return "GPS" + words[3:] if words.startswith("gps") else words


def nis_bounds(dof: int, probability: float = 0.95) -> tuple[float, float]:
    """The two-sided χ² interval of one NIS of ``dof`` degrees of freedom."""
    tail = (1.0 - probability) / 2.0
    return float(chi2.ppf(tail, dof)), float(chi2.ppf(1.0 - tail, dof))


def normalized_innovations(innov: InnovationColumns) -> F64:
    """Each accepted update's innovation components divided by their own σ (√S_ii): n×dim,
    unit variance for a consistent filter."""
    keep = innov.accepted
    y = np.asarray(innov.innovation, dtype=np.float64).reshape(len(innov), -1)[keep]
    s = np.asarray(innov.s, dtype=np.float64).reshape(len(innov), y.shape[1], y.shape[1])[keep]
    sigma = np.sqrt(np.diagonal(s, axis1=1, axis2=2))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.asarray(y / sigma, dtype=np.float64)


def autocorrelation(x: F64, lags: int = AUTOCORRELATION_LAGS) -> F64:
    """Sample autocorrelation of ``x`` at lags 0..``lags`` (mean removed; NaN values
    dropped; fewer samples than lags: NaN beyond them)."""
    x = x[np.isfinite(x)]
    out = np.full(lags + 1, math.nan)
    if len(x) < 2:
        return out
    x = x - x.mean()
    var = float(np.dot(x, x))
    if var == 0.0:
        return out
    for k in range(min(lags, len(x) - 1) + 1):
        out[k] = float(np.dot(x[: len(x) - k], x[k:])) / var
    return out


def _sensor(innov: InnovationColumns) -> dict[str, Any]:
    """One sensor's numbers: :func:`~nav_tune.metrics.sensor_summary` plus the rejected
    share, the share of accepted NIS inside the two-sided 95 % χ² interval, and the lag-1
    autocorrelation of each normalized innovation component (≈ 0 for a white sequence;
    |r₁| > 1.96/√n is significant at 5 %)."""
    out = sensor_summary(innov)
    dim = out["nis_dof"]
    lo, hi = nis_bounds(dim)
    nis = np.asarray(innov.nis, dtype=np.float64)[innov.accepted]
    out["rejected_fraction"] = out["rejected"] / out["updates"] if out["updates"] else None
    out["nis_bounds_95"] = [lo, hi]
    out["nis_in_bounds_fraction"] = float(np.mean((nis >= lo) & (nis <= hi))) if len(nis) else None
    z = normalized_innovations(innov)
    out["autocorrelation_lag1"] = [
        _finite(autocorrelation(z[:, i], 1)[1]) for i in range(z.shape[1])
    ]
    out["whiteness_bound"] = 1.96 / math.sqrt(len(z)) if len(z) else None
    return out


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _errors(result: ReplayResult, reference: Stream) -> dict[str, Any] | None:
    """Errors of ``result`` against another estimate's states (a smoother reference): RMS
    and the ±3σ consistency of ``result``'s own covariance, None without an overlap."""
    err = errors_against(estimate_stream(result), reference.columns)
    if len(err) == 0:
        return None
    return {**rms_summary(err), **consistency(err, result.p_diag, result.att_var)}


def _estimate(
    log: Log, role: str, estimate: Log, result: ReplayResult, reference: Log | None
) -> dict[str, Any]:
    """The numbers of one estimate file (see the module doc)."""
    record = estimate.metadata.get(REPLAY_RECORD, {})
    stream = estimate["estimate"]
    out: dict[str, Any] = {
        "label": ESTIMATE_LABELS[role],
        "source": stream.meta.get("source", ""),
        "rows": len(result.t_s),
        "init_t_s": _finite(result.init_t_s),
        "warnings": [str(w) for w in record.get("warnings", [])],
        "sensors": {
            name: _sensor(innov) for name, innov in result.innovations.items() if len(innov)
        },
        "errors": {},
    }
    for name in ("truth", "onboard_estimate"):
        e = against_stream(log, result, stream, name)
        if e is not None:
            out["errors"][name] = e
    if reference is not None and role != "reference":
        e = _errors(result, reference["estimate"])
        if e is not None:
            out["errors"]["reference"] = e
    return out


def _gaps(stream: Stream) -> dict[str, Any]:
    """The stream's gaps (see :data:`GAP_MEDIANS`): count, longest (s) and where it starts
    (s from the log start is the caller's; here the stream's own first sample)."""
    dt = np.diff(stream.t_ns).astype(np.float64) * 1e-9
    if len(dt) < 2:
        return {"count": 0, "longest_s": 0.0, "longest_at_s": None}
    threshold = max(GAP_MEDIANS * float(np.median(dt)), GAP_MIN_S)
    gap = dt > threshold
    i = int(np.argmax(dt))
    return {
        "count": int(np.count_nonzero(gap)),
        "longest_s": float(dt[i]) if gap.any() else 0.0,
        "longest_at_s": float(stream.t_ns[i] - stream.t_ns[0]) * 1e-9 if gap.any() else None,
    }


def overview(log: Log, log_name: str) -> dict[str, Any]:
    """Vehicle, duration, streams (rate, count, gaps), parse statistics of every port."""
    span = log.time_span_ns
    streams = {}
    for s in log:
        entry: dict[str, Any] = {
            "kind": s.kind,
            "count": len(s),
            "rate_hz": s.rate_hz,
            "duration_s": s.duration_s,
        }
        if s.kind in GAP_KINDS:
            entry["gaps"] = _gaps(s)
        streams[s.name] = entry
    ports = {}
    for name, p in log.ports.items():
        ports[name] = {**p.as_dict(), "damage": p.damage()}
    return {
        "log": log_name,
        "duration_s": (span[1] - span[0]) * 1e-9 if span else 0.0,
        "origin": log.origin.as_dict() if log.origin else None,
        "vehicle": log.vehicle,
        "streams": streams,
        "ports": ports,
    }


def _sensor_warnings(estimates: Mapping[str, Any]) -> list[str]:
    """Rejected updates and NIS far from its expected value, per filter estimate and sensor
    (not the smoother's: its residuals are against states they informed, so its NIS sits
    below the dimension by construction)."""
    out = []
    for role, e in estimates.items():
        if role == "reference":
            continue
        where = "" if role == "replay" else f" ({e['label']})"
        for name, s in e["sensors"].items():
            share = s["rejected_fraction"]
            if share is not None and share > REJECTION_WARN_FRACTION:
                out.append(
                    f"{sensor_label(name)}{where}: {share:.0%} rejected by the gate "
                    f"({s['rejected']:,} of {s['updates']:,}) — see tuning"
                )
            mean, dof = s["mean_nis"], s["nis_dof"]
            if mean is not None and not dof / NIS_FAR_FACTOR <= mean <= dof * NIS_FAR_FACTOR:
                why = (
                    "the innovations are far larger than the filter expects (divergence, or "
                    "noise set too small)"
                    if mean > dof
                    else "the configured noise is far larger than this flight's (tuning "
                    "would tighten it)"
                )
                out.append(
                    f"{sensor_label(name)}{where}: mean NIS {mean:.3g} against its expected "
                    f"{dof} — {why}"
                )
        # Against the truth only: a reference or an onboard estimate has errors of its own.
        nees = (e["errors"].get("truth") or {}).get("nees_position_mean")
        if nees is not None and nees > 3.0 * NIS_FAR_FACTOR:
            out.append(
                f"{e['label']}: position NEES {nees:.3g} against the truth (expected 3): the "
                "errors are far larger than the filter's σ — divergence"
            )
    return out


def _gap_warnings(streams: Mapping[str, Any]) -> list[str]:
    out = []
    for name, s in streams.items():
        gaps = s.get("gaps")
        if gaps and gaps["longest_s"] > GAP_WARN_S:
            out.append(
                f"{name}: {gaps['count']} gap(s) in the data, the longest {gaps['longest_s']:.2f} s "
                f"at {gaps['longest_at_s']:.1f} s into the stream"
            )
    return out


def tuned_parameters(
    tune: Mapping[str, Any] | None, config: TunedConfig | None
) -> list[dict[str, Any]]:
    """The tuned parameter table: from the tune's result (the sidecar: value, interval,
    method, excitation and the manoeuvre an unexcited one needs), else from the tuned
    TOML's ``source:`` comments (interval, method, excitation of every fitted key)."""
    rows: list[dict[str, Any]] = []
    if tune is not None:
        for group, params in tune.items():
            if group in NOT_PARAMETERS or not isinstance(params, Mapping):
                continue
            for name, p in params.items():
                if isinstance(p, Mapping) and "value" in p and "method" in p:
                    rows.append(_row(f"{group}.{name}", p))
        return rows
    if config is None:
        return rows
    for key, elements in config.provenance.items():
        if not any(e.source == "tuned" for e in elements):
            continue
        value = config.resolved.config.get(key)
        values = list(value) if isinstance(value, tuple) else [value]
        if values and isinstance(values[0], tuple):  # a matrix: its rows flattened
            values = [v for row in values for v in row]
        rows.append({
            "parameter": key,
            "key": key,
            "unit": UNITS[key],
            "value": values[0] if len(values) == 1 else values,
            "ci95": [list(e.ci95) if e.ci95 else None for e in elements][: len(values)],
            "method": next((e.method for e in elements if e.method), "tuned"),
            "excited": [bool(e.excited) for e in elements][: len(values)],
            "note": "",
        })  # fmt: skip
    return rows


def _row(name: str, p: Mapping[str, Any]) -> dict[str, Any]:
    """One parameter of the tune's ``--json`` as a table row (vectors' fields as lists)."""
    excited = p["excited"]
    return {
        "parameter": name,
        "key": p.get("key", ""),
        "unit": p.get("unit", ""),
        "value": p["value"],
        "ci95": p["ci95"],
        "method": p["method"],
        "excited": excited,
        "note": p.get("note", ""),
    }


def _unexcited(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    out = []
    for r in rows:
        excited = r["excited"] if isinstance(r["excited"], list) else [r["excited"]]
        if not all(excited):
            note = f" — {r['note']}" if r["note"] else ""
            out.append(f"{r['parameter']}: not excited by this flight, kept at the prior{note}")
    return out


def tuning(inputs: ReportInputs) -> dict[str, Any] | None:
    """The tuning section's numbers (None: no tuned configuration given)."""
    if inputs.tuned_config is None and inputs.tune is None:
        return None
    rows = tuned_parameters(inputs.tune, inputs.tuned_config)
    tune = inputs.tune or {}
    return {
        "config": inputs.tuned_name,
        "sidecar": inputs.tune is not None,
        "parameters": rows,
        "warnings": [str(w) for w in tune.get("warnings", [])],
        "changed": tune.get("changed", []),
        "fit": tune.get("fit"),
        "compass": tune.get("compass"),
        "compass_terms": compass_terms(tune.get("compass")),
        "latency": latency_methods(tune, inputs.reference),
        "allan": {k: v for k, v in (tune.get("allan") or {}).items()},
        "unexcited": _unexcited(rows),
    }


# The compass calibration's terms as the page shows them (tuning.compass's --json names):
# label, unit shown, its scale from the JSON's SI value, and the elements' names.
COMPASS_TERMS: Final = (
    ("hard_iron_t", "hard iron", "µT", 1e6, ("x", "y", "z")),
    ("soft_iron", "soft iron", "1", 1.0, ("xx", "yy", "zz", "xy", "xz", "yz")),
    ("declination_rad", "declination", "deg", math.degrees(1.0), ("",)),
    ("inclination_rad", "inclination", "deg", math.degrees(1.0), ("",)),
    ("intensity_t", "field intensity", "µT", 1e6, ("",)),
    ("latency_s", "latency", "ms", 1e3, ("",)),
)
MOTOR_UNITS: Final = {"T/A": "µT/A", "T": "µT at full throttle"}


def compass_terms(compass: Mapping[str, Any] | None) -> list[dict[str, Any]]:
    """The compass calibration's table: one row per element (hard iron µT, soft iron,
    declination and inclination deg, the site's field intensity µT, latency ms, the motor interference µT/A or µT at full
    throttle where the log has a power stream to fit it against) with its value, 95 %
    interval, excitation, method and, for a held one, what would excite it."""
    if not compass:
        return []
    terms: list[tuple[str, str, str, float, tuple[str, ...]]] = list(COMPASS_TERMS)
    motor = compass.get("motor")
    if isinstance(motor, Mapping) and motor.get("key"):
        unit = str(motor["unit"])
        terms.append(("motor", "motor interference", MOTOR_UNITS.get(unit, unit), 1e6,
                      ("x", "y", "z")))  # fmt: skip
    rows = []
    for name, label, unit, scale, elements in terms:
        p = compass.get(name)
        if not isinstance(p, Mapping):
            continue
        values, cis, excited = (as_list(p[k]) for k in ("value", "ci95", "excited"))
        if len(values) == 1:
            cis = [p["ci95"]]
        for element, v, ci, e in zip(elements, values, cis, excited, strict=True):
            rows.append({
                "term": f"{label} {element}".strip(), "unit": unit, "value": v * scale,
                "ci95": _scaled(ci, scale), "excited": bool(e), "method": p["method"],
                "note": "" if e else p.get("note", ""),
            })  # fmt: skip
    return rows


def as_list(x: Any) -> list[Any]:
    """A JSON parameter's per-element field as a list (a scalar's one element)."""
    return list(x) if isinstance(x, list | tuple) else [x]


def _scaled(ci: Any, scale: float) -> list[float] | None:
    if not ci or ci[0] is None or ci[1] is None:
        return None
    return [ci[0] * scale, ci[1] * scale]


def latency_methods(tune: Mapping[str, Any], reference: Log | None) -> dict[str, Any]:
    """The GPS latencies three ways, by ``--json`` latency name: ``methods`` (the
    likelihood's and the cross-correlation's from the tune's curves, the smoother's from the
    reference's GPS time offsets: ``{value, ci95, excited}``, s) and ``agree`` (the excited
    methods' intervals share a point; None: fewer than two); ``smoother`` says where the
    smoother's came from, or why there is none."""
    profiles = (tune.get("curves") or {}).get("latency_profiles") or {}
    found, note = _smoother_latencies(reference)
    out: dict[str, Any] = {"smoother": note, "latencies": {}}
    for name, c in sorted(profiles.items()):
        methods = {m: _estimate_of(p) for m, p in (c.get("methods") or {}).items()}
        key = next((k for k, n in JSON_NAMES.items() if n == name), "")
        if key in found:
            methods["smoother"] = _estimate_of(found[key].to_json())
        intervals = [tuple(m["ci95"]) for m in methods.values() if m["excited"] and m["ci95"]]
        out["latencies"][name] = {"methods": methods, "agree": intervals_agree(intervals)}
    return out


def _estimate_of(p: Mapping[str, Any]) -> dict[str, Any]:
    """``{value, ci95, excited}`` of a parameter's JSON (s); ``ci95`` None where a bound is
    not finite (written ``null``)."""
    ci = p.get("ci95") or []
    finite = len(ci) == 2 and all(isinstance(x, int | float) for x in ci)
    return {"value": p["value"], "ci95": list(ci) if finite else None, "excited": p["excited"]}


def _smoother_latencies(reference: Log | None) -> tuple[dict[str, Parameter], str]:
    """The smoother's GPS latencies from the reference file's calibration record, and a
    sentence on where they came from (or why there are none)."""
    if reference is None:
        return {}, "no smoother reference (report --no-reference): no smoother estimate"
    record = reference.metadata.get(REPLAY_RECORD, {})
    found = smoother_latency_parameters(
        record.get("calibration") or {}, _time_offset_prior_sigma_s(reference)
    )
    if not found:
        return {}, (
            "the reference was smoothed without GPS time-offset calibration: no smoother "
            "estimate ([smoother] calibrate_gps_time_offsets = true gives one)"
        )
    return found, "the reference's GPS time offsets, started from its configured latencies"


def _time_offset_prior_sigma_s(reference: Log) -> float:
    """The prior σ (s) of the GPS time offsets the reference was smoothed with (its
    recorded ``[smoother]`` section; the default where it records none)."""
    try:
        table = tomllib.loads(recorded_config(reference)).get("smoother", {})
        return smoother_config_from(table).gps_time_offset_sigma_s
    except (tomllib.TOMLDecodeError, NavTuneError):  # an older file: the default
        return SmootherConfig().gps_time_offset_sigma_s


def verdict(data: Mapping[str, Any]) -> str:
    """The overview's one line: the first warning a user must act on, else "healthy"."""
    replay = data["estimates"]["replay"]
    for name, s in replay["sensors"].items():
        share = s["rejected_fraction"]
        if share is not None and share > REJECTION_WARN_FRACTION:
            return f"{sensor_label(name)}: {share:.0%} rejected by the gate — see tuning"
    if data["warnings"]:
        return str(data["warnings"][0])
    healthy = (
        f"healthy: no sensor's gate rejects more than {REJECTION_WARN_FRACTION:.0%}, "
        "every mean NIS near its expected value"
    )
    for against in ("truth", "reference", "onboard_estimate"):
        e = replay["errors"].get(against)
        if e and e.get("position_rms_m") is not None:
            where = against.replace("_", " ")
            return f"{healthy}; position error {e['position_rms_m']:.3g} m RMS against the {where}"
    return healthy


def report_data(
    inputs: ReportInputs, results: Mapping[str, ReplayResult] | None = None
) -> dict[str, Any]:
    """The report's numbers (see the module doc); ``results``: the estimate files' results
    (:func:`results_of`) when the caller has them already."""
    results = results or results_of(inputs)
    estimates = {
        role: _estimate(inputs.log, role, log, results[role], inputs.reference)
        for role, log in inputs.estimates().items()
    }
    ov = overview(inputs.log, inputs.log_name)
    tune = tuning(inputs)
    warnings = list(dict.fromkeys([
        *estimates["replay"]["warnings"],
        *_sensor_warnings(estimates),
        *_gap_warnings(ov["streams"]),
        *(tune["unexcited"] if tune else []),
    ]))  # fmt: skip
    data: dict[str, Any] = {
        "overview": ov,
        "warnings": warnings,
        "estimates": estimates,
        "tuning": tune,
    }
    ov["verdict"] = verdict(data)
    return data


def results_of(inputs: ReportInputs) -> dict[str, ReplayResult]:
    """The :class:`~nav_tune.estimation.ReplayResult` of each estimate file, by role."""
    return {role: result_from_log(log) for role, log in inputs.estimates().items()}


def check_estimate_of(log: Log, estimate: Log, what: str) -> None:
    """Raise :class:`~nav_tune.errors.NavTuneError` unless ``estimate`` (named ``what``) is an
    estimate file of ``log``: it has an estimate stream, its time origin is the log's start
    (the replay's t0), its rows lie inside the log, and the truth it copied is the log's."""
    if "estimate" not in estimate or estimate["estimate"].kind != "estimate":
        raise NavTuneError(f"{what} is not an estimate file (nav-tune replay -o / smooth -o)")
    result = result_from_log(estimate)
    span = log.time_span_ns
    if span is None:
        raise NavTuneError("the log has no samples")
    if result.t0_ns != span[0]:
        raise NavTuneError(
            f"{what} is an estimate of another log: its time origin is {result.t0_ns} ns, "
            f"this log starts at {span[0]} ns"
        )
    rows = estimate["estimate"].t_ns
    if len(rows) and int(rows[-1]) > span[1]:
        raise NavTuneError(f"{what} is an estimate of another log: it ends after this log")
    mine, theirs = log.streams.get("truth"), estimate.streams.get("truth")
    if mine is not None and theirs is not None and not mine.equals(theirs):
        raise NavTuneError(f"{what} is an estimate of another log: its truth is not this log's")
