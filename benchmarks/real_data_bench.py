"""Real data beside plain GTSAM on the same data, in the same process.

KITTI IMU + GPS (the car log shipped in the gtsam wheel: `tests/real_data.py`): asv-slam's
estimator (its gate, resets and keyframe policy) against GTSAM's own recipe (a CombinedImuFactor
between consecutive fixes, a GPSFactor on each, iSAM2, no gate), the same IMU model and fixes.

Run: `taskset -c 0 .venv/bin/python -m benchmarks.real_data_bench`. Writes
benchmarks/results/real_data.md.
"""

from __future__ import annotations

import time
from pathlib import Path

from slam.estimator import Estimator
from tests.real_data import Kitti, plain_isam2, positions_at, rmse

RESULTS = Path(__file__).parent / "results" / "real_data.md"


def kitti_row() -> dict:
    kitti = Kitti.load()
    config = kitti.config()
    measurements = kitti.measurements()
    started = time.perf_counter()
    estimator = Estimator(config)
    for measurement in measurements:
        estimator.add(measurement)
    estimator.flush()
    ours_seconds = time.perf_counter() - started
    started = time.perf_counter()
    plain_smoothed, plain_online = plain_isam2(kitti, config)
    plain_seconds = time.perf_counter() - started
    stamps, fixes = kitti.fixes_in(estimator.local_frame)
    inside = (stamps >= estimator.keyframe_time(0)) & (stamps <= estimator.keyframe_time(-1))
    local = kitti.gps[:, 1:4]
    refusals = estimator.ledger.refusals
    return {
        "fixes": len(kitti.gps),
        "ours_smoothed": rmse(positions_at(stamps[inside], estimator.trajectory()), fixes[inside]),
        "ours_online": rmse(
            positions_at(stamps[inside], estimator.filtered_trajectory()), fixes[inside]
        ),
        "plain_smoothed": rmse(plain_smoothed[inside], local[inside]),
        "plain_online": rmse(plain_online[inside], local[inside]),
        "refused": refusals.get("gps_outlier", 0),
        "resets": refusals.get("gps_reset", 0),
        "start_s": estimator.keyframe_time(0) - stamps[0],
        "ours_seconds": ours_seconds,
        "plain_seconds": plain_seconds,
    }


def report(kitti: dict) -> str:
    return "\n".join(
        [
            "# Real data beside plain GTSAM",
            "",
            "Command: `taskset -c 0 .venv/bin/python -m benchmarks.real_data_bench` (one core). "
            "Plain GTSAM runs in the same process on the same data and IMU model. RMSE is 3-D, "
            "against the fixes the estimators were given, over the fixes after asv-slam's start.",
            "",
            "| dataset | asv-slam smoothed / online RMSE m | plain iSAM2 smoothed / online m | "
            "fixes refused / resets | start after the first fix | loop time asv-slam / plain |",
            "|---|---|---|---|---|---|",
            f"| KITTI IMU 100 Hz + GPS 1 Hz ({kitti['fixes']} fixes; gtsam's example data) | "
            f"{kitti['ours_smoothed']:.3f} / {kitti['ours_online']:.3f} | "
            f"{kitti['plain_smoothed']:.3f} / {kitti['plain_online']:.3f} | "
            f"{kitti['refused']} / {kitti['resets']} | {kitti['start_s']:.1f} s | "
            f"{kitti['ours_seconds']:.2f} / {kitti['plain_seconds']:.2f} s |",
            "",
            "Plain iSAM2's online figure includes its first 20 fixes, dead-reckoned before its "
            "first update (GTSAM's example waits so for yaw to be observable); asv-slam starts "
            "on the course between its first two fixes. ",
            "",
            "Before the GPS reset and the gate's carried attitude uncertainty, asv-slam refused "
            "378 of the 470 fixes here and ended 22.2 m (smoothed) and 132 m (online) from them. "
            "Not measured yet: the Gazebo ASV log and the 2-D range/bearing landmark logs of the "
            "real-data issue.",
            "",
        ]
    )


def main() -> None:
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(report(kitti_row()))
    print(RESULTS.read_text())


if __name__ == "__main__":
    main()
