"""nav_tune.reports — what a user looks at: the results of the stages above, shown.

The last stage of DESIGN.md's data flow: an HTML report and a Rerun recording of a log with
its estimates (the replay's, the smoother's reference, before and after tuning), their errors
and innovation statistics, read from the estimate files (:mod:`nav_tune.estimatefile`) and
summaries (:mod:`nav_tune.summary`).

* :mod:`nav_tune.reports.rerun` — :func:`~nav_tune.reports.rerun.write_recording`: a Rerun
  recording (``.rrd``) of a log with its estimate and/or reference: the flight in 3-D
  (truth or reference beside the estimate, body frames, 3σ position ellipsoids, GPS fixes)
  and every sensor stream and innovation record on the log's timeline. ``nav-tune replay
  --rerun`` and ``nav-tune smooth --rerun`` write it; a report or the demo calls it
  in-process.
"""

from nav_tune._guard import require_package_name

require_package_name(__name__, "nav_tune.reports")
