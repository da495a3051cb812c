"""Print the README's table: nav_tune's EKF replay against each real log's onboard filter.

Usage: ``python tools/replay_agreement.py`` (needs ../shared/data). Each log is replayed
with the default configuration (its vehicle facts, then thesis Table 2); the figures are
RMS differences against the log's own onboard estimate (core 0).
"""

from __future__ import annotations

import logging
from pathlib import Path

from nav_tune.parsers.ingest import ingest
from nav_tune.replay.run import run_replay

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
LOGS = (
    (
        "ardupilot-copter43",
        "2023-07-06_10-12-18.bin",
        "ArduCopter 4.3.6, EKF3; IMU logged at 25 Hz",
    ),
    (
        "ardupilot-forum",
        "log_0036_mechanical_failure.bin",
        "ArduCopter forum log, 24 Hz IMU; onboard height from the barometer",
    ),
    ("px4-ulog", "sample_px4_events.ulg", "PX4 SITL, EKF2"),
    ("px4-ulog", "sample_logging_tagged_and_default_params.ulg", "PX4 SITL, EKF2"),
)


def main() -> None:
    logging.basicConfig(level=logging.ERROR)
    print(
        "| log | duration | IMU samples | horizontal m | vertical m | velocity m/s | attitude ° | GPS accepted |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for folder, name, what in LOGS:
        path = DATA / folder / name
        if not path.exists():
            print(f"| {folder}/{name} | absent | | | | | | |")
            continue
        s = run_replay(ingest([path])).summary
        o = s["vs_onboard"]
        gps = s["sensors"].get("gps_position", {"accepted": 0, "updates": 0})
        print(
            f"| `{folder}/{name}` ({what}) | {s['duration_s']:.0f} s | {s['imu_samples']:,} "
            f"| {o['horizontal_rms_m']:.3f} | {o['vertical_rms_m']:.3f} | {o['velocity_rms_mps']:.3f} "
            f"| {o['attitude_rms_deg']:.2f} | {gps['accepted']}/{gps['updates']} |"
        )


if __name__ == "__main__":
    main()
