"""nav_tune.smoother — the best-possible reference trajectory of a log, forwards and backwards.

The stage builds a GTSAM factor graph of the whole flight — keyframes (by default at the GPS
validity instants) joined by IMU factors, the factor of each aid source's measurements, optional
calibration variables (GPS lever arm, time offsets) — from the same inputs and configuration
as the EKF replay, solves it (batch Levenberg–Marquardt, or iSAM2 for long logs), and gives
the smoothed states with marginal covariances at IMU rate in the replay's
:class:`~nav_tune.estimation.ReplayResult` shape: the reference that tuning measures the filter
against. Entry point: :func:`nav_tune.smoother.run.run_smoother` (what ``nav-tune smooth``
runs); below it :func:`nav_tune.smoother.graph.build_graph`,
:func:`nav_tune.smoother.solve.solve` and :func:`nav_tune.smoother.output.smoothed_result`,
and :mod:`nav_tune.smoother.config` for the ``[smoother]`` section.
"""

from nav_tune._guard import require_package_name

require_package_name(__name__, "nav_tune.smoother")
