"""Where a replay's time goes: cProfile over asv-slam's loop on two real logs, by part.

The KITTI IMU + GPS log (100 Hz IMU, 1 Hz GPS) and Victoria Park's first 1,000 steps (wheel
odometry and planar tree sightings, calibrated noise), both from the gtsam wheel. Each function's
own time (cProfile's tottime) is summed by where it lives: GTSAM's C++ (the wrapper's built-in
methods, and the Python callbacks of custom factors it calls), admission (validation and
intake), the reorder buffer, landmarks (association, placement, merging), numpy, and the rest of
the estimator. Profiling inflates the Python parts; the loop times without it are beside plain
GTSAM on the same data, in the same process.

Run: `taskset -c 0 .venv/bin/python -m benchmarks.replay_profile [--label NAME]`. Prints a
markdown table; benchmarks/results/profile.md holds it before and after a change.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
from collections import defaultdict

from slam.estimator import Estimator
from tests.real_data import (
    CALIBRATED_SIGHTINGS,
    HEADING_SIGMAS,
    Kitti,
    VictoriaPark,
    feed,
    plain_isam2,
    timed,
)

PARTS = (
    ("GTSAM (C++)", ("built-in method gtsam",)),
    ("custom factors (Python, called by GTSAM)", ("slam/hull.py",)),
    ("admission (validation, intake)", ("slam/validation.py", "slam/intake.py", "validate")),
    ("reorder buffer", ("slam/reorder.py",)),
    ("landmarks (association, placement)", ("slam/landmarks.py", "slam/placement.py")),
    ("numpy", ("numpy",)),
)


def part_of(filename: str, function: str) -> str:
    where = f"{filename} {function}"
    for part, marks in PARTS:
        if any(mark in where for mark in marks):
            return part
    return "the rest of the estimator (Python)"


def profiled(config, measurements) -> dict[str, float]:
    """Own time by part of one replay under cProfile, and the total."""
    estimator, profile = Estimator(config), cProfile.Profile()
    profile.runcall(feed, estimator, measurements)
    seconds: dict[str, float] = defaultdict(float)
    for (filename, _, function), row in pstats.Stats(profile).stats.items():
        seconds[part_of(filename, function)] += row[2]
    return dict(seconds)


def datasets() -> list[tuple[str, object, list, object]]:
    kitti = Kitti.load()
    park = VictoriaPark.load().first(1000)
    park.sighting_sigmas, park.heading_sigma = CALIBRATED_SIGHTINGS, HEADING_SIGMAS[1]
    kitti_config = kitti.config()
    return [
        (
            "KITTI IMU + GPS",
            kitti_config,
            kitti.measurements(),
            lambda: plain_isam2(*kitti.plain_inputs(), kitti_config),
        ),
        ("Victoria Park, 1,000 steps", park.config(), park.measurements(), park.plain_isam2),
    ]


def report(label: str) -> str:
    lines = [f"### {label}", ""]
    for name, config, measurements, plain in datasets():
        seconds = profiled(config, measurements)
        total = sum(seconds.values())
        loop = min(feed(Estimator(config), measurements) for _ in range(3))
        plain_seconds = min(timed(plain)[1] for _ in range(3))
        lines += [
            f"{name}: loop {loop:.2f} s without the profiler (best of 3), plain GTSAM "
            f"{plain_seconds:.2f} s ({loop / plain_seconds:.1f}x); under cProfile {total:.2f} s:",
            "",
            "| part | own time s | share |",
            "|---|---|---|",
            *(
                f"| {part} | {value:.2f} | {value / total:.0%} |"
                for part, value in sorted(seconds.items(), key=lambda item: -item[1])
            ),
            "",
        ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--label", default="this commit")
    print(report(parser.parse_args().label))


if __name__ == "__main__":
    main()
