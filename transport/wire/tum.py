"""TUM trajectory files: `t x y z qx qy qz qw` per line (t in s since epoch), as evo reads them."""

from __future__ import annotations

from pathlib import Path

import gtsam
import numpy as np


def write_tum(path: Path, trajectory: list[tuple[float, gtsam.Pose3]]) -> None:
    with Path(path).open("w", encoding="utf-8") as file:
        for stamp, pose in trajectory:
            x, y, z = pose.translation()
            q = pose.rotation().toQuaternion()
            file.write(
                f"{stamp:.6f} {x:.6f} {y:.6f} {z:.6f} "
                f"{q.x():.9f} {q.y():.9f} {q.z():.9f} {q.w():.9f}\n"
            )


def read_tum(path: Path) -> tuple[np.ndarray, list[gtsam.Pose3]]:
    data = np.loadtxt(path, ndmin=2)
    poses = [
        gtsam.Pose3(gtsam.Rot3.Quaternion(row[7], row[4], row[5], row[6]), row[1:4]) for row in data
    ]
    return data[:, 0], poses
