"""nav_tune.sim — software-in-the-loop flight simulation (the thesis §3.3, §4.1).

A :mod:`trajectory <nav_tune.sim.trajectory>` gives the true 6-DOF motion (the
flight plans of :mod:`scenarios <nav_tune.sim.scenarios>`, set up by the settings of
:mod:`config <nav_tune.sim.config>`), :mod:`sensors <nav_tune.sim.sensors>` emulate
each sensor from it with an error model, and :mod:`recorder <nav_tune.sim.recorder>`
packs the pseudo-measurements into the sensors' own binary protocols and writes them
as a raw-capture MCAP (with the truth), read back through the real parsers: a log
whose truth is known, for testing every later stage. Entry points:
:data:`nav_tune.sim.scenarios.SCENARIOS` and :func:`nav_tune.sim.recorder.write_capture`
(what ``nav-tune simulate`` runs). A stage folder like the others: it imports the core
package and :mod:`nav_tune.parsers` (the encoders), nothing later.
"""

from nav_tune._guard import require_package_name

require_package_name(__name__, "nav_tune.sim")
