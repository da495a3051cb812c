"""Print the README's table: nav_tune's EKF replay against each real log's onboard filter.

Usage: ``python tools/replay_agreement.py`` (needs ../shared/data). Each log is replayed
with the default configuration (its vehicle facts, then thesis Table 2); the figures are
RMS differences against the log's own onboard estimate (core 0), with the IMU stream the
replay used (the summary's ``imu_stream``) and its rate, the height source (the barometer
where the replay fused it, as the onboard filter did) and, where the log has truth (PX4
SITL ``*_groundtruth``), nav_tune's and the onboard filter's horizontal and vertical
position RMS against the truth side by side (``truth`` and ``truth.onboard``; "n/c": not comparable, the reason
in the summary).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from nav_tune.parsers.ingest import ingest
from nav_tune.replay.run import run_replay

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
LOGS = (
    (
        "ardupilot-copter43",
        "2023-07-06_10-12-18.bin",
        "ArduCopter 4.3.6, EKF3",
    ),
    (
        "ardupilot-forum",
        "log_0036_mechanical_failure.bin",
        "ArduCopter forum log; onboard height from the barometer",
    ),
    ("px4-ulog", "sample_px4_events.ulg", "PX4 SITL, EKF2"),
    ("px4-ulog", "sample_logging_tagged_and_default_params.ulg", "PX4 SITL, EKF2"),
)
HEADER = (
    "log",
    "duration",
    "IMU stream",
    "IMU samples",
    "height from",
    "horizontal m",
    "vertical m",
    "velocity m/s",
    "attitude °",
    "GPS accepted",
    "vs truth, horizontal m: nav_tune / onboard",
    "vs truth, vertical m",
)


def figure(values: Mapping[str, Any] | None, key: str, digits: int) -> str:
    """One figure of a summary block: "n/c" where it is not comparable (None), blank where
    the block is absent."""
    if values is None:
        return ""
    value = values.get(key)
    return "n/c" if value is None else f"{value:.{digits}f}"


def height_source(summary: Mapping[str, Any]) -> str:
    """The height aids the replay accepted updates of: the barometer and/or the GPS."""
    used = [
        label
        for sensor, label in (("baro", "barometer"), ("gps_position", "GPS"))
        if summary["sensors"].get(sensor, {}).get("accepted", 0) > 0
    ]
    return " + ".join(used) or "none"


def versus_truth(summary: Mapping[str, Any], key: str) -> str:
    """nav_tune's and the onboard filter's RMS ``key`` (m) against the truth."""
    truth = summary.get("truth")
    if truth is None:
        return "no truth"
    return f"{figure(truth, key, 3)} / {figure(truth.get('onboard'), key, 3) or 'no onboard'}"


def row(folder: str, name: str, what: str, s: Mapping[str, Any]) -> str:
    o = s["vs_onboard"]
    gps = s["sensors"].get("gps_position", {"accepted": 0, "updates": 0})
    imu = s["imu_stream"]
    cells = (
        f"`{folder}/{name}` ({what})",
        f"{s['duration_s']:.0f} s",
        f"{imu['name']} {imu['rate_hz']:.0f} Hz",
        f"{s['imu_samples']:,}",
        height_source(s),
        figure(o, "horizontal_rms_m", 3),
        figure(o, "vertical_rms_m", 3),
        figure(o, "velocity_rms_mps", 3),
        figure(o, "attitude_rms_deg", 2),
        f"{gps['accepted']}/{gps['updates']}",
        versus_truth(s, "horizontal_rms_m"),
        versus_truth(s, "vertical_rms_m"),
    )
    return "| " + " | ".join(cells) + " |"


def main() -> None:
    logging.basicConfig(level=logging.ERROR)
    print("| " + " | ".join(HEADER) + " |")
    print("|---|---:|---|---:|---|---:|---:|---:|---:|---:|---:|---:|")
    for folder, name, what in LOGS:
        path = DATA / folder / name
        if not path.exists():
            print(f"| {folder}/{name} | absent |" + " |" * (len(HEADER) - 2))
            continue
        print(row(folder, name, what, run_replay(ingest([path])).summary), flush=True)


if __name__ == "__main__":
    main()
