"""nav_tune.replay — a recorded log through the real-time EKF, as the vehicle would have run it.

The stage replays a normalized :class:`~nav_tune.log.Log` through the 17-state EKF of the
thesis' §3.2 — the header-only C++ under ``cpp/include/nav_tune/ekf/``, the filter the flight
code compiles — and gives its estimate (states, covariance diagonals, one innovation record per
measurement) as a :class:`~nav_tune.estimation.ReplayResult`. Entry points:
:func:`nav_tune.replay.run.run_replay` (what ``nav-tune replay`` runs: configuration, inputs,
engine, summary) and :func:`~nav_tune.replay.run.resolve_for_log` (the configuration a log
runs with); :mod:`nav_tune.replay.driver` (``replay_inputs``, ``initial_state``, ``replay``:
columns in, columns out) for a stage that needs the EKF itself, as the smoother does;
:mod:`nav_tune.replay.config` (the filter configuration, ``[filter]`` … ``[replay]`` of the
TOML file); :mod:`nav_tune.replay.kernel` (which build of the extension runs, and the
step-by-step ``Ekf``); :mod:`nav_tune.replay.oracle` (the oracle: an independent numpy
implementation of the same equations, the check of the C++; ``--engine oracle``).
"""

from nav_tune._guard import require_package_name

require_package_name(__name__, "nav_tune.replay")
