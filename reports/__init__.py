"""nav_tune.reports — what a user looks at: the results of the stages above, shown.

The last stage of DESIGN.md's data flow: what a log and its estimates (the replay's, the
smoother's reference, the replay of a tuned configuration) look like, read from the estimate
files (:mod:`nav_tune.estimatefile`) and the tune's result.

* :func:`write_report` writes the HTML report: one self-contained file (plotly.js embedded
  once; no network) that a colleague opens offline. ``nav-tune report`` is a thin wrapper
  over it that computes what it was not given (the replay, the smoother). Modules:
  :mod:`.data` gathers the numbers into one plain dict (the ``--json`` output; the page is
  rendered from it), :mod:`.figures` the plots (decimated for display only), :mod:`.page`
  the HTML and its escaping.
* :mod:`nav_tune.reports.rerun` — :func:`~nav_tune.reports.rerun.write_recording`: a Rerun
  recording (``.rrd``) of a log with its estimate and/or reference: the flight in 3-D
  (truth or reference beside the estimate, body frames, 3σ position ellipsoids, GPS fixes)
  and every sensor stream and innovation record on the log's timeline. ``nav-tune replay
  --rerun``, ``nav-tune smooth --rerun`` and ``nav-tune report --rerun`` write it.
"""

from nav_tune._guard import require_package_name

require_package_name(__name__, "nav_tune.reports")

from collections.abc import Mapping  # noqa: E402 - after the guard
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

from nav_tune.log import Log  # noqa: E402
from nav_tune.tuning.export.provenance import TunedConfig  # noqa: E402


def write_report(
    output: Path,
    log: Log,
    estimate: Log,
    *,
    log_name: str,
    reference: Log | None = None,
    tuned_estimate: Log | None = None,
    tune: Mapping[str, Any] | None = None,
    tuned_config: TunedConfig | None = None,
    tuned_name: str = "",
) -> dict[str, Any]:
    """Write the HTML report of ``log`` to ``output`` (atomically) and return its numbers
    (the ``--json`` dict the page was rendered from).

    ``estimate``: the replay's estimate file (a :class:`~nav_tune.log.Log` as
    :func:`nav_tune.estimatefile.estimate_log` makes or :func:`nav_tune.logfile.load_log`
    reads); ``reference``: the smoother's, same format; ``tuned_estimate``: the replay with
    the tuned configuration; ``tune``: the tune's result (``nav-tune tune``'s ``--json``
    dict with the ``curves`` of the ``T.tune.json`` sidecar); ``tuned_config``: the tuned
    configuration with its provenance (:func:`nav_tune.tuning.export.read_tuned`), named
    ``tuned_name``. Nothing is recomputed here: a caller that ran the stages passes their
    outputs in (``nav-tune demo`` does)."""
    from nav_tune.atomic import atomic_output  # noqa: PLC0415 - plotly: only when writing
    from nav_tune.estimatefile import jsonable  # noqa: PLC0415
    from nav_tune.reports import data as report_data  # noqa: PLC0415
    from nav_tune.reports import figures, page  # noqa: PLC0415

    inputs = report_data.ReportInputs(
        log=log, log_name=log_name, estimate=estimate, reference=reference,
        tuned_estimate=tuned_estimate, tune=tune, tuned_config=tuned_config,
        tuned_name=tuned_name,
    )  # fmt: skip
    results = report_data.results_of(inputs)
    numbers: dict[str, Any] = jsonable(report_data.report_data(inputs, results))
    html = page.render(numbers, figures.build(inputs, results, numbers))
    with atomic_output(output) as f:
        f.write(html.encode("utf-8"))
    return numbers


__all__ = ["write_report"]
