"""The built-in simulated flights: the thesis' figures 16–18 and test flights for tuning.

Every scenario starts on the ground at rest: the centre of gravity is
:data:`GROUND_CG_HEIGHT_M` above the flat terrain (``pd = -0.5 m``; the R-Max
fuselage is 1.08 m tall), the nose north unless said otherwise, so that a
filter can initialise from a few seconds of static data (thesis §3.2.4).
Heights are of the centre of gravity above the terrain at 0 (``pd = -h``);
feet are converted exactly (1 ft = 0.3048 m). Everything is deterministic
(noise belongs to the sensor models, seeded by ``--seed``).

``build(duration_s)`` respects the requested duration: a longer duration
stretches the scenario's hover or ground segment(s) named in its
description; a shorter one truncates the flight at that time (the vehicle
may be mid-manoeuvre at the end). ``settings`` are overrides of the
simulation settings, with the dotted keys of ``--set``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Final

import numpy as np

from nav_tune.errors import NavTuneError
from nav_tune.sim.trajectory import FT_M, FlightPlan, KnotTrajectory, Vec3
from nav_tune.sim.truth import Trajectory

GROUND_CG_HEIGHT_M: Final = 0.5  # CG above the skid contact plane when landed
CRUISE_SPEED_MPS: Final = 10.0  # mission cruise speed
_CRUISE_ACCEL_MPS2: Final = 1.5  # peak acceleration of mission speed changes and turns
_PEAK_FACTOR: Final = 2.1875  # peak |a| = 2.1875·|Δv|/T for a knot-to-knot velocity change
_DEG: Final = math.pi / 180


@dataclass(frozen=True)
class Scenario:
    """A named built-in flight: its trajectory builder and the settings it needs."""

    name: str
    description: str
    default_duration_s: float
    build: Callable[[float], Trajectory]  # duration_s -> trajectory (deterministic)
    settings: Mapping[str, Any]  # overrides of simulation settings, dotted --set keys


# --- route building -------------------------------------------------------------------


def _unit(v: np.ndarray) -> np.ndarray:
    unit: np.ndarray = v / float(np.linalg.norm(v))
    return unit


def _unwrap_to(angle: float, reference: float) -> float:
    """``angle`` shifted by whole turns to lie within π of ``reference``."""
    return reference + (angle - reference + math.pi) % (2 * math.pi) - math.pi


def _course(u: np.ndarray, reference: float) -> float:
    return _unwrap_to(math.atan2(float(u[1]), float(u[0])), reference)


def _turn_time(speed: float, u_in: np.ndarray, u_out: np.ndarray, accel: float) -> float:
    dv = speed * float(np.linalg.norm(u_out - u_in))
    return max(2.0, _PEAK_FACTOR * dv / accel)


def _tuple3(v: np.ndarray) -> Vec3:
    return (float(v[0]), float(v[1]), float(v[2]))


def fly_route(
    plan: FlightPlan,
    waypoints: Sequence[Vec3],
    speed_mps: float,
    accel_mps2: float,
    align_s: float = 5.0,
) -> FlightPlan:
    """Fly from the current hover through ``waypoints`` (NED, m) and stop in hover at the last.

    The vehicle first yaws in place (``align_s``) to face the first leg,
    accelerates to ``speed_mps``, flies straight legs nose first, rounds each
    interior waypoint with a smooth turn (cutting the corner; speed dips to
    ``speed·cos(Δχ/2)``), and decelerates into the last waypoint. Speed
    changes and turns peak at ``accel_mps2``.
    """
    pts = [np.array(plan.last.position_ned_m), *(np.array(w, dtype=float) for w in waypoints)]
    dirs = [_unit(b - a) for a, b in itertools.pairwise(pts)]
    ramp_s = _PEAK_FACTOR * speed_mps / accel_mps2
    ramp_d = speed_mps * ramp_s / 2
    turn_s = [_turn_time(speed_mps, a, b, accel_mps2) for a, b in itertools.pairwise(dirs)]
    cut = [0.0, *(speed_mps * t / 2 for t in turn_s), 0.0]  # distance saved before/after corners
    yaw = _course(dirs[0], plan.last.yaw_rad)
    plan.move_by(align_s, yaw_by_rad=yaw - plan.last.yaw_rad)
    plan.through(
        ramp_s, _tuple3(pts[0] + ramp_d * dirs[0]), _tuple3(speed_mps * dirs[0]), yaw_rad=yaw
    )
    for i, u in enumerate(dirs):
        start = ramp_d if i == 0 else cut[i]
        end = ramp_d if i == len(dirs) - 1 else cut[i + 1]
        straight = float(np.linalg.norm(pts[i + 1] - pts[i])) - start - end
        if straight < -1e-9:
            raise ValueError(f"route leg {i} is too short for its turns ({straight:.1f} m)")
        if straight > 1e-9:
            plan.through(
                straight / speed_mps,
                _tuple3(pts[i + 1] - end * u),
                _tuple3(speed_mps * u),
                yaw_rad=yaw,
            )
        if i < len(dirs) - 1:
            yaw = _course(dirs[i + 1], yaw)
            after = pts[i + 1] + cut[i + 1] * dirs[i + 1]
            plan.through(turn_s[i], _tuple3(after), _tuple3(speed_mps * dirs[i + 1]), yaw_rad=yaw)
    return plan.through(ramp_s, _tuple3(pts[-1]), yaw_rad=yaw)


# --- scenarios ------------------------------------------------------------------------


def _check_duration(duration_s: float) -> float:
    d = float(duration_s)
    if not (math.isfinite(d) and d > 0):
        raise NavTuneError(f"duration must be a positive number of seconds, got {duration_s!r}")
    return d


def _on_ground(yaw_rad: float = 0.0) -> FlightPlan:
    return FlightPlan((0.0, 0.0, -GROUND_CG_HEIGHT_M), yaw_rad)


def _stretched(make: Callable[[float], FlightPlan], duration_s: float) -> KnotTrajectory:
    """``make(extra_s)`` with the extra time that makes the plan last ``duration_s``."""
    duration = _check_duration(duration_s)
    nominal = make(0.0).t_s
    return make(max(0.0, duration - nominal)).build(duration)


def _fig16_plan(extra_s: float) -> FlightPlan:
    return (
        _on_ground()
        .hold(5.0)
        .move_to_height(6.0, 10 * FT_M)
        .hold(6.0)
        .move_by(12.0, north_m=100 * FT_M)
        .hold(6.0 + extra_s)
    )


def _fig17(duration_s: float) -> KnotTrajectory:
    return _on_ground().hold(_check_duration(duration_s)).build()


def _fig18_plan(extra_s: float) -> FlightPlan:
    return (
        _on_ground()
        .hold(5.0)
        .move_to_height(10.0, 30 * FT_M)
        .hold(10.0)
        .move_to_height(6.0, 50 * FT_M)
        .hold(3.0)
        .move_to_height(6.0, 30 * FT_M)
        .hold(5.0 + extra_s)
    )


def _aggressive_plan(extra_s: float) -> FlightPlan:
    rate = 90 * _DEG
    plan = _on_ground().hold(5.0).move_to_height(5.0, 6.0).hold(2.0)
    plan.pirouette(4.0, rate).hold(1.0)
    plan.move_by(8.0, north_m=30.0).hold(1.0)  # 4.4 m/s² peak, heading 135°: both body axes
    plan.move_by(7.0, east_m=25.0, yaw_by_rad=-math.pi).hold(1.0)  # 4.8 m/s², spinning
    plan.move_by(5.0, up_m=8.0, yaw_by_rad=math.pi / 2).hold(1.0)  # ≈ 3 m/s² vertical
    n, e, d = plan.last.position_ned_m
    weave = [(n + 30.0 + 25.0 * k, e + (6.0 if k % 2 == 0 else -6.0), d) for k in range(5)]
    fly_route(plan, [*weave, (n + 160.0, e, d)], speed_mps=7.0, accel_mps2=3.5, align_s=2.5)
    plan.pirouette(3.0, -rate).hold(1.0)
    fly_route(plan, [(0.0, 0.0, -6.0)], speed_mps=10.0, accel_mps2=3.0, align_s=4.0)  # descending
    return plan.hold(3.0 + extra_s)


def _ground_run(duration_s: float) -> KnotTrajectory:
    return _on_ground().hold(_check_duration(duration_s)).build()


# Each lap flies two routes (north, east, height in m about the start), hovering 10 s
# after each: at the survey point (500, 400, 50) and back over the start.
_MISSION_ROUTE: Final = (
    ((500.0, 0.0, 30.0), (500.0, 400.0, 50.0)),
    ((100.0, 600.0, 50.0), (-200.0, 300.0, 30.0), (0.0, 0.0, 30.0)),
)
_MISSION_LAP_HOVER_S: Final = 3.0  # nominal hover per lap at the start point, after the pirouette


def _mission_plan(laps: int, extra_per_lap_s: float) -> FlightPlan:
    plan = _on_ground().hold(10.0).move_to_height(15.0, 30.0).hold(5.0)
    for _ in range(laps):
        plan.pirouette(10.0, 30 * _DEG, ramp_s=2.0).hold(_MISSION_LAP_HOVER_S + extra_per_lap_s)
        for leg in _MISSION_ROUTE:
            fly_route(plan, [(n, e, -h) for n, e, h in leg], CRUISE_SPEED_MPS, _CRUISE_ACCEL_MPS2)
            plan.hold(10.0)
    return plan.move_to_height(20.0, GROUND_CG_HEIGHT_M).hold(10.0)


def _mission(duration_s: float) -> KnotTrajectory:
    duration = _check_duration(duration_s)
    fixed = _mission_plan(0, 0.0).t_s
    lap = _mission_plan(1, 0.0).t_s - fixed
    laps = max(1, int((duration - fixed) // lap))
    extra = max(0.0, (duration - fixed - laps * lap) / laps)
    return _mission_plan(laps, extra).build(duration)


def _ft(x: float) -> str:
    return f"{x} ft ({x * FT_M:.3f} m)"


SCENARIOS: Final[Mapping[str, Scenario]] = MappingProxyType(
    {
        s.name: s
        for s in (
            Scenario(
                "fig16",
                f"thesis figure 16: 5 s on the ground, take-off to {_ft(10)}, hover 6 s, "
                f"translate {_ft(100)} north in 12 s (≈2 m/s²), hover (stretched)",
                35.0,
                lambda d: _stretched(_fig16_plan, d),
                MappingProxyType({"engine.running": True}),
            ),
            Scenario(
                "fig17",
                "thesis figure 17: static on the ground, engine off (the model held in place), "
                "GPS lost from 15 s to 30 s; sonar on",
                45.0,
                _fig17,
                MappingProxyType(
                    {
                        "engine.running": False,
                        "gps.outages_s": [[15.0, 30.0]],
                        "sonar.enabled": True,
                    }
                ),
            ),
            Scenario(
                "fig18",
                f"thesis figure 18: take-off to {_ft(30)}, hover 10 s, climb to {_ft(50)} "
                "(beyond the sonar's 35 ft) in 6 s, hover 3 s, back to 30 ft, hover (stretched); "
                "sonar on, radar off",
                45.0,
                lambda d: _stretched(_fig18_plan, d),
                MappingProxyType(
                    {"engine.running": True, "sonar.enabled": True, "radar.enabled": False}
                ),
            ),
            Scenario(
                "aggressive",
                "manoeuvres for latency and lever-arm identification: pirouettes at ±90°/s, "
                "4–5 m/s² dashes, a sideways spinning translation, 8 m climb and descent, a 7 m/s "
                "slalom with 3.5 m/s² turns; final hover (stretched)",
                120.0,
                lambda d: _stretched(_aggressive_plan, d),
                MappingProxyType({"engine.running": True}),
            ),
            Scenario(
                "ground-run",
                "static on the ground with the engine running (22 Hz vibration) for IMU noise "
                "identification",
                600.0,
                _ground_run,
                MappingProxyType(
                    {
                        "engine.running": True,
                        "imu.vibration_amplitude_mps2": 0.8,
                        "imu.vibration_frequency_hz": 22.0,
                    }
                ),
            ),
            Scenario(
                "mission",
                "benchmark mission: take-off to 30 m, laps of a 2.1 km five-waypoint circuit at "
                "10 m/s (turns ≤ 1.5 m/s², climbs 30↔50 m, a survey hover, a 30°/s pirouette per "
                "lap), landing; whole laps fit the duration, lap hovers stretched",
                1800.0,
                _mission,
                MappingProxyType({"engine.running": True, "radar.enabled": True}),
            ),
        )
    }
)


def describe() -> str:
    """One paragraph per scenario: name, default duration, description and settings."""
    lines = []
    for s in SCENARIOS.values():
        sets = ", ".join(f"{k}={v}" for k, v in s.settings.items()) or "none"
        lines.append(f"{s.name} ({s.default_duration_s:g} s): {s.description}. Settings: {sets}")
    return "\n".join(lines)
