"""The true motion of a simulated vehicle: the interface between trajectories and sensors."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

GRAVITY_MPS2 = 9.80665  # standard gravity, NED down; the simulator's flat-earth gravity


@dataclass(frozen=True)
class TruthSamples:
    """True state at times ``t_s`` (N samples), flat-earth NED about the simulation origin.

    * ``position_ned_m`` (N, 3): centre of gravity, m;
    * ``velocity_ned_mps`` (N, 3), ``accel_ned_mps2`` (N, 3): its first and second
      time derivatives (kinematic acceleration, gravity not included);
    * ``quat_body_to_ned`` (N, 4): Hamilton, scalar first, body FRD → NED, unit norm;
    * ``omega_body_radps`` (N, 3): body angular rate in body axes
      (q̇ = ½ q ⊗ (0, ω));
    * ``omega_dot_body_radps2`` (N, 3): its time derivative.

    All derivatives are exact (analytic), so integrating them reproduces the
    samples to numerical precision.
    """

    t_s: FloatArray
    position_ned_m: FloatArray
    velocity_ned_mps: FloatArray
    accel_ned_mps2: FloatArray
    quat_body_to_ned: FloatArray
    omega_body_radps: FloatArray
    omega_dot_body_radps2: FloatArray

    def __len__(self) -> int:
        return len(self.t_s)


class Trajectory(Protocol):
    """A smooth 6-DOF trajectory defined on [0, duration_s]."""

    @property
    def duration_s(self) -> float: ...

    def sample(self, t_s: FloatArray) -> TruthSamples:
        """The true state at each time of ``t_s`` (seconds from the start, any order)."""
        ...
