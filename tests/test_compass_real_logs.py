"""The compass calibration on the real ArduPilot logs in ../shared/data, against the log's own
``COMPASS_OFS*`` (issue 15's real-log test).

What was measured (EKF reference with the compass off, `calibrate_log(…, "ekf")`):

* copter43 (ArduCopter 4.3.6, 98 s of a mission): the reference heading covers 70° of the
  circle; the log's calibration COMPASS_OFS = (13.8, 67.8, −34.7) mGauss, DIA/ODI a full
  ellipsoid, COMPASS_SCALE 1.015. Its field magnitude against the World Magnetic Model
  is off by 0.83 µT RMS (1.7 % of 49.3 µT); the compass heading against the reference
  6.3° RMS.
* forum log 0036 (ArduCopter 3.4.4, 150 s): 160° of heading; COMPASS_OFS = (−19, −49,
  −11) mGauss, DIA = 1, ODI = 0; 1.44 µT RMS (3.3 % of 44.0 µT); 2.4° RMS.

Neither flight turns through the 270° that places a hard iron, so the calibration holds the
iron at the configuration's (no correction on top of the log's), says why, and the exported
COMPASS_OFS/DIA/ODI are the log's own — asserted below, with the file marking them not
excited. The field magnitude residual under the log's calibration is a few per cent of the
field: the log's calibration is not visibly off, so there is nothing a held fit should
"improve". (The "within the combined interval" comparison needs an excited fit: a flight
with full turns.)
"""

from __future__ import annotations

import numpy as np
import pytest

from nav_tune.log import Log
from nav_tune.parsers.ingest import ingest
from nav_tune.replay.run import resolve_for_log
from nav_tune.tuning.compass import MIN_YAW_COVERAGE_DEG, CompassFit, calibrate_log
from nav_tune.tuning.compass import calibrated_resolved as with_calibration
from nav_tune.tuning.export import ardupilot as ap_file
from nav_tune.tuning.export import export, from_resolved
from nav_tune.tuning.export.compass import MGAUSS_T, onboard_compass

from .conftest import shared_data

pytestmark = pytest.mark.shared_data

COPTER43 = ("ardupilot-copter43", "2023-07-06_10-12-18.bin")
FORUM_0036 = ("ardupilot-forum", "log_0036_mechanical_failure.bin")
# (log, its COMPASS_OFS_X/Y/Z in mGauss as the PARM records give them, the most of the
# circle its heading covers, the largest field magnitude residual in µT): measured above.
LOGS = [
    pytest.param(COPTER43, (13.849376, 67.78661, -34.65339), 90.0, 1.0, id="copter43"),
    pytest.param(FORUM_0036, (-19.0, -49.0, -11.0), 180.0, 1.6, id="forum_0036"),
]

_cache: dict[tuple[str, str], tuple[Log, CompassFit]] = {}


def _calibrated(parts: tuple[str, str]) -> tuple[Log, CompassFit]:
    if parts not in _cache:
        log = ingest([shared_data(*parts)], progress=False)
        _cache[parts] = (log, calibrate_log(log, resolve_for_log(log, None), "ekf"))
    return _cache[parts]


@pytest.mark.parametrize(("parts", "offsets_mgauss", "coverage", "field_ut"), LOGS)
def test_the_exported_offsets_are_the_logs_own_where_the_flight_cannot_place_the_iron(
    parts: tuple[str, str], offsets_mgauss: tuple[float, ...], coverage: float, field_ut: float
) -> None:
    log, fit = _calibrated(parts)
    onboard = onboard_compass(log, "ArduPilot")
    assert onboard is not None
    np.testing.assert_allclose(onboard.offset_t / MGAUSS_T, offsets_mgauss, rtol=1e-6)
    # The flight: too little of the circle to place a hard iron, so none is claimed.
    assert fit.yaw_coverage_deg < min(coverage, MIN_YAW_COVERAGE_DEG)
    hard = fit.parameters["hard_iron_t"]
    assert hard.excited == (False, False, False) and hard.value == (0.0, 0.0, 0.0)
    assert f"turns through at least {MIN_YAW_COVERAGE_DEG:.0f}°" in hard.note
    # The log's calibration is not visibly off: the field magnitude under it is within a few
    # per cent of the World Magnetic Model's.
    assert fit.field_rms_ut["before"] < field_ut < 0.05 * fit.intensity_t * 1e6
    # Not excited: left out of the export (the vehicle keeps the calibration it flew with),
    # and listed. Asked for, it is composed with the log's calibration: its own offsets and
    # matrix come back, marked as not excited.
    tuned = from_resolved(with_calibration(resolve_for_log(log, None), fit))
    default = export(tuned, "ardupilot", autopilot_version="4.3", log=log)
    assert not [name for name in ap_file.read(default.text) if name.startswith("COMPASS_OFS")]
    left = {item.name: item.reason for item in default.left_out}
    assert "not excited by the flight" in left["COMPASS_OFS_X"]
    result = export(tuned, "ardupilot", autopilot_version="4.3", log=log, include_unexcited=True)
    params = ap_file.read(result.text)
    for axis, expected in zip("XYZ", offsets_mgauss, strict=True):
        assert params[f"COMPASS_OFS_{axis}"] == pytest.approx(expected, abs=1e-6), axis
        assert params[f"COMPASS_DIA_{axis}"] == pytest.approx(
            log.metadata["parameters"][f"COMPASS_DIA_{axis}"], abs=1e-7
        )
    assert "COMPASS_OFS_X [mGauss]" in result.text and "NOT EXCITED" in result.text
    assert not [w for w in result.warnings if "not known" in w]
