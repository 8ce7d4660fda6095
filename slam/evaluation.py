"""Accuracy metrics against ground truth (the maths behind tests and benchmarks; no I/O)."""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from slam.geodesy import LocalFrame


@dataclass(frozen=True)
class TrajectoryErrors:
    stamps: np.ndarray
    position: np.ndarray  # (N, 3) estimate - truth, in the truth's map frame (m)
    yaw: np.ndarray  # (N,) rad, wrapped to [-pi, pi)

    @property
    def horizontal_rmse(self) -> float:
        return float(np.sqrt(np.mean(np.sum(self.position[:, :2] ** 2, axis=1))))

    @property
    def rmse_3d(self) -> float:
        return float(np.sqrt(np.mean(np.sum(self.position**2, axis=1))))

    @property
    def rms_yaw_deg(self) -> float:
        return float(np.degrees(np.sqrt(np.mean(self.yaw**2))))

    @property
    def max_yaw_deg(self) -> float:
        return float(np.degrees(np.max(np.abs(self.yaw))))


def interpolate_poses(
    stamps: np.ndarray, poses: list[gtsam.Pose3], query: np.ndarray
) -> tuple[np.ndarray, Rotation]:
    """Positions (linear) and rotations (slerp) at `query` from a timed pose sequence."""
    positions = np.array([p.translation() for p in poses])
    rotations = Rotation.from_matrix(np.array([p.rotation().matrix() for p in poses]))
    query = np.clip(query, stamps[0], stamps[-1])
    interpolated = np.column_stack([np.interp(query, stamps, positions[:, i]) for i in range(3)])
    return interpolated, Slerp(stamps, rotations)(query)


def reframe(positions: np.ndarray, source: LocalFrame, target: LocalFrame) -> np.ndarray:
    """Map points of one datum's ENU frame in another's, through WGS84."""
    if source.datum == target.datum:
        return positions
    return np.array([target.to_map(*source.to_wgs84(p)) for p in positions])


def trajectory_errors(
    estimate: list[tuple[float, gtsam.Pose3]],
    truth_stamps: np.ndarray,
    truth_poses: list[gtsam.Pose3],
    estimate_frame: LocalFrame | None = None,
    truth_frame: LocalFrame | None = None,
) -> TrajectoryErrors:
    """Errors of each estimated pose against the truth interpolated at its stamp."""
    stamps = np.array([s for s, _ in estimate])
    positions = np.array([p.translation() for _, p in estimate])
    if estimate_frame is not None and truth_frame is not None:
        positions = reframe(positions, estimate_frame, truth_frame)
    true_positions, true_rotations = interpolate_poses(truth_stamps, truth_poses, stamps)
    yaw = np.array([p.rotation().yaw() for _, p in estimate])
    true_yaw = true_rotations.as_euler("ZYX")[:, 0]
    yaw_error = (yaw - true_yaw + np.pi) % (2 * np.pi) - np.pi
    return TrajectoryErrors(stamps, positions - true_positions, yaw_error)
