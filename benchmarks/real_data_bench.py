"""Real data beside plain GTSAM on the same data, in the same process.

The logs shipped in the gtsam wheel (KITTI IMU + GPS, Gazebo ASV, Victoria Park), compared as
`tests/real_data.py` compares them for the tests: asv-slam's estimator against GTSAM's own
recipe on the same data (for IMU + GPS a CombinedImuFactor between consecutive fixes, a
GPSFactor on each, iSAM2, no gate, the same IMU model).

Run: `taskset -c 0 .venv/bin/python -m benchmarks.real_data_bench`. Writes
benchmarks/results/real_data.md.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from slam.estimator import Estimator
from tests.real_data import (
    EPOCH,
    VictoriaPark,
    feed,
    gazebo_comparison,
    kitti_comparison,
    timed,
)

RESULTS = Path(__file__).parent / "results" / "real_data.md"

# A sighting's sigmas as measured: the residuals at the known-association optimum of the first
# 1,000 steps have std 0.28 m in range and 0.072 rad in bearing, where the log's variance says
# 0.63 m and 0.2 rad (GTSAM's reading of it).
CALIBRATED_SIGHTINGS = (0.3, 0.075)  # m, rad


def victoria_rows(steps: int = 1000) -> list[dict]:
    """The first `steps` odometry steps of Victoria Park, ids removed: with the log's noise,
    with the calibrated noise, and with the known association as a control."""
    return [
        victoria_row(steps, None, known=False),
        victoria_row(steps, CALIBRATED_SIGHTINGS, known=False),
        victoria_row(steps, CALIBRATED_SIGHTINGS, known=True),
    ]


def victoria_row(steps: int, sigmas: tuple[float, float] | None, known: bool) -> dict:
    park = VictoriaPark.load().first(steps)
    park.sighting_sigmas = sigmas
    optimum, _ = park.batch_optimum()
    _, plain_seconds = timed(park.plain_isam2)
    config = park.config()
    if known:  # association and merging both left to the tree ids
        landmarks = config.landmarks.model_copy(update={"merge_radius": 0.0})
        config = config.model_copy(update={"landmarks": landmarks})
    estimator = Estimator(config)
    if known:
        park.give_known_association(estimator)
    ours_seconds = feed(estimator, park.measurements())
    trajectory = estimator.trajectory()
    index = np.round((np.array([s for s, _ in trajectory]) - EPOCH) / park.step).astype(int)
    ours = np.array([pose.translation()[:2] for _, pose in trajectory])
    return {
        "steps": steps,
        "noise": "the log's" if sigmas is None else f"{sigmas[0]} m, {sigmas[1]} rad",
        "association": "known (control)" if known else "asv-slam's",
        "rms": float(np.sqrt(np.mean(np.sum((ours - optimum[index]) ** 2, axis=1)))),
        **park.association_score(estimator),
        "ours_seconds": ours_seconds,
        "plain_seconds": plain_seconds,
    }


def report(kitti: dict, gazebo: dict) -> str:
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
            "Gazebo ASV (`gazebo_ASV.csv`, gtsam's example data): a simulated boat's IMU at 100 Hz "
            "and its true track, 10 s west at 2-2.6 m/s; GPS synthesized from the truth at 5 Hz, "
            "sigma 0.3 m (seeded), no heading source. ATE against the truth at the fixes; plain "
            "iSAM2 is given the course of the first second as its start yaw (a straight run "
            "observes none) and a keyframe per fix, as asv-slam's config here has.",
            "",
            "| dataset | asv-slam smoothed / online ATE m | plain iSAM2 smoothed / online m | "
            "start after the first fix | final yaw error | loop time asv-slam / plain |",
            "|---|---|---|---|---|---|",
            f"| Gazebo ASV + GPS 5 Hz | {gazebo['ours_smoothed']:.3f} / "
            f"{gazebo['ours_online']:.3f} | {gazebo['plain_smoothed']:.3f} / "
            f"{gazebo['plain_online']:.3f} | {gazebo['start_s']:.1f} s | "
            f"{gazebo['yaw_deg']:.2f} deg | {gazebo['ours_seconds']:.2f} / "
            f"{gazebo['plain_seconds']:.2f} s |",
            "",
            "Before: the Gazebo run started at 5.2 s (waiting for 12 m of course); started at 1 s "
            "it ended 52.7 deg off in yaw. The hull's sideslip factor (`vessel.sideslip_sigma`) "
            "holds the yaw to the course; the GPS Huber width is now 3 sigma on the 3-D norm.",
            "",
            "Plain iSAM2's online figure includes its first 20 fixes, dead-reckoned before its "
            "first update (GTSAM's example waits so for yaw to be observable); asv-slam starts "
            "on the course between its first two fixes. ",
            "",
            "Before the GPS reset and the gate's carried attitude uncertainty, asv-slam refused "
            "378 of the 470 fixes here and ended 22.2 m (smoothed) and 132 m (online) from them. "
            "",
            "",
        ]
    )


def victoria_report(rows: list[dict]) -> str:
    lines = [
        "Victoria Park (`victoria_park.txt`, gtsam's example data): a car's wheel odometry "
        "(as a twist, exactly each step's motion) and its laser's tree sightings as a planar "
        "target list without the tree ids, 0.2 s a step. Reference: Levenberg-Marquardt on the "
        "Pose2 graph with the known association, with the same sighting noise. Plain iSAM2: "
        "GTSAM's Pose2 loop with the known association, one update per step. Trees found: "
        "mapped landmarks whose sightings are mostly that tree's; duplicates: further "
        "landmarks of a tree already found. The control gives the estimator the tree ids and "
        "no merging (with merging on it ends 0.33 m off, 45 trees: some stand 1 m apart and "
        "are tied into one).",
        "",
        "| steps | sighting noise | association | trajectory RMS from the batch optimum | "
        "trees found / seen | duplicates | sightings on their landmark's tree | "
        "loop time asv-slam / plain iSAM2 |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        lines.append(
            f"| {row['steps']} | {row['noise']} | {row['association']} | {row['rms']:.2f} m | "
            f"{row['found']} / {row['trees']} | {row['duplicates']} | {row['purity']:.0%} | "
            f"{row['ours_seconds']:.1f} / {row['plain_seconds']:.2f} s |"
        )
    return "\n".join([*lines, "", ""])


def main() -> None:
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    kitti, gazebo = kitti_comparison()[2], gazebo_comparison()[1]
    RESULTS.write_text(report(kitti, gazebo) + "\n" + victoria_report(victoria_rows()))
    print(RESULTS.read_text())


if __name__ == "__main__":
    main()
