"""Did the flight move in the way a parameter needs? The physical half of "excited".

The likelihood's information says how well the model, taken as true, pins a parameter
down; on a hover it can still claim centimetres for a lever arm (a few degrees of wobble
against a GPS said to be good to 1 cm) or milliseconds for a latency, and be decimetres
and tens of milliseconds off, because the information rests on the model's white noise
and nothing else. So before the fit, each latency and mounting knob is checked against
the motion that makes it observable; a knob the flight did not excite is held at its
prior from the start (and says which manoeuvre would excite it), and the information
decides only among the knobs the flight did move.

* a latency: its aid source's :attr:`~nav_tune.aiding.AidSource.latency_excitation` —
  horizontal acceleration for the GPS (the GPS velocity's changes, ≥ :data:`ACCEL_MPS2`
  for ≥ :data:`MIN_DURATION_S`), yaw rate for the heading (≥ :data:`RATE_RADPS`),
  vertical acceleration for a height;
* a mounting position, axis i: the attitude swept about the two other body axes (the
  range of the integrated gyro within a :data:`SWEEP_WINDOW_S` window, ≥ :data:`SWEEP_RAD`,
  the gyro's median taken out first so its bias does not sweep by itself): a lever arm
  along x shows only when the body turns about y or z.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np

from nav_tune.aiding import AID_SOURCES, LatencyExcitation
from nav_tune.estimation import ReplayInputs
from nav_tune.tuning.space import ParameterSpace

ACCEL_MPS2: Final = 2.0
VERTICAL_ACCEL_MPS2: Final = 0.5
RATE_RADPS: Final = 0.5
MIN_DURATION_S: Final = 5.0
SWEEP_RAD: Final = 0.35  # 20°
SWEEP_WINDOW_S: Final = 10.0

MANOEUVRE: Final[dict[LatencyExcitation, str]] = {
    "horizontal_acceleration": f"dashes or figure-eights with ≥ {ACCEL_MPS2:g} m/s² horizontal "
    f"acceleration for ≥ {MIN_DURATION_S:g} s in all make the latency observable",
    "yaw_rate": f"turns at ≥ {RATE_RADPS:g} rad/s of yaw for ≥ {MIN_DURATION_S:g} s make the "
    "latency observable",
    "vertical_acceleration": f"climbs and descents with ≥ {VERTICAL_ACCEL_MPS2:g} m/s² vertical "
    f"acceleration for ≥ {MIN_DURATION_S:g} s make the latency observable",
}
MOUNT_MANOEUVRE: Final = (
    "rotations sweeping ≥ 20° about each of the other two body axes (yaw turns for x and y, "
    "rolls and pitches for z) make this mounting axis observable"
)


@dataclass(frozen=True)
class Excitation:
    """What the flight did: seconds of each kind of motion and the attitude swept.

    ``seconds`` by :data:`~nav_tune.aiding.LatencyExcitation`; ``sweep_rad`` per body axis
    x, y, z: the largest range of the integrated gyro rate about it within one
    :data:`SWEEP_WINDOW_S` window (rad)."""

    seconds: dict[str, float]
    sweep_rad: tuple[float, float, float]


def flight_excitation(inputs: ReplayInputs) -> Excitation:
    """The flight's motion from the GPS velocity (NED accelerations between fixes) and the
    gyro (rates and swept attitude, body FRD)."""
    seconds = dict.fromkeys(("horizontal_acceleration", "vertical_acceleration", "yaw_rate"), 0.0)
    gv = inputs.gps_velocity
    if len(gv.t_s) > 2:
        v = np.stack(gv.value, axis=1)
        dt = np.diff(gv.t_s)
        ok = dt > 0
        a = np.diff(v, axis=0)[ok] / dt[ok, None]
        seconds["horizontal_acceleration"] = float(
            dt[ok][np.hypot(a[:, 0], a[:, 1]) >= ACCEL_MPS2].sum()
        )
        seconds["vertical_acceleration"] = float(
            dt[ok][np.abs(a[:, 2]) >= VERTICAL_ACCEL_MPS2].sum()
        )
    t = inputs.imu.t_s
    sweep = (0.0, 0.0, 0.0)
    if len(t) > 2:
        g = np.stack(inputs.imu.gyro, axis=1)
        dt = np.diff(t)
        dt = np.where((dt > 0) & (dt < 0.5), dt, 0.0)  # no integration across gaps
        seconds["yaw_rate"] = float(dt[np.abs(g[1:, 2]) >= RATE_RADPS].sum())
        # The bias (≈ the median rate of a flight that turns both ways or hovers) would
        # sweep 0.6 rad in a minute at 0.01 rad/s: taken out, and windows kept short.
        rate = g - np.median(g, axis=0)
        angle = np.concatenate([np.zeros((1, 3)), np.cumsum(rate[1:] * dt[:, None], axis=0)])
        window = np.floor((t - t[0]) / SWEEP_WINDOW_S).astype(np.int64)
        best = np.zeros(3)
        for w in np.unique(window):
            part = angle[window == w]
            best = np.maximum(best, np.ptp(part, axis=0))
        sweep = (float(best[0]), float(best[1]), float(best[2]))
    return Excitation(seconds, sweep)


def unexcited_knobs(space: ParameterSpace, excitation: Excitation) -> dict[int, str]:
    """The latency and mounting knobs the flight did not excite, with the manoeuvre that
    would (by knob position)."""
    rows = {row.latency_key: row for row in AID_SOURCES}
    out: dict[int, str] = {}
    for i, knob in enumerate(space.knobs):
        if knob.kind == "latency" and knob.key in rows:
            need = rows[knob.key].latency_excitation
            if excitation.seconds.get(need, 0.0) < MIN_DURATION_S:
                out[i] = MANOEUVRE[need]
        elif knob.kind == "mount" and knob.index is not None:
            others = [excitation.sweep_rad[j] for j in range(3) if j != knob.index]
            if max(others) < SWEEP_RAD:
                out[i] = MOUNT_MANOEUVRE
    return out
