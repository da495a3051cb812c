"""nav_tune.tuning — the filter's noise, latencies and mounting fitted from one log, with intervals.

The stage fits the parameters the configuration holds — every aid source's measurement noise,
latency and mounting (named by its row of :data:`nav_tune.aiding.AID_SOURCES` and its
configuration keys), the IMU's process noise and position — from a recorded flight, says how
sure it is (95 % intervals, correlations) and whether the flight excited each parameter at all,
and writes the result back as configuration. Every estimator returns
:class:`~nav_tune.tuning.parameter.Parameter` values:

* :mod:`nav_tune.tuning.space` — the parameter vector θ and its transforms, derived from the
  aid-source table and the configuration schema;
* :mod:`nav_tune.tuning.likelihood` — the prediction-error method: the innovation likelihood
  of repeated C++ replays, maximised by Fisher scoring, intervals from the sandwich
  covariance (the primary estimate);
* :mod:`nav_tune.tuning.excitation` — did the flight move as a latency or a lever arm needs
  (the physical half of "excited");
* :mod:`nav_tune.tuning.xcorr` — GPS latencies from GPS against the IMU, independent of the
  filter (the likelihood's global start and a second opinion);
* :mod:`nav_tune.tuning.latency` — the GPS latencies three ways (likelihood and its profile,
  the smoother's time offsets, the cross-correlation) and whether they agree;
* :mod:`nav_tune.tuning.allan` — IMU noise from the Allan deviation of static stretches;
* :mod:`nav_tune.tuning.validation` — input against tuned configuration: NIS, whiteness,
  rejections, errors;
* :mod:`nav_tune.tuning.parameters` — fitted parameters by configuration key and their
  ``--json`` names;
* :mod:`nav_tune.tuning.run` — :func:`~nav_tune.tuning.run.run_tune` and
  :func:`~nav_tune.tuning.run.run_latency`, what ``nav-tune tune`` and ``nav-tune latency`` run.

The stage imports replay and smoother, never the reverse (DESIGN.md).
"""

from nav_tune._guard import require_package_name

require_package_name(__name__, "nav_tune.tuning")
