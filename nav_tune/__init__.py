"""nav_tune: offline UAV flight-log analysis and navigation-filter tuning.

Stages (each imports only from those before it): :mod:`nav_tune.parsers`
turns raw serial captures and autopilot logs into a :class:`nav_tune.log.Log`;
:mod:`nav_tune.sim` simulates flights as raw captures with their truth;
:mod:`nav_tune.replay` runs the C++ EKF over a log; :mod:`nav_tune.smoother`
builds a GTSAM reference; :mod:`nav_tune.reports` shows the results.

The modules of this core package are what the stages share, and import no stage:
the log model and its file (:mod:`nav_tune.log`, :mod:`nav_tune.logfile`), the
aid-source table (:mod:`nav_tune.aiding`), the estimators' inputs and results
(:mod:`nav_tune.estimation`), their metrics, summary and file
(:mod:`nav_tune.metrics`, :mod:`nav_tune.summary`, :mod:`nav_tune.estimatefile`);
:mod:`nav_tune.cli` and :mod:`nav_tune.commands` sit on top of every stage.
"""

from __future__ import annotations

from importlib import resources

__version__ = "0.1.0"


def get_include() -> str:
    """Directory of nav_tune's C++ headers (``#include "nav_tune/..."``), as shipped in the wheel."""
    return str(resources.files("nav_tune") / "include")
