"""How well a configuration fits a log: the replay's innovation statistics and errors.

Tuning replays the log (and any ``--validate`` logs of the same vehicle) with the input and
the tuned configuration, in the real-time filter exactly as ``nav-tune replay`` runs it, and
compares, per aid source: the mean NIS against its expectation (the innovation's dimension),
the fraction of NIS inside the two-sided χ² 95 % interval (95 % for a consistent filter),
the innovations' whiteness (Ljung–Box on each standardised component: a consistent filter's
innovations are white), and the gate rejections; and the errors against the truth and the
onboard estimate when the log has them (:func:`nav_tune.summary.summarize`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Final

import numpy as np
from scipy.stats import chi2

from nav_tune.estimation import ACCEPTED, InitialState, InnovationColumns, ReplayInputs
from nav_tune.log import Log
from nav_tune.replay import driver
from nav_tune.replay.config import FilterConfig
from nav_tune.summary import summarize

# Lags of the Ljung–Box statistic (innovations are correlated over a few updates when the
# noise or the latency is wrong).
LJUNG_BOX_LAGS: Final = 10
_ERROR_KEYS: Final = ("position_rms_m", "velocity_rms_mps", "attitude_rms_deg")


def ljung_box_p(x: np.ndarray, lags: int = LJUNG_BOX_LAGS) -> float:
    """The Ljung–Box p-value of the series ``x`` being white over ``lags`` lags (NaN: too
    short). Q = n(n+2) Σ_k r_k²/(n−k), χ² with ``lags`` degrees of freedom; written out
    because the formula is three lines and statsmodels is not a dependency."""
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    n = len(x)
    if n <= 2 * lags:
        return math.nan
    x = x - x.mean()
    denom = float(x @ x)
    if denom <= 0.0:
        return math.nan
    k = np.arange(1, lags + 1)
    r = np.array([float(x[j:] @ x[:-j]) for j in k]) / denom
    q = n * (n + 2) * float(np.sum(r**2 / (n - k)))
    return float(chi2.sf(q, lags))


def innovation_statistics(innov: InnovationColumns, counts: Mapping[str, Any]) -> dict[str, Any]:
    """One sensor's consistency numbers over its fused updates (see the module doc), from
    the replay summary's counts of it (:func:`nav_tune.metrics.sensor_summary`) and its
    records: the two-sided χ² 95 % share and the whiteness are tuning's own."""
    fused = innov.status == ACCEPTED
    n, rejected, dim = int(counts["accepted"]), int(counts["rejected"]), int(counts["nis_dof"])
    out: dict[str, Any] = {
        "updates": int(counts["updates"]),
        "fused": n,
        "rejected": rejected,
        "rejected_fraction": rejected / max(n + rejected, 1),
        "nis_expected": dim,
    }
    if n == 0:
        return out
    nis = innov.nis[fused]
    lo, hi = chi2.ppf(0.025, dim), chi2.ppf(0.975, dim)
    nu = innov.innovation[fused].reshape(n, dim)
    s = innov.s[fused].reshape(n, dim, dim)
    standardised = nu / np.sqrt(np.einsum("nii->ni", s))
    out.update(
        mean_nis=counts["mean_nis"],
        nis_in_95=float(np.mean((nis >= lo) & (nis <= hi))),
        whiteness_p=min(ljung_box_p(standardised[:, i]) for i in range(dim)),
    )
    return out


def validate(
    log: Log, inputs: ReplayInputs, init: InitialState, config: FilterConfig
) -> dict[str, Any]:
    """Replay ``inputs`` with ``config`` (as ``nav-tune replay`` would) and measure it:
    ``sensors`` (per aid source: :func:`innovation_statistics`), ``truth`` and
    ``vs_onboard`` (position, velocity and attitude RMS) where the log has them."""
    result = driver.replay(inputs, config.with_values({"replay.output_interval_s": 0.0}), init)
    # Not logged: a tune validates each configuration, and says what weakens its inputs
    # once, in its own warnings (the replay's summary would log them per validation).
    summary = summarize(log, result, inputs, init, 0.0, log_warnings=False)
    out: dict[str, Any] = {
        "sensors": {
            name: innovation_statistics(result.innovations[name], counts)
            for name, counts in summary["sensors"].items()
        }
    }
    for against in ("truth", "vs_onboard"):
        if against in summary:
            out[against] = {k: summary[against][k] for k in _ERROR_KEYS if k in summary[against]}
    return out


def validate_log(log: Log, config: FilterConfig) -> dict[str, Any]:
    """:func:`validate` of a whole log: its inputs and start chosen by ``config``."""
    inputs = driver.replay_inputs(log, config)
    return validate(log, inputs, driver.initial_state(log, inputs, config), config)
