"""nav_tune.reports — what a user looks at: the results of the stages above, shown.

The last stage of DESIGN.md's data flow: an HTML report and a Rerun recording of a log with
its estimates (the replay's, the smoother's reference, before and after tuning), their errors
and innovation statistics, read from the estimate files (:mod:`nav_tune.estimatefile`) and
summaries (:mod:`nav_tune.summary`). It has no modules yet; until it does, ``nav-tune replay``
and ``nav-tune smooth`` print their summaries and the estimate files open in Foxglove.
"""

from nav_tune._guard import require_package_name

require_package_name(__name__, "nav_tune.reports")
