"""The ICAO standard atmosphere's troposphere: pressure height and its inverse.

The one place in Python for the formula the barometer update uses (its C++ twin is
``isa_height_m`` in cpp/include/nav_tune/ekf/aid/baro.hpp): the numpy oracle and the
smoother turn pressures into heights with it, the simulator heights into pressures.
Written out rather than taken from a library: it is two lines, and it must be exactly
the flight code's formula (T₀ = 288.15 K, L = 0.0065 K/m, exponent R·L/(g·M) = 0.190263,
ICAO Doc 7488), not a more complete atmosphere model.
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np
import numpy.typing as npt

ISA_T0_OVER_L_M: Final = 288.15 / 0.0065  # T₀/L, m
ISA_EXPONENT: Final = 0.190263  # R L / (g M), dry air
SEA_LEVEL_PA: Final = 101325.0  # ISA sea-level pressure, Pa


def isa_height_m(p_pa: float, qnh_pa: float = SEA_LEVEL_PA) -> float:
    """Pressure height, m, of static pressure ``p_pa`` (Pa) over sea-level ``qnh_pa``:
    (T₀/L)(1 − (p/qnh)^0.190263). NaN for p ≤ 0 (or NaN)."""
    if not p_pa > 0.0:
        return math.nan
    return float(ISA_T0_OVER_L_M * (1.0 - (p_pa / qnh_pa) ** ISA_EXPONENT))


def isa_pressure_pa(
    height_m: npt.NDArray[np.float64], qnh_pa: float = SEA_LEVEL_PA
) -> npt.NDArray[np.float64]:
    """Static pressure, Pa, at pressure heights ``height_m`` (m) over ``qnh_pa``: the
    inverse of :func:`isa_height_m`."""
    return np.asarray(qnh_pa * (1.0 - height_m / ISA_T0_OVER_L_M) ** (1.0 / ISA_EXPONENT))
