"""Real data beside plain GTSAM on the same data, in the same process.

The logs shipped in the gtsam wheel (KITTI IMU + GPS, Gazebo ASV, Victoria Park), compared as
`tests/real_data.py` compares them for the tests: asv-slam's estimator against GTSAM's own
recipe on the same data (for IMU + GPS a CombinedImuFactor between consecutive fixes, a
GPSFactor on each, iSAM2, no gate, the same IMU model).

Run: `taskset -c 0 .venv/bin/python -m benchmarks.real_data_bench`. Writes
benchmarks/results/real_data.md.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np

from benchmarks.plain_replay import recording, replay_seconds
from slam.config import RelinearizeThresholds
from slam.estimator import Estimator
from tests.real_data import (
    CALIBRATED_SIGHTINGS,
    HEADING_SIGMAS,
    VictoriaPark,
    feed,
    gazebo_comparison,
    kitti_comparison,
    timed,
)

RESULTS = Path(__file__).parent / "results" / "real_data.md"
SENSITIVITY_HEADINGS = (0.01, 0.0125, 0.015, 0.0175, 0.02)  # rad/sqrt(s)
_DEFAULTS = RelinearizeThresholds()
DEFAULT_POSITIONS = (_DEFAULTS.position, _DEFAULTS.landmark)  # the estimator's, m


def victoria_rows() -> list[dict]:
    """Victoria Park's first 1,000 and 2,000 odometry steps, ids removed: with the log's noise,
    with calibrated sightings, with calibrated sightings and heading, and the known
    association as a control."""
    consistent, conservative = HEADING_SIGMAS
    return [
        victoria_row(1000, None, 0.0, known=False),
        victoria_row(1000, CALIBRATED_SIGHTINGS, 0.0, known=False),
        victoria_row(1000, CALIBRATED_SIGHTINGS, consistent, known=False),
        victoria_row(1000, CALIBRATED_SIGHTINGS, conservative, known=False),
        victoria_row(1000, CALIBRATED_SIGHTINGS, conservative, known=True),
        victoria_row(2000, CALIBRATED_SIGHTINGS, conservative, known=False),
        victoria_row(2000, CALIBRATED_SIGHTINGS, conservative, known=True),
    ]


def victoria_sensitivity() -> list[dict]:
    """asv-slam's association over a range of added heading noise, at both lengths."""
    return [
        victoria_row(steps, CALIBRATED_SIGHTINGS, heading, known=False)
        for steps in (1000, 2000)
        for heading in SENSITIVITY_HEADINGS
    ]


def victoria_thresholds_rows() -> list[dict]:
    """The calibrated runs with the estimator's default relinearization thresholds beside the
    park's looser keyframe and tree positions (tests/real_data.py, VictoriaPark.config)."""
    _, conservative = HEADING_SIGMAS
    rows = []
    for steps in (1000, 2000):
        calibrated = (CALIBRATED_SIGHTINGS, conservative)
        rows.append(victoria_row(steps, *calibrated, known=False, positions=DEFAULT_POSITIONS))
        rows.append(victoria_row(steps, *calibrated, known=False))  # as in the main table
    return rows


@cache  # the sensitivity table repeats three of the main table's runs
def victoria_row(
    steps: int, sigmas, heading_sigma: float, known: bool, positions: tuple | None = None
) -> dict:
    """One run; with `positions` (keyframe, landmark m) as relinearization thresholds instead
    of the park config's."""
    park = VictoriaPark.load().first(steps)
    park.sighting_sigmas, park.heading_sigma = sigmas, heading_sigma
    optimum, _ = park.batch_optimum()
    _, plain_seconds = timed(park.plain_isam2)
    config = park.config()
    if positions is not None:
        thresholds = config.estimator.relinearize_thresholds.model_copy(
            update={"position": positions[0], "landmark": positions[1]}
        )
        estimator_config = config.estimator.model_copy(
            update={"relinearize_thresholds": thresholds}
        )
        config = config.model_copy(update={"estimator": estimator_config})
    if known:  # association and merging both left to the tree ids
        landmarks = config.landmarks.model_copy(update={"merge_radius": 0.0})
        config = config.model_copy(update={"landmarks": landmarks})
    estimator = recording(Estimator(config))
    if known:
        park.give_known_association(estimator)
    ours_seconds = feed(estimator, park.measurements())
    return {
        "steps": steps,
        "noise": "the log's" if sigmas is None else f"{sigmas[0]} m, {sigmas[1]} rad",
        "heading": heading_sigma,
        "association": "known (control)" if known else "asv-slam's",
        "revisit_nis": estimator.ledger.health.get("landmark_revisit_nis_per_dof", float("nan")),
        "rms": park.trajectory_rms(estimator, optimum),
        **park.association_score(estimator),
        "ours_seconds": ours_seconds,
        "same_factors_seconds": replay_seconds(estimator),
        "plain_seconds": plain_seconds,
        "thresholds": config.estimator.relinearize_thresholds,
    }


def report(kitti: dict, gazebo: dict) -> str:
    return "\n".join(
        [
            "# Real data beside plain GTSAM",
            "",
            "Command: `taskset -c 0 .venv/bin/python -m benchmarks.real_data_bench` (one core). "
            "Plain GTSAM runs in the same process on the same data and IMU model. RMSE is 3-D, "
            "against the fixes the estimators were given, over the fixes after asv-slam's start."
            " Loop times: asv-slam's; iSAM2 on its factors, the same iSAM2 calls replayed through"
            " a bare loop (`benchmarks/plain_replay.py`: what asv-slam spends beyond it is "
            "everything around iSAM2); plain, GTSAM's own recipe on the same data. Times on this "
            "shared machine vary by up to 1.5x from run to run; compare within a row.",
            "",
            "| dataset | asv-slam smoothed / online RMSE m | plain iSAM2 smoothed / online m | "
            "fixes refused / resets | start after the first fix | loop time asv-slam / iSAM2 on "
            "its factors / plain |",
            "|---|---|---|---|---|---|",
            f"| KITTI IMU 100 Hz + GPS 1 Hz ({kitti['fixes']} fixes; gtsam's example data) | "
            f"{kitti['ours_smoothed']:.3f} / {kitti['ours_online']:.3f} | "
            f"{kitti['plain_smoothed']:.3f} / {kitti['plain_online']:.3f} | "
            f"{kitti['refused']} / {kitti['resets']} | {kitti['start_s']:.1f} s | "
            f"{kitti['ours_seconds']:.2f} / {kitti['same_factors_seconds']:.2f} / "
            f"{kitti['plain_seconds']:.2f} s |",
            "",
            "Gazebo ASV (`gazebo_ASV.csv`, gtsam's example data): a simulated boat's IMU at 100 Hz "
            "and its true track, 10 s west at 2-2.6 m/s; GPS synthesized from the truth at 5 Hz, "
            "sigma 0.3 m (seeded), no heading source. ATE against the truth at the fixes; plain "
            "iSAM2 is given the course of the first second as its start yaw (a straight run "
            "observes none) and a keyframe per fix, as asv-slam's config here has.",
            "",
            "| dataset | asv-slam smoothed / online ATE m | plain iSAM2 smoothed / online m | "
            "start after the first fix | final yaw error | loop time asv-slam / iSAM2 on its "
            "factors / plain |",
            "|---|---|---|---|---|---|",
            f"| Gazebo ASV + GPS 5 Hz | {gazebo['ours_smoothed']:.3f} / "
            f"{gazebo['ours_online']:.3f} | {gazebo['plain_smoothed']:.3f} / "
            f"{gazebo['plain_online']:.3f} | {gazebo['start_s']:.1f} s | "
            f"{gazebo['yaw_deg']:.2f} deg | {gazebo['ours_seconds']:.2f} / "
            f"{gazebo['same_factors_seconds']:.2f} / {gazebo['plain_seconds']:.2f} s |",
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
        "Pose2 graph with the known association and the same noise, started from plain iSAM2's "
        "estimate (from dead reckoning it stops in a local minimum at 2,000 steps). Plain "
        "iSAM2: GTSAM's Pose2 loop with the known association, one update per step. Trees "
        "found: mapped landmarks whose sightings are mostly that tree's, of the trees seen at "
        "least twice (one sighting can never confirm a tree); duplicates: further landmarks "
        "whose sightings are mostly of a tree already found. Revisit NIS: asv-slam's status "
        "figure (`health.landmark_revisit_nis_per_dof`), the NIS per degree of freedom of "
        "sightings of landmarks unseen for 10 s; 1 when the covariances are honest. The "
        "control gives the estimator the tree ids and no merging.",
        "",
        "| steps | sighting noise | heading noise added, rad/sqrt(s) | association | "
        "revisit NIS per dof | trajectory RMS from the batch optimum | trees found / seen "
        "twice | duplicates | sightings on their landmark's tree | loop time asv-slam / "
        "iSAM2 on its factors / plain iSAM2 |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        lines.append(
            f"| {row['steps']} | {row['noise']} | {row['heading']} | {row['association']} | "
            f"{_figure(row['revisit_nis'])} | {row['rms']:.2f} m | {row['found']} / "
            f"{row['seen_twice']} | {row['duplicates']} | {row['purity']:.0%} | "
            f"{row['ours_seconds']:.1f} / {row['same_factors_seconds']:.1f} / "
            f"{row['plain_seconds']:.2f} s |"
        )
    notes = [
        "",
        "With the log's odometry covariance the loops do not close: on a return the drift is "
        "larger than the covariance says (revisit NIS about 2 per degree of freedom, where 1 is "
        "honest), the gate refuses the old trees and they are mapped again. Heading noise added "
        "to the odometry, as a user calibrates a sensor, closes them; the reference graph gets "
        "the same noise. The log's tree ids hold three pairs that are one tree each (34/189, "
        "41/179, 108/756: 0.26-0.46 m apart in the 2,000-step optimum and never seen at one "
        "time): asv-slam maps each pair as one tree, hence 45 of 48 and 62 of 66.",
        "",
        "Before the new-object hypothesis (`landmarks.new_object_density`: a detection is a new "
        "object unless a candidate's likelihood density beats it), the 2,000-step calibrated "
        "run ended 30.5 m from the optimum with 37 duplicates: the gate alone let a tentative "
        "seen once at 15 m take a tree 6.7 m from it, and the next returns failed from there.",
        "",
    ]
    return "\n".join([*lines, *notes, ""])


def _figure(value: float) -> str:
    return "-" if np.isnan(value) else f"{value:.2f}"


def sensitivity_report(rows: list[dict]) -> str:
    lines = [
        "How far this holds: the same runs with other added heading noise. One association "
        "taken wrongly on a return drags the map onto it and the next returns fail too, so "
        "the result is all or nothing. Each return turned on single sightings seen from a "
        "loose pose: just outside their gates (mapped again) or inside one only through the "
        "drift (a neighbour taken). Held and decided together (`landmarks.revisit_hold`, "
        "docs/landmarks.md), with the drift as the sightings' shared unknown, and tentatives "
        "compared through the dead reckoning between their sightings, the 1,000 steps close "
        "from 0.01 to 0.02 and the 2,000 from 0.01 to 0.0175. Before, with the new-object "
        "hypothesis alone, only 0.015 closed both lengths: at 0.01 and 0.0125 the 2,000 steps "
        "ended 42.7 and 43.3 m off, at 0.0175 and 0.02 30.2 and 30.1 m, and the 1,000 steps "
        "at 0.01 and 0.0125 11.5 and 11.2 m.",
        "",
        "| steps | heading noise added | revisit NIS per dof | trajectory RMS | trees found / "
        "seen twice | duplicates |",
        "|---|---|---|---|---|---|",
    ]
    for row in rows:
        lines.append(
            f"| {row['steps']} | {row['heading']} | {row['revisit_nis']:.2f} | "
            f"{row['rms']:.2f} m | {row['found']} / {row['seen_twice']} | "
            f"{row['duplicates']} |"
        )
    return "\n".join([*lines, "", ""])


def thresholds_report(rows: list[dict]) -> str:
    lines = [
        "Relinearization thresholds (`estimator.relinearize_thresholds`): the estimator's "
        "defaults beside the park config's looser keyframe and tree positions, on the "
        "calibrated runs (sightings 0.3 m, 0.075 rad; heading 0.015 rad/sqrt(s)).",
        "",
        "| steps | keyframe / tree position threshold | trajectory RMS | trees found / seen "
        "twice | duplicates | loop time asv-slam / iSAM2 on its factors / plain iSAM2 |",
        "|---|---|---|---|---|---|",
    ]
    for row in rows:
        thresholds = row["thresholds"]
        lines.append(
            f"| {row['steps']} | {thresholds.position} / {thresholds.landmark} m | "
            f"{row['rms']:.2f} m | {row['found']} / {row['seen_twice']} | "
            f"{row['duplicates']} | {row['ours_seconds']:.1f} / "
            f"{row['same_factors_seconds']:.1f} / {row['plain_seconds']:.2f} s |"
        )
    return "\n".join([*lines, "", ""])


def main() -> None:
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    kitti, gazebo = kitti_comparison()[2], gazebo_comparison()[1]
    RESULTS.write_text(
        report(kitti, gazebo)
        + "\n"
        + victoria_report(victoria_rows())
        + sensitivity_report(victoria_sensitivity())
        + thresholds_report(victoria_thresholds_rows())
    )
    print(RESULTS.read_text())


if __name__ == "__main__":
    main()
